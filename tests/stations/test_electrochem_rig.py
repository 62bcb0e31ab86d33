"""A lockstep rig through SCPI with the electrochemical plant behind the instrument.

Real processes brought up by `hilmesh up`: `instrument-sim --plant pybamm` on a pty (clock
command, SIM:STEP per step), the cycler station driving it through pyserial, the sim host,
coordinator and recorder; the MCAP log is read back. Then the same rig with a battery whose
window the drive leaves: the instrument trips (error 205), the station faults and goes safe, the
binding falls back to its model, and the run still ends cleanly.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("pybamm")

from hilmesh.components import registry
from hilmesh.demo.chapter5 import (
    INITIAL_OCV,
    PROTOTYPE,
    RunSpec,
    _instrument,
    rig_text,
    soc_for_ocv,
)
from hilmesh.demo.compare import difference
from hilmesh.record.reader import iter_messages
from hilmesh.rig import check, load_rig
from hilmesh.stations.daemon.plan import plan
from tests.conftest import Spawner

RIG = """\
[rig]
name = "{name}"
step = "50 ms"
sync = "lockstep"
cycle = "us06"
vehicle = "ev1"
duration = "10 s"

[mesh]
connect = ["tcp/127.0.0.1:7447"]
mode = "peer"

[stations.cycler]
component = "battery"
driver = "scpi+serial://{{pty}}?profile=generic&spacing=0&timeout=1&clock=command&vmin=6&vmax=15"
rating = "odyssey-pc680-loqs"
limits = {{ V = ["7.2 V", "15 V"] }}
miss_limit = 50
simulator = ["--model", "battery", "--rating", "{unit}", "--plant", "pybamm", "--pty",
             "--clock", "command", "--initial", "V_rest=12.45", "--max-current", "530",
             "--max-power", "125000"]

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.48 }}

