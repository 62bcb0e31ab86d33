"""`hilmesh characterize STATION --rig RIG` against a real `hilmesh station` child on a real router.

The station runs the sim:// battery driver (the Odyssey PC680's Model with 2 mV noise and 1 mV
quantisation); the command arms it over its ctl queryable, runs the Table 5-1 profile through
station/<s>/cmd and station/<s>/meas, fits the log and leaves the station safe (standby).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hilmesh.characterize.stationrun import station_info
from hilmesh.components import registry
from hilmesh.mesh.keys import Keys
from tests.characterize.synth import battery_truth
from tests.conftest import Spawner, client_session
from tests.coordinator.rigs import battery_rig

NOISY = "&noise_V=0.002&quant_V=0.001&seed=7"


def start_station(spawn: Spawner, router: str, tmp_path: Path, name: str) -> Path:
    rig = battery_rig(
        tmp_path, router, name=name, hardware="odyssey-pc680", soc=0.5, driver_extra=NOISY
    )
    spawn.hilmesh("station", "cycler", "--rig", str(rig)).wait_line("ready", timeout=30)
    return rig


def station_state(router: str, rig: str) -> tuple[str, str | None, dict]:
    with client_session(router) as s:
        info = station_info(s, Keys(rig), "cycler", timeout=10.0)
        return info.state, info.fault, info.rating


@pytest.mark.timeout(60)
def test_profile_run_on_a_station_recovers_its_rating(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    rig = start_station(spawn, router, tmp_path, "chz")
    log = tmp_path / "cycler.csv"
    out_toml = tmp_path / "ody-mesh.toml"
    proc = spawn.hilmesh(
        "characterize", "cycler", "--rig", str(rig), "--speed", "0", "--cycles", "3",
        "--scale", "1/30", "-o", str(log), "--json", "--hold", "zoh", "--charge-term",
        "--out", str(out_toml), "--name", "ody-mesh",
    )  # fmt: skip
    assert proc.wait(timeout=45) == 0, proc.stderr_text()
    fit = json.loads(proc.lines()[-1])
    truth = battery_truth(registry.rating("odyssey-pc680"))
    for p, v in truth.items():
        assert fit[p] == pytest.approx(v, rel=0.01), (p, fit[p], v)
    # At 1/30 the predicted regen pulse would end above the band (14.7 V less 5 %): halved to
    # 1/60, the divisor the thesis settled on for the Odyssey too.
    assert fit["station"] == "cycler" and fit["scale"] == pytest.approx(1 / 60)
    assert len(fit["attempts"]) == 2
    with log.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "I", "V", "I_cmd"]
    assert len(rows) - 1 == fit["n"] == 50 + 3 * 900
    # The rating written from it is the fitted unit, the rest from the station's own rating.
    fitted = registry.rating(out_toml)
    assert fitted.values["R_int"] == pytest.approx(fit["R_int"] / 6)
    assert fitted.values["Q"] == registry.rating("odyssey-pc680").values["Q"]
    state, fault, _ = station_state(router, "chz")
    assert (state, fault) == ("standby", None)
    print(
        "\nover the mesh: "
        + ", ".join(f"{p} {fit[p]:.5g} ({fit[p] / v - 1:+.2%})" for p, v in truth.items())
        + f", r2 {fit['r2']:.5f}"
    )


@pytest.mark.timeout(60)
def test_a_profile_too_large_for_the_window_is_scaled_down_without_a_fault(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    rig = start_station(spawn, router, tmp_path, "chy")
    proc = spawn.hilmesh(
        "characterize", "cycler", "--rig", str(rig), "--speed", "0", "--cycles", "1",
        "--scale", "1/8", "-o", str(tmp_path / "big.csv"), "--json",
    )  # fmt: skip
    assert proc.wait(timeout=45) == 0, proc.stderr_text()
    fit = json.loads(proc.lines()[-1])
    attempts = fit["attempts"]
    assert len(attempts) >= 2 and not attempts[0]["completed"] and attempts[-1]["completed"]
    assert fit["scale"] <= 1 / 16
    lo, hi = fit["window"]
    assert all(lo < a["v_min"] and a["v_max"] < hi for a in attempts[1:])
    state, fault, _ = station_state(router, "chy")
    assert (state, fault) == ("standby", None)  # never outside the window: no latched fault


@pytest.mark.timeout(30)
def test_no_station_is_a_one_line_error(spawn: Spawner, router: str, tmp_path: Path) -> None:
    rig = battery_rig(tmp_path, router, name="chx")
    proc = spawn.hilmesh("characterize", "cycler", "--rig", str(rig), "--speed", "0")
    assert proc.wait(timeout=25) == 2
    err = proc.stderr_text().strip()
    assert err.count("\n") == 0 and "nobody answered" in err, err
