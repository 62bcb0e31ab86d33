"""Each kind's predicted HIL error against the one measured through the mesh.

Router, station (sim:// with the hardware rating), coordinator and sim host run as separate
processes in lockstep. The measured error of each output is the rescaled hardware output on
sim/<kind>/out minus the shadow model's on sim/<kind>/model, steps after the on-line sequence's
pre-conditioning step; the prediction runs the same span from the two ratings alone, its loop
closed on the hardware as the mesh closes it. Each pair differs in a way of its own: the motor
in a window chosen to clip its speed (no group can differ), the engine in P1, P2 (a diesel-like
curve against a spark-ignition one), the fuel cell in its time constants, the ultracapacitor in
R (so R*C, the time group of a real-time run).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from hilmesh.characterize.predict import Prediction, predict
from hilmesh.characterize.runs import Request, prepare
from hilmesh.components import registry
from hilmesh.mesh.codec import decode
from hilmesh.mesh.keys import Keys
from tests.characterize.test_kinds import rating_file
from tests.conftest import Inbox, Spawner, client_session

DT = 0.05
# 1,200 lockstep round trips: within the first 60 s each pair already shows its own difference
# (the motor clips some 350 times, each other kind's dominant group is the one of 120 s).
SECONDS = 60.0


def kind_rig(
    tmp: Path,
    router: str,
    kind: str,
    prototype: str,
    hardware: str,
    vehicle: str,
    cycle: str,
    initial: dict[str, float],
    limits: dict[str, tuple[str, str]],
    driver: str | None = None,
) -> tuple[Path, str]:
    """A lockstep rig binding `kind` to one station; its driver sim:// unless given."""
    name = f"fidelity-{kind}"
    cond = "".join(f"&{k}={v!r}" for k, v in initial.items())
    driver = driver or f"sim://{kind}?rating={hardware}{cond}"
    lim = ", ".join(f'{s} = ["{lo}", "{hi}"]' for s, (lo, hi) in limits.items())
    init = ", ".join(f"{k} = {v!r}" for k, v in initial.items())
    text = f"""\
[rig]
name = "{name}"
step = "{DT * 1000:g} ms"
sync = "lockstep"
cycle = "{cycle}"
vehicle = "{vehicle}"

[mesh]
connect = ["{router}"]

[stations.hw]
component = "{kind}"
driver = "{driver}"
rating = "{hardware}"
limits = {{ {lim} }}
miss_limit = 50

[bindings.{kind}]
component = "{kind}"
prototype = "{prototype}"
station = "hw"
initial = {{ {init} }}
"""
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path, name


def mesh_errors(
    spawn: Spawner, router: str, rig: Path, name: str, kind: str, steps: int
) -> dict[str, float]:
    """Bias-removed RMS of each output, rescaled hardware minus shadow model, k >= 1."""
    keys = Keys(name)
    with client_session(router) as s:
        outs, models = Inbox(), Inbox()
        s.declare_subscriber(keys.sim_out(kind), outs)
        s.declare_subscriber(keys.sim_model(kind), models)
        spawn.hilmesh("station", "hw", "--rig", str(rig)).wait_line("ready", timeout=30)
        spawn.hilmesh("coordinator", "--rig", str(rig)).wait_line("ready", timeout=30)
        t0 = time.monotonic()
        host = spawn.hilmesh("simhost", "--rig", str(rig), "--steps", str(steps))
        assert host.wait(timeout=80) == 0, host.stderr_text()
        summary = json.loads(host.lines()[-1])
        got_out = {m.k: m for m in (decode(p) for _, p, _ in outs.wait_count(steps, 10))}
        got_model = {m.k: m for m in (decode(p) for _, p, _ in models.wait_count(steps, 10))}
    ks = sorted(k for k in got_out if k > 0 and k in got_model)
    assert len(ks) == steps - 1
    assert all(got_out[k].source == "hardware" for k in ks), "hardware went off line"
    out = {}
    for sig in registry.spec(kind).outputs:
        d = np.array([got_out[k].signals[sig] - got_model[k].signals[sig] for k in ks])
        out[sig] = float(np.sqrt(np.mean((d - d.mean()) ** 2)))
    print(
        f"\n{kind}: mesh run {steps} steps in {time.monotonic() - t0:.1f} s "
        f"({summary['steps_per_s']} steps/s): " + ", ".join(f"{s} {v:.5g}" for s, v in out.items())
    )
    return out


def predicted_errors(req: Request) -> tuple[dict[str, float], Prediction]:
    """Bias-removed RMS of each output over the mesh's steps (k >= 1), and the prediction."""
    prep = prepare(req)
    pred = predict(prep.setup, prep.prototype, prep.hardware, pairs=False)
    tr = pred.trace
    out = {}
    for sig in tr.prototype:
        d = tr.errors(sig)[1:]
        out[sig] = float(np.sqrt(np.mean((d - d.mean()) ** 2)))
    return out, pred


def _cases(tmp: Path) -> dict[str, dict]:
    return {
        "motor": dict(
            prototype="prius-pm-30kw", hardware="induction-35kw", vehicle="prius", cycle="us06",
            initial={}, limits={"Omega": ("-6000 rpm", "6000 rpm")},
        ),
        "engine": dict(
            prototype="toyota-1p8l-90kw",
            hardware=str(rating_file(tmp, "ford-4p0l-120kw", "diesel-120kw", P1="0.6", P2="1.4")),
            vehicle="series", cycle="udds", initial={}, limits={},
        ),
        "fuelcell": dict(
            prototype="anl-pem-50kw", hardware="bench-pem-5kw", vehicle="fcev", cycle="udds",
            initial={}, limits={},
        ),
        "ultracap": dict(
            prototype="maxwell-pc2500-pack120",
            hardware=str(rating_file(tmp, "maxwell-pc2500-module6", "uc-r05", R='"0.5 mohm"')),
            vehicle="insight-uc", cycle="udds", initial={"V_OC": 2.025}, limits={},
        ),
    }  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", ["motor", "engine", "fuelcell", "ultracap"])
def test_predicted_error_of_each_kind_matches_the_mesh_run(
    spawn: Spawner, router: str, tmp_path: Path, kind: str
) -> None:
    c = _cases(tmp_path)[kind]
    steps = round(SECONDS / DT)
    req = Request(
        c["prototype"], c["hardware"], vehicle=c["vehicle"], cycle=c["cycle"], dt=DT,
        duration=SECONDS, initial=c["initial"], loop="hardware",
        limits={s: f"{lo},{hi}" for s, (lo, hi) in c["limits"].items()},
    )  # fmt: skip
    predicted, pred = predicted_errors(req)
    rig, name = kind_rig(tmp_path, router, kind, **c)
    measured = mesh_errors(spawn, router, rig, name, kind, steps)
    if kind == "motor":
        # The window chosen to clip does clip; beside it the machines' shapes differ (the
        # motor's only groups), and the two together are what the mesh measures.
        assert pred.clamped > 100 and pred.window is not None
        assert {g.name for g in pred.groups} == {"pi6", "pi7", "pi8", "pi9"}
    else:
        assert pred.window is None and pred.dominant() is not None
    for sig, m in measured.items():
        p = predicted[sig]
        floor = 1e-6 * pred.signals[sig].scale  # below this both are rounding (motor's I)
        print(f"{kind}.{sig}: predicted {p:.5g}, mesh {m:.5g}")
        if m < floor and p < floor:
            continue
        assert math.isfinite(p) and p > floor, (sig, p)
        assert p / m == pytest.approx(1.0, abs=0.05), (sig, p, m)
