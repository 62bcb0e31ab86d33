"""`hilmesh up`: a whole rig from one file, composed or distributed, stopped in order.

Real processes: `hilmesh up` starts its own router on a free port, then `hilmesh node` children;
the recordings are real MCAP files read back.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import pytest

from hilmesh.record.reader import iter_messages
from tests.conftest import Spawner, wait_until

RIG = """\
[rig]
name = "{name}"
step = "10 ms"
sync = "{sync}"
cycle = "us06"
vehicle = "ev1"
duration = "{duration} s"

[mesh]
connect = ["tcp/127.0.0.1:7447"]
mode = "{mode}"

[stations.cycler]
component = "battery"
driver = "sim://battery?rating=deka-6tagm&SOC=0.6{marker}"
rating = "deka-6tagm"
miss_limit = 20
{processes}
[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.6 }}
"""

COMPOSED = '\n[processes]\nhost = ["simhost", "coordinator", "recorder"]\n'


def write_rig(
    tmp_path: Path,
    name: str,
    processes: str = "",
    sync: str = "lockstep",
    duration: float = 5.0,
    mode: str = "peer",
    marker: Path | None = None,
    driver_extra: str = "",
) -> Path:
    path = tmp_path / f"{name}.toml"
    extra = (f"&marker={marker}" if marker else "") + driver_extra
    path.write_text(
        RIG.format(
            name=name,
            sync=sync,
            duration=duration,
            mode=mode,
            marker=extra,
            processes=processes,
        )
    )
    return path


def up(spawn: Spawner, rig: Path, out: Path, *extra: str, **popen_kw: Any):  # type: ignore[no-untyped-def]
    return spawn.hilmesh(
        "up",
        str(rig),
        "--router",
        "tcp/127.0.0.1:0",
        "--out",
        str(out),
        "--json",
        *extra,
        **popen_kw,
    )


def outputs(recording: str) -> dict[int, tuple[float, str]]:
    return {
        m.data["k"]: (m.data["s"]["V"], m.data["src"])
        for m in iter_messages(recording, topics=None)
        if m.topic.endswith("/sim/battery/out")
    }


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_composed_and_distributed_layouts_record_the_same_run(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    results = {}
    for layout, processes in (("composed", COMPOSED), ("distributed", "")):
        rig = write_rig(tmp_path, f"up-{layout}", processes)
        proc = up(spawn, rig, tmp_path / layout)
        assert proc.wait(timeout=120) == 0, proc.stderr_text()
        result = json.loads(proc.lines()[-1])
        assert result["steps"] == 500 and result["local_steps"] == 0, result
        assert result["bindings"]["battery"] == {
            "hardware": 499,
            "model": 1,
            "local": 0,
            "refused": 0,
            "late": 0,  # lockstep: no deadline to miss
        }
        assert all(n["status"] == 0 for n in result["nodes"].values()), result["nodes"]
        processes_seen = {n["process"] for n in result["nodes"].values()}
        assert len(processes_seen) == (2 if layout == "composed" else 4), result["nodes"]
        (recording,) = result["recordings"]
        results[layout] = outputs(recording)
        states = [m.data for m in iter_messages(recording) if m.topic.endswith("/state")]
        assert states and states[-1]["k"] == 499, states  # the last one at the run's end
        ks = [s["k"] for s in states]
        assert ks == sorted(set(ks)), ks
        assert all(0.5 < s["s"]["SOC"] < 0.6 for s in states), states  # discharging from 0.6
    composed, distributed = results["composed"], results["distributed"]
    assert sorted(composed) == list(range(500))
    assert composed == distributed, "the same outputs, step for step, whatever the layout"


@pytest.mark.timeout(90)
def test_a_node_that_cannot_start_stops_the_others_and_is_named(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / "marker"
    rig = write_rig(tmp_path, "up-fail", COMPOSED, marker=marker, driver_extra="&fail_open=1")
    proc = up(spawn, rig, tmp_path / "out")
    assert proc.wait(timeout=60) != 0
    err = proc.stderr_text()
    assert "station cycler" in err and "cannot open" in err, err
    assert "Traceback" not in err, err


@pytest.mark.timeout(90)
def test_an_unknown_node_in_processes_is_one_line(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    rig = write_rig(tmp_path, "up-bad", '\n[processes]\nhost = ["simhost", "coordinatr"]\n')
    proc = up(spawn, rig, tmp_path / "out")
    assert proc.wait(timeout=30) == 2
    lines = [line for line in proc.stderr_text().splitlines() if line.strip()]
    assert len(lines) == 1 and "unknown node 'coordinatr'" in lines[0], lines
    twice = write_rig(
        tmp_path, "up-twice", '\n[processes]\na = ["simhost"]\nb = ["simhost", "coordinator"]\n'
    )
    proc = up(spawn, twice, tmp_path / "out")
    assert proc.wait(timeout=30) == 2
    assert "placed twice" in proc.stderr_text()


def _last_apply_then_safe(marker: Path) -> bool:
    lines = marker.read_text().splitlines() if marker.exists() else []
    applies = [i for i, line in enumerate(lines) if line.startswith("apply")]
    safes = [i for i, line in enumerate(lines) if line.startswith("safe")]
    return bool(applies) and bool(safes) and safes[-1] > applies[-1]


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("signals", [1, 2])
def test_ctrl_c_stops_in_order_with_the_instrument_safe(spawn, tmp_path, signals) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / "marker"
    rig = write_rig(tmp_path, "up-int", COMPOSED, sync="realtime", duration=120, marker=marker)
    proc = up(spawn, rig, tmp_path / "out")
    proc.wait_line(r"every node ready", timeout=60, stream="stderr")
    wait_until(lambda: marker.exists() and "apply" in marker.read_text(), 30, 0.05, "commands")
    for _ in range(signals):
        proc.signal(signal.SIGINT)
    code = proc.wait(timeout=60)
    assert _last_apply_then_safe(marker), marker.read_text()[-400:]
    if signals == 1:
        assert code == 0, proc.stderr_text()
        result = json.loads(proc.lines()[-1])
        assert result["recordings"], result
        assert all(n["status"] == 0 for n in result["nodes"].values()), result["nodes"]


DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "rigs"


@pytest.mark.slow
@pytest.mark.alone  # real-time rigs at 10 ms: most steps answered by the hardware in time
@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", ["battery", "ultracap", "fuelcell", "engine", "motor"])
def test_every_example_rig_runs_with_its_instrument_simulator(spawn, tmp_path, name) -> None:  # type: ignore[no-untyped-def]
    """`hilmesh up deploy/rigs/NAME.toml`: the real driver (SCPI on a pty, SCPI + Modbus over
    TCP, AK over TCP) against the simulator the rig names, answered by the hardware."""
    proc = up(spawn, DEPLOY / f"{name}.toml", tmp_path / "out", "--steps", "300")
    assert proc.wait(timeout=100) == 0, proc.stderr_text()
    result = json.loads(proc.lines()[-1])
    assert result["steps"] == 300, result
    (counts,) = result["bindings"].values()
    # No fall-back: a rig that fell back answers from the model (or the sim host's local model)
    # from then on. The hardware answered, in time, a good share of the steps; how many is a
    # benchmark's: a VM in a slow minute made 168 of these 300 SCPI steps late, where in a quiet
    # one it makes a few.
    assert counts["local"] == 0 and counts["model"] <= 1, counts
    assert counts["hardware"] >= 30, counts
    said = [line for line in proc.lines("stderr") if " steps on the hardware " in line]
    assert said and said[-1].endswith("; 0 faults"), said
    assert all(n["status"] == 0 for n in result["nodes"].values()), result["nodes"]
    assert result["recordings"], result


@pytest.mark.timeout(90)
def test_a_composed_view_serves_on_the_port_asked(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tests.conftest import free_port

    port = free_port()
    processes = '\n[processes]\nhost = ["simhost", "coordinator", "view"]\n'
    rig = write_rig(tmp_path, "up-view", processes, duration=2.0)
    proc = up(spawn, rig, tmp_path / "out", "--view-port", str(port))
    assert proc.wait(timeout=60) == 0, proc.stderr_text()
    assert f"ws://127.0.0.1:{port}" in proc.stderr_text()
    result = json.loads(proc.lines()[-1])
    assert result["nodes"]["view"]["status"] == 0, result["nodes"]