[processes]
host = ["simhost", "coordinator", "recorder"]
"""


def run_rig(spawn: Spawner, tmp_path: Path, name: str, unit: str) -> dict[str, Any]:
    rig = tmp_path / f"{name}.toml"
    rig.write_text(RIG.format(name=name, unit=unit))
    proc = spawn.hilmesh(
        "up", str(rig), "--router", "tcp/127.0.0.1:0", "--out", str(tmp_path / name), "--json"
    )
    assert proc.wait(timeout=150) == 0, proc.stderr_text()
    result = json.loads(proc.lines()[-1])
    result["stderr"] = proc.stderr_text()
    return result


def traces(recording: str) -> dict[str, dict[int, tuple[float, str]]]:
    out: dict[str, dict[int, tuple[float, str]]] = {"out": {}, "model": {}, "meas": {}}
    for m in iter_messages(recording, topics=None):
        for key, tail in (("out", "/sim/battery/out"), ("model", "/sim/battery/model")):
            if m.topic.endswith(tail):
                out[key][m.data["k"]] = (m.data["s"]["V"], m.data.get("src", ""))
        if m.topic.endswith("/station/cycler/meas"):
            out["meas"][m.data["k"]] = (m.data["s"]["V"], "")
    return out


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_lockstep_rig_runs_on_the_electrochemical_battery_through_scpi(
    spawn: Spawner, tmp_path: Path
) -> None:
    result = run_rig(spawn, tmp_path, "ec-run", "odyssey-pc680")
    assert result["steps"] == 200, result
    assert result["bindings"]["battery"] == {
        "hardware": 199,
        "model": 1,
        "local": 0,
        "refused": 0,
        "late": 0,
    }
    assert all(n["status"] == 0 for n in result["nodes"].values()), result["nodes"]
    (recording,) = result["recordings"]
    t = traces(recording)
    ks = sorted(k for k, (_, src) in t["out"].items() if src == "hardware")
    assert len(ks) == 199
    hw = np.array([t["out"][k][0] for k in ks])
    model = np.array([t["model"][k][0] for k in ks])
    meas = np.array([t["meas"][k][0] for k in ks])
    assert np.all(np.isfinite(hw)) and np.all((7.2 < meas) & (meas < 15.0))
    # The pack voltage is the battery's rescaled by the Table 5-5 factor 30 (the bumpless join
    # adds a fading offset at first).
    assert float(np.median(hw / meas)) == pytest.approx(30.0, rel=2e-3)
    # It starts at its rest voltage (12.45 V) and is not the prototype's 1-RC model.
    assert meas[0] == pytest.approx(12.45, abs=0.05)
    diff = hw - model
    assert float(np.max(np.abs(diff - diff.mean()))) > 0.3, "the plant is not the model"
    # The demo's statistics of this log: bias the mean, RMS with it, RMS without it, thirds.
    stats = difference(recording)
    assert stats["steps"] == len(diff)
    assert stats["bias_v"] == pytest.approx(float(diff.mean()), abs=1e-4)
    assert stats["rms_total_v"] == pytest.approx(float(np.sqrt(np.mean(diff**2))), abs=1e-4)
    assert stats["rms_v"] == pytest.approx(float(diff.std()), abs=1e-4)
    parts = np.array_split(diff, 3)
    assert stats["rms_thirds_unbiased_v"] == pytest.approx([p.std() for p in parts], abs=1e-3)


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_battery_that_leaves_its_window_trips_and_the_binding_falls_back(
    spawn: Spawner, tmp_path: Path
) -> None:
    """A unit whose window ends at 12.3 V, started at rest at 12.45 V: the first real discharge
    takes it out, the instrument trips, the rest of the run comes from the model."""
    text = Path(registry.rating("odyssey-pc680").origin).read_text()
    narrow = tmp_path / "narrow.toml"
    narrow.write_text(
        text.replace('name = "odyssey-pc680"', 'name = "odyssey-narrow"').replace(
            'V = ["7.2 V", "14.7 V"]', 'V = ["12.3 V", "14.7 V"]'
        )
    )
    assert registry.rating(narrow).limits["V.lo"] == 12.3
    result = run_rig(spawn, tmp_path, "ec-trip", str(narrow))
    assert result["steps"] == 200, result  # the vehicle never stalls
    counts = result["bindings"]["battery"]
    assert counts["hardware"] > 0 and counts["model"] > 1, counts
    assert counts["hardware"] + counts["model"] == 200
    err = result["stderr"]
    assert "205 Battery protection tripped" in err and "below the window (12.3 V)" in err, err
    assert "Traceback" not in err
    assert all(n["status"] == 0 for n in result["nodes"].values()), result["nodes"]
    (recording,) = result["recordings"]
    out = traces(recording)["out"]
    srcs = [out[k][1] for k in sorted(out)]
    first_model = srcs.index("model", 1)
    assert all(s == "model" for s in srcs[first_model:])  # latched: no return to the hardware
    assert all(math.isfinite(v) for v, _ in out.values())


def test_the_demos_rigs_with_the_electrochemical_plant_are_consistent(tmp_path: Path) -> None:
    """The station scales with the characterised rating, the plant is built from it (same Q,
    cells and window as Table 5-2's), and the battery starts at its Table 5-2 rest voltage."""
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV["PAR"])
    table = registry.model(registry.rating("odyssey-pc680"))
    v_rest = table.n_cells * table.V_OC(soc)  # type: ignore[attr-defined]
    sim_run = RunSpec("PAR", "odyssey-pc680", soc, 0.05, "us06", "sim", "pybamm")
    url, simulator = _instrument(sim_run)
    assert simulator == "" and "plant=pybamm" in url and f"V_rest={v_rest:.6f}" in url
    path = tmp_path / "sim.toml"
    path.write_text(rig_text(sim_run, "tcp/127.0.0.1:7447", url, simulator))
    rig = load_rig(path)
    check(rig)
    station = plan(rig, "cycler")  # builds the driver: the plant behind sim://
    assert station.rating.name == "odyssey-pc680-fitted"
    assert type(station.driver.model).__name__ == "LeadAcid"  # type: ignore[attr-defined]
    assert station.driver.model.standin is not None  # type: ignore[attr-defined]
    scpi_run = RunSpec("PAR", "odyssey-pc680", soc, 0.05, "us06", "scpi", "pybamm")
    url, simulator = _instrument(scpi_run)
    for arg in ('"--plant", "pybamm"', f'"V_rest={v_rest:.6f}"', '"odyssey-pc680-fitted"'):
        assert arg in simulator, (arg, simulator)
    assert "--soc" not in simulator
