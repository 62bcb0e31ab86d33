"""The motor and engine rigs on an AK dyno over TCP, measured against the prediction.

As test_kind_mesh, but the station drives `hilmesh instrument-sim --model engine|motor --tcp`
through its `ak+tcp://` driver: every setpoint crosses the AK protocol in wire units (rpm,
percent, V) and is read back, the torque and current come back as AK readings. So the mesh run
adds what a dyno controller's wire adds to the model, and the prediction from the two ratings
alone must still hold.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.characterize.test_kind_mesh import (
    DT,
    SECONDS,
    Request,
    _cases,
    kind_rig,
    mesh_errors,
    predicted_errors,
)
from tests.conftest import READY_TIMEOUT, Spawner, free_port


@pytest.mark.slow
@pytest.mark.timeout(150)
@pytest.mark.parametrize("kind", ["motor", "engine"])
def test_dyno_over_ak_matches_the_prediction(
    spawn: Spawner, router: str, tmp_path: Path, kind: str
) -> None:
    c = _cases(tmp_path)[kind]
    port = free_port()
    dyno = spawn.python(
        "-m", "hilmesh.cli.instrument_sim", "--model", kind, "--rating", c["hardware"],
        "--tcp", str(port),
    )  # fmt: skip
    dyno.wait_line(r"^hilmesh instrument-sim: tcp ", timeout=READY_TIMEOUT)
    url = f"ak+tcp://127.0.0.1:{port}?component={kind}&spacing=0&timeout=0.5"
    rig, name = kind_rig(tmp_path, router, kind, **c, driver=url)
    steps = round(SECONDS / DT)
    measured = mesh_errors(spawn, router, rig, name, kind, steps)
    req = Request(
        c["prototype"], c["hardware"], vehicle=c["vehicle"], cycle=c["cycle"], dt=DT,
        duration=SECONDS, initial=c["initial"], loop="hardware",
        limits={s: f"{lo},{hi}" for s, (lo, hi) in c["limits"].items()},
    )  # fmt: skip
    predicted, pred = predicted_errors(req)
    for sig, m in measured.items():
        p = predicted[sig]
        floor = 1e-6 * pred.signals[sig].scale
        print(f"AK {kind}.{sig}: predicted {p:.5g}, mesh {m:.5g}")
        if p < floor:
            # Nothing to predict (the motor's current): what the mesh shows is the wire's.
            assert m < 1e-3 * pred.signals[sig].scale, (sig, m)
            continue
        assert p / m == pytest.approx(1.0, abs=0.25), (sig, p, m)
