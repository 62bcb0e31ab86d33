"""The predicted HIL error against the one measured through the mesh (thesis Sec. 5.2 setup).

Router, station (sim:// Odyssey PC680 with the demo's noise and quantisation), coordinator and
sim host run as separate processes on the demo's rig: a pack of 30 Deka 6TAGM emulated by one
Odyssey, the Insight (PAR) from pack OCV 372.5 V on US06. The measured error is the rescaled
hardware voltage on sim/battery/out minus the shadow model's on sim/battery/model (as the demo's
`_collect`); the prediction runs the same span from the two ratings alone.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from hilmesh.characterize.predict import Setup, predict, sized_storage
from hilmesh.components import registry
from hilmesh.demo.chapter5 import INITIAL_OCV, PROTOTYPE, RunSpec, rig_text, soc_for_ocv
from hilmesh.mesh.codec import decode
from hilmesh.mesh.keys import Keys
from hilmesh.record.analysis import compare
from hilmesh.vehicle.cycles import load_cycle
from hilmesh.vehicle.presets import load_vehicle
from tests.conftest import Inbox, Spawner, client_session

DT = 0.05  # the rig's step: 1,200 lockstep round trips; the error hardly depends on it (below)
SECONDS = 60.0  # the first 60 s of US06: its first hard acceleration and braking


def demo_rig(router: str, tmp_path: Path, config: str) -> tuple[Path, str]:
    """The demo's rig file for one run (its name is the second element)."""
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV[config])
    run = RunSpec(config, "odyssey-pc680", soc, DT, "us06")
    url = f"sim://battery?rating=odyssey-pc680&SOC={soc:.6f}&noise_V=0.002&quant_V=0.001&seed=7"
    rig = tmp_path / f"{run.rig_name}.toml"
    rig.write_text(rig_text(run, router, url))
    return rig, run.rig_name


def measured_error(
    spawn: Spawner,
    router: str,
    rig: Path,
    name: str,
    config: str,
    station_up: bool = False,
    seconds: float = SECONDS,
) -> tuple[float, int]:
    keys = Keys(name)
    steps = round(seconds / DT)
    with client_session(router) as s:
        outs, models = Inbox(), Inbox()
        s.declare_subscriber(keys.sim_out("battery"), outs)
        s.declare_subscriber(keys.sim_model("battery"), models)
        if not station_up:
            spawn.hilmesh("station", "cycler", "--rig", str(rig)).wait_line("ready", timeout=30)
        spawn.hilmesh("coordinator", "--rig", str(rig)).wait_line("ready", timeout=30)
        t0 = time.monotonic()
        host = spawn.hilmesh("simhost", "--rig", str(rig), "--steps", str(steps))
        assert host.wait(timeout=50) == 0, host.stderr_text()
        summary = json.loads(host.lines()[-1])
        got_out = [decode(p) for _, p, _ in outs.wait_count(steps, 10)]
        got_model = [decode(p) for _, p, _ in models.wait_count(steps, 10)]
    # Step 0 is the on-line sequence's pre-conditioning step (hardware at rest, model answers).
    got_out = [m for m in got_out if m.k > 0]
    assert all(m.source == "hardware" for m in got_out), "hardware went off line"
    c = compare(
        [m.k for m in got_out],
        [m.signals["V"] for m in got_out],
        [m.k for m in got_model],
        [m.signals["V"] for m in got_model],
    )
    print(
        f"\n{config}: mesh run {steps} steps in {time.monotonic() - t0:.1f} s "
        f"({summary['steps_per_s']} steps/s): bias {c.bias:.3f} V, RMS {c.rms_unbiased:.4f} V"
    )
    return c.rms_unbiased, c.n


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("config", "vehicle"), [("PAR", "insight"), ("EV", "ev1")])
def test_predicted_error_matches_the_mesh_run(
    spawn: Spawner, router: str, tmp_path: Path, config: str, vehicle: str
) -> None:
    rig, name = demo_rig(router, tmp_path, config)
    rms_mesh, n = measured_error(spawn, router, rig, name, config)
    assert n == round(SECONDS / DT) - 1  # all but the pre-conditioning step
    proto = registry.rating(PROTOTYPE)
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV[config])
    params = sized_storage(load_vehicle(vehicle), proto, {"SOC": soc})
    cycle = load_cycle("us06")
    for loop, dt in (("hardware", DT), ("prototype", DT), ("prototype", 0.01)):
        setup = Setup(params, cycle, dt, {"SOC": soc}, SECONDS, loop=loop)  # type: ignore[arg-type]
        pred = predict(setup, proto, registry.rating("odyssey-pc680"), sensitivity=False)
        ratio = pred.error.rms_unbiased / rms_mesh
        print(f"predicted (loop {loop}, dt {dt}): {pred.error.rms_unbiased:.4f} V = {ratio:.3f}x")
        assert ratio == pytest.approx(1.0, abs=0.25), (loop, dt)


@pytest.mark.timeout(60)
def test_a_rating_characterised_on_the_station_predicts_its_hil_error(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    """The whole chain on one station: the HIL run, then the Table 5-1 profile over the mesh on
    the same unit, its fitted rating, and the error predicted from that rating alone."""
    rig, name = demo_rig(router, tmp_path, "PAR")
    seconds = SECONDS
    rms_mesh, _ = measured_error(spawn, router, rig, name, "PAR", seconds=seconds)
    fitted = tmp_path / "fitted.toml"
    char = spawn.hilmesh(
        "characterize", "cycler", "--rig", str(rig), "--speed", "0", "--cycles", "2",
        "--dt", "0.2", "--scale", "1/60", "--hold", "zoh", "-o", str(tmp_path / "char.csv"),
        "--json",
        "--out", str(fitted), "--name", "odyssey-fitted",
    )  # fmt: skip
    assert char.wait(timeout=30) == 0, char.stderr_text()
    fit = json.loads(char.lines()[-1])
    proto = registry.rating(PROTOTYPE)
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV["PAR"])
    params = sized_storage(load_vehicle("insight"), proto, {"SOC": soc})
    setup = Setup(params, load_cycle("us06"), DT, {"SOC": soc}, seconds)
    pred = predict(setup, proto, registry.rating(fitted), sensitivity=False)
    ratio = pred.error.rms_unbiased / rms_mesh
    print(
        f"fitted on the station: R_c {fit['R_c']:.5g}, R_int {fit['R_int']:.5g}, tau "
        f"{fit['tau']:.4g} s; predicted from it {pred.error.rms_unbiased:.4f} V = {ratio:.3f}x"
    )
    assert ratio == pytest.approx(1.0, abs=0.25)
