"""The delay-compensation predictor on a synthetic plant with a known delay (pure logic).

The plant: the shadow answers y_m = 12 - 0.01 u; the hardware differs from it by a resistance
(-0.004 u) and an offset drifting slowly (0.3 + 0.2 t); its answer to step k comes D steps late.
"""

from __future__ import annotations

import math
import random
from typing import Any

import pytest

from hilmesh.coordinator.predict import FALLBACK_AFTER, Predictor

DT = 0.01
D = 5  # steps in flight (50 ms)


def current(k: int) -> float:
    """A drive-cycle-like current: steps of +-100 A every 0.3 s on a slow sine."""
    return 60.0 * math.sin(0.5 * k * DT) + (100.0 if (k // 30) % 2 else -100.0)


def shadow(u: float) -> dict[str, float]:
    return {"V": 12.0 - 0.01 * u}


def hardware(k: int, u: float) -> dict[str, float]:
    return {"V": 12.0 - 0.014 * u + 0.3 + 0.2 * k * DT}


def run(
    steps: int,
    arrivals: list[tuple[int, int]] | None = None,
    predictor: Predictor | None = None,
) -> tuple[Predictor, dict[int, float]]:
    """Predict each step; deliver each measurement at its arrival step (default k + D).
    Returns the predictor and the prediction error of each step."""
    p = predictor if predictor is not None else Predictor(("I",), DT, {"I": 200.0})
    due: dict[int, list[int]] = {}
    for k, at in arrivals if arrivals is not None else [(k, k + D) for k in range(steps)]:
        due.setdefault(at, []).append(k)
    err = {}
    for k in range(steps):
        for j in due.pop(k, []):
            p.measured(j, hardware(j, current(j)))
        u = current(k)
        out = p.predict(k, {"I": u}, shadow(u))
        assert math.isfinite(out["V"])
        err[k] = out["V"] - hardware(k, u)["V"]
    return p, err


def rms(err: dict[int, float], since: int) -> float:
    tail = [e for k, e in err.items() if k >= since]
    return math.sqrt(sum(e * e for e in tail) / len(tail))


def test_the_prediction_converges_to_the_delayed_truth() -> None:
    p, err = run(1500)
    assert p.delay == D - 1, "steps in flight, counted from the k of the answers"
    # Holding the offset of step k - D (the simple method) is wrong by the current's change.
    hold = {k: -0.004 * (current(k) - current(k - D)) for k in range(D, 1500)}
    assert rms(err, 500) < 0.03
    assert rms(err, 500) < 0.1 * rms(hold, 500)
    assert p.counts.learned == 1500 - D and p.counts.too_old == 0


def test_lost_and_reordered_measurements_do_not_break_it() -> None:
    rnd = random.Random(3)
    arrivals = []
    for k in range(1500):
        if rnd.random() < 0.1:
            continue  # lost
        arrivals.append((k, k + D + rnd.randint(0, 4)))  # jitter: out of order
    arrivals.append((700, 710))  # a duplicate: matched once, then unmatched
    p, err = run(1500, arrivals)
    assert rms(err, 500) < 0.05
    assert p.counts.unmatched >= 1


def test_nan_never_reaches_the_output() -> None:
    p = Predictor(("I",), DT, {"I": 200.0})
    for k in range(50):
        p.predict(k, {"I": 10.0}, shadow(10.0))
    assert p.measured(0, {"V": math.nan}) is None
    assert p.measured(1, {"V": math.inf}) is None
    assert p.counts.not_finite == 2
    out = p.predict(50, {"I": math.nan}, shadow(10.0))  # an input with no value
    assert math.isfinite(out["V"])
    p.measured(50, hardware(50, 10.0))
    assert p.counts.not_finite == 3
    p.measured(2, {"V": 1e308})
    p.measured(3, {"V": -1e308})
    out = p.predict(51, {"I": 1e3}, shadow(1e3))
    assert math.isfinite(out["V"])


def test_a_measurement_beyond_the_window_is_counted_and_ignored() -> None:
    p, _ = run(600)
    before = p.predict(600, {"I": 10.0}, shadow(10.0))
    assert p.measured(600 - p.window - 10, {"V": 99.0}) is None
    assert p.counts.too_old == 1 and not p.fallback
    assert p.predict(601, {"I": 10.0}, shadow(10.0)) == pytest.approx(before, abs=0.01)


def test_a_delay_beyond_the_window_falls_back_to_the_offset_held_and_recovers() -> None:
    p = Predictor(("I",), DT, {"I": 200.0}, window=20)
    lines = []
    for k in range(200):
        u = current(k)
        p.predict(k, {"I": u}, shadow(u))
        if k >= 30:
            j = k - 30  # 30 steps late; the caller still has the shadow's output of step j
            line = p.measured(j, hardware(j, current(j)), shadow(current(j)))
            if line:
                lines.append(line)
    assert p.fallback and p.counts.too_old >= FALLBACK_AFTER
    assert len(lines) == 1 and "beyond the predictor's window of 20" in lines[0]
    # Today's method: the offset of the last step measured, held.
    held = hardware(169, current(169))["V"] - shadow(current(169))["V"]
    out = p.predict(200, {"I": 50.0}, shadow(50.0))
    assert out["V"] == pytest.approx(shadow(50.0)["V"] + held)
    line = p.measured(199, hardware(199, current(199)))  # in time again
    assert line is not None and "back within" in line and not p.fallback


# -- in the Binding -----------------------------------------------------------------------------
def compensated_binding(window: int | None = None) -> Any:
    from hilmesh.components import registry
    from hilmesh.coordinator.binding import Binding, Hardware
    from hilmesh.rig import BindingConfig
    from hilmesh.similitude.law import ScalingLaw

    proto_name = "deka-6tagm-pack30"
    spec, proto = registry.spec("battery"), registry.rating(proto_name)
    cfg = BindingConfig(
        name="battery",
        component="battery",
        prototype=proto_name,
        station="cycler",
        initial={"SOC": 0.5},
        T_b=0.0,
        compensate=True,
    )
    b = Binding(cfg, spec, proto, registry.model(proto), DT)
    hw = registry.rating("deka-6tagm")
    b.attach(Hardware("cycler", hw, {}), ScalingLaw(spec, proto, hw))
    b.switch("hardware", 0.0)
    if window is not None:
        b.on_input(0, 0.0, {"I": 1.0}, now=0.0)
        assert b.predictor is not None
        b.predictor.window = window
    return b


def test_measurements_lost_by_the_link_do_not_go_stale_in_the_binding() -> None:
    """A lossy link: the binding forgets a predicted step whose measurement did not come when
    newer ones have, so the staleness watchdog does not take the loss for a frozen station."""
    b = compensated_binding()
    sent = {}
    for k in range(100):
        r = b.on_input(k, k * DT, {"I": 10.0}, now=k * DT)
        assert r.outputs and r.outputs[0].source == "predicted"
        sent[k] = r.model_out["V"]  # type: ignore[index]
        j = k - D
        if j >= 0 and j % 10 != 3:  # every tenth measurement lost
            assert not b.on_measurement(j, {"V": (sent[j] + 1.0) / 30.0, "I": 10.0}).outputs
    assert b.counters.lost_meas == 9
    # Only the steps in flight and the one lost within the last LOST_AFTER steps are pending.
    assert sorted(b.pending) == [93, *range(95, 100)]


def test_a_delay_beyond_the_window_is_an_event_of_the_binding() -> None:
    b = compensated_binding(window=10)
    sent = {0: 0.0}
    events = []
    for k in range(1, 80):
        r = b.on_input(k, k * DT, {"I": 10.0}, now=0.0)
        sent[k] = r.model_out["V"]  # type: ignore[index]
        j = k - 20  # 20 steps in flight, the window 10
        if j >= 1:
            events += b.on_measurement(j, {"V": (sent[j] + 1.0) / 30.0, "I": 10.0}).events
        assert r.outputs and math.isfinite(r.outputs[0].signals["V"])
    assert [kind for kind, _ in events] == ["compensation"]
    assert "beyond the predictor's window of 10" in events[0][1]["what"]
    # Today's method meanwhile: the last offset held (+1 V).
    r = b.on_input(80, 0.8, {"I": 10.0}, now=0.0)
    assert r.outputs[0].signals["V"] == pytest.approx(r.model_out["V"] + 1.0, abs=1e-6)  # type: ignore[index]


def test_a_prediction_far_beyond_every_residual_seen_is_bounded() -> None:
    from hilmesh.coordinator.predict import Predictor

    p = Predictor(inputs=("I",), dt=0.01, scale={"I": 10.0})
    for k in range(200):  # a residual of 0.1 that grows a little with I, for small I
        i = 1.0 + 0.01 * (k % 7)
        p.predict(k, {"I": i}, {"V": 12.0})
        p.measured(k, {"V": 12.1 + 0.01 * i}, {"V": 12.0})
    out = p.predict(200, {"I": 1e6}, {"V": 12.0})  # an input far outside what it learned on
    assert abs(out["V"] - 12.0) <= 0.2 and p.counts.bounded == 1, (out, p.counts)
