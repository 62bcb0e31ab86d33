"""The predictor on a synthetic unit whose residual is a filter of the current (pure logic).

The plant: the shadow answers y_m = 300 - 0.1 u; the hardware differs from it as two batteries
do: a resistance (-0.02 u), a polarisation of its own (first order, 2 s, -0.01 V/A), a charge
(another capacity: -0.0004 V per A s) and, on the measurement, the instrument's noise. The
current is a drive cycle's: set once a second (the cycle's speed points), ramping in between,
from rest. Each answer comes D steps late.
"""

from __future__ import annotations

import math
import random

from hilmesh.coordinator.predict import Predictor

DT = 0.01
D = 10  # steps in flight (50 ms each way)
NOISE = 0.06


def cycle(steps: int, seed: int = 5) -> list[float]:
    """A current from rest that jumps once a second and ramps within it (A)."""
    rnd = random.Random(seed)
    out, level, ramp = [], 0.0, 0.0
    for k in range(steps):
        if k % 100 == 0:
            level, ramp = rnd.uniform(-80.0, 110.0), rnd.uniform(-20.0, 20.0)
        out.append(level + ramp * (k % 100) * DT)
    return out


class Unit:
    """The hardware's true answer to each step, and the residual's parts."""

    def __init__(self) -> None:
        self.v_c = 0.0
        self.charge = 0.0

    def answer(self, u: float) -> float:
        a = math.exp(-DT / 2.0)
        v = 300.0 - 0.12 * u + self.v_c - 0.0004 * self.charge
        self.v_c = a * self.v_c + (1.0 - a) * (-0.01 * u)
        self.charge += u * DT
        return v


def run(steps: int, noise: float = NOISE) -> dict[int, float]:
    """The prediction's error against the true answer, per step."""
    p = Predictor(("I",), DT, {"I": 200.0})
    unit = Unit()
    rnd = random.Random(11)
    current = cycle(steps)
    measured: dict[int, float] = {}
    err = {}
    for k, u in enumerate(current):
        if k - D in measured:
            p.measured(k - D, {"V": measured.pop(k - D)})
        out = p.predict(k, {"I": u}, {"V": 300.0 - 0.1 * u})
        true = unit.answer(u)
        measured[k] = true + rnd.gauss(0.0, noise)
        err[k] = out["V"] - true
    return err


def rms(err: dict[int, float], since: int, until: int | None = None) -> float:
    tail = [e for k, e in err.items() if k >= since and (until is None or k < until)]
    return math.sqrt(sum(e * e for e in tail) / len(tail))


def test_a_residual_that_filters_the_current_is_followed_through_current_steps() -> None:
    """An offset + slope + trend over a short memory lags the polarisation and the charge at
    each current step (a ramp between the steps cannot tell a slope from a trend), and
    passes the noise on; the filter bank spans them (the polarisation's 2 s only roughly:
    no pole of the bank sits there) over a long memory. The offset held or the short-memory
    fit alone is wrong by about 0.4 V here."""
    noisy = rms(run(3000), 1000)
    assert noisy < 0.2, noisy
    clean = rms(run(3000, noise=0.0), 1000)
    assert clean < 0.25, clean


def test_the_start_from_rest_stays_bounded() -> None:
    """Into current steps with nothing learned yet, no fit's extrapolation runs away."""
    err = run(300, noise=0.0)
    assert max(abs(e) for e in err.values()) < 2.0
    assert rms(err, 0) < 0.3, rms(err, 0)
