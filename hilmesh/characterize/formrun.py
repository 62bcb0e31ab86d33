"""The model form at the run's own currents: the hardware driven by the cycle's scaled current,
against its own rating under the same current.

The r^2 floor (`floor`) reads the form from the characterisation profile's residual and carries
it in proportion to the run's RMS current: a linear reading. A battery leaves it where its
kinetics do (the Butler-Volmer charge-transfer drop grows like asinh(I/I0), not like I; the
capacity falls with rate), so a run at several times the profile's current departs from its
rating by far more than the floor says. Before the run the run's hardware current is known:
the vehicle model on its cycle with the prototype in the loop, times the current gain. Driving
the hardware open loop with that current (on its cycler, from the rest voltage its rating has
at the run's start) and the rating's model beside it on the same current characterises the form
where the run will take it: their difference, rescaled with the output gain, is the form's part
of the run's error step by step. The pi-mismatch trace and this one share the current, so the
run's error is their sum, not their quadrature (`combined`).

Here the hardware is the plant that would stand behind the instrument (`hilmesh.plants`: the
fitted stand-in of a `NAME-fitted` rating). Where the hardware cannot take the cycle's current
(its cut-off voltage, its rating's current limits) the characterisation stops; what the form does
after that is unknown, and the prediction built on it is a lower bound.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hilmesh.errors import HilmeshError
from hilmesh.plants import PlantTrip

FORM_DT = 0.1  # s: the characterisation's sampling (the form's dynamics are seconds and slower)


@dataclass(frozen=True)
class FormRun:
    """The hardware against its rating on the run's hardware current (prototype volts)."""

    source: str  # what stood for the hardware
    trace: np.ndarray = field(repr=False)  # (plant - rating) x gain_v per run step; 0 past a stop
    dt: float  # the characterisation's step
    gain_v: float
    current_rms_a: float  # of the whole run's hardware current
    current_peak_a: float  # max |I| of the whole run's hardware current
    steps: int  # run steps
    done: int  # run steps the characterisation reached
    stopped: str | None = None  # why it could not go on (None: it covered the run)

    @property
    def lower_bound(self) -> bool:
        return self.stopped is not None

    @property
    def rms(self) -> float:
        """Bias-removed RMS of the form's part over the run (0 past a stop)."""
        return float(np.std(self.trace)) if self.steps else 0.0

    @property
    def bias(self) -> float:
        return float(np.mean(self.trace)) if self.steps else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": "run",
            "rms_v": self.rms,
            "bias_v": self.bias,
            "source": self.source,
            "dt": self.dt,
            "gain_v": self.gain_v,
            "current_rms_a": self.current_rms_a,
            "current_peak_a": self.current_peak_a,
            "steps": self.steps,
            "steps_done": self.done,
            "stopped": self.stopped,
            "lower_bound": self.lower_bound,
        }


def block_mean(x: np.ndarray, m: int) -> np.ndarray:
    """Means of x over consecutive blocks of m samples (the last block may be shorter): the
    current a cycler holds over each of its longer steps carries the same charge."""
    x = np.asarray(x, dtype=float)
    if m <= 1:
        return x.copy()
    edges = np.arange(0, len(x), m)
    return np.add.reduceat(x, edges) / np.diff(np.append(edges, len(x)))


def beyond(current: np.ndarray, limits: tuple[float, float] | None) -> int | None:
    """The first sample whose current lies outside the rating's current limits (None: none)."""
    if limits is None:
        return None
    lo, hi = limits
    out = np.flatnonzero((current < lo) | (current > hi))
    return int(out[0]) if len(out) else None


def departure(
    plant: Any,
    plant_state: Any,
    rating: Any,
    rating_state: Any,
    current: Sequence[float] | np.ndarray,
    dt: float,
) -> tuple[np.ndarray, str | None]:
    """V_plant - V_rating (hardware volts) under the same current, step by step: two Models
    (`step(state, {"I": i}, dt) -> (state, {"V": v})`). Stops at the first step the plant
    cannot take (PlantTrip), with its message; the trace is then as long as what was done."""
    out = np.empty(len(current))
    for k, i in enumerate(current):
        try:
            plant_state, p = plant.step(plant_state, {"I": float(i)}, dt)
        except PlantTrip as exc:
            return out[:k], str(exc)
        rating_state, r = rating.step(rating_state, {"I": float(i)}, dt)
        out[k] = float(p["V"]) - float(r["V"])
    return out, None


def form_at_run(
    plant: Any,
    rating: Any,
    rating_state: Any,
    current: np.ndarray,
    dt: float,
    gain_v: float,
    source: str,
    current_limits: tuple[float, float] | None = None,
) -> FormRun:
    """The form's part of a run whose hardware carries `current` (A, one value per run step of
    `dt`): the plant started at the rating's rest voltage at `rating_state`, both driven at
    FORM_DT (the run's current averaged over each step) or at dt when that is longer, the
    difference held over the run's steps and rescaled by `gain_v`."""
    current = np.asarray(current, dtype=float)
    n = len(current)
    m = max(1, round(FORM_DT / dt))
    stop = beyond(current, current_limits)
    stopped = None
    if stop is not None:
        lo, hi = current_limits  # type: ignore[misc]
        stopped = (
            f"the cycle asks {current[stop]:.4g} A at {stop * dt:.4g} s, outside the rating's "
            f"current limits [{lo:.4g}, {hi:.4g}] A"
        )
    reach = n if stop is None else stop
    drive = block_mean(current[:reach], m)[: reach // m if stop is not None else None]
    v_rest = float(rating.step(rating_state, {"I": 0.0}, 0.0)[1]["V"])
    try:
        plant_state = plant.initial(V_rest=v_rest)
    except HilmeshError as exc:
        return _run(source, np.zeros(n), 0, m * dt, gain_v, current, f"cannot start: {exc}")
    diff, trip = departure(plant, plant_state, rating, rating_state, drive, m * dt)
    if trip is not None:
        stopped = f"{trip} (at {len(diff) * m * dt:.4g} s)"
    trace = np.zeros(n)
    done = min(n, len(diff) * m)
    trace[:done] = np.repeat(diff, m)[:done] * gain_v
    return _run(source, trace, done, m * dt, gain_v, current, stopped)


def _run(
    source: str,
    trace: np.ndarray,
    done: int,
    dt: float,
    gain_v: float,
    current: np.ndarray,
    stopped: str | None,
) -> FormRun:
    rms = float(np.sqrt(np.mean(current * current))) if len(current) else 0.0
    peak = float(np.max(np.abs(current))) if len(current) else 0.0
    return FormRun(source, trace, dt, gain_v, rms, peak, len(trace), done, stopped)


def combined(pi_error: np.ndarray, form: FormRun) -> float:
    """Bias-removed RMS of the run's predicted error: the pi-mismatch trace plus the form's.
    A lower bound when the form stopped short (its part after the stop is unknown)."""
    total = np.asarray(pi_error, dtype=float) + form.trace
    return float(np.std(total))


def hardware_plant(rating: Any) -> tuple[Any, str] | None:
    """The plant that stands for `rating`'s hardware on the bench, and what it is: for a
    `NAME-fitted` rating (what characterising NAME's fitted stand-in gives), that stand-in. None
    otherwise (a printed rating's hardware is the real battery, which is not here), or without
    PyBaMM."""
    from hilmesh.plants import plant_model
    from hilmesh.plants.standin import FITTED, shipped

    if rating.component != "battery" or not rating.name.endswith(FITTED):
        return None
    standin = shipped(rating.name)
    if standin is None:
        return None
    try:
        plant = plant_model(rating, "pybamm")
    except HilmeshError:
        return None
    return plant, f"fitted stand-in plants/standins/{standin.rating}.toml"


def reached(pi_error: np.ndarray, form: FormRun) -> float:
    """`combined` over the steps the characterisation reached: what a run whose hardware stops
    where its characterisation did (the same cut-off) shows up to there."""
    total = np.asarray(pi_error, dtype=float)[: form.done] + form.trace[: form.done]
    return float(np.std(total)) if form.done else 0.0
