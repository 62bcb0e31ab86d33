"""The error of one output signal between two traces: bias, RMS with and without it, max, drift.

Pure functions of arrays, one record per signal, so that a motor's torque and current (or a fuel
cell's power and hydrogen flows) are each reported in their own prototype units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SignalError:
    """What `error = test - reference` of one signal amounts to over a run (prototype units)."""

    signal: str
    unit: str
    bias: float
    rms: float  # bias removed (the thesis's Sec. 5.2 figure)
    rms_biased: float  # plain RMS (the thesis's Secs. 2.3, 3.2 and 4.3 figures)
    max_abs: float
    drift: float  # least-squares linear trend, end minus start of the run
    scale: float  # the prototype's characteristic value of the signal (its group's denominator)
    initial: float  # the reference's first value
    n: int

    @property
    def pct_of_scale(self) -> float:
        return 100.0 * self.rms / abs(self.scale) if self.scale else math.nan

    @property
    def pct_of_initial(self) -> float:
        return 100.0 * self.rms / abs(self.initial) if self.initial else math.nan

    def normalised(self) -> float:
        """The bias-removed RMS in units of the signal's scale (a pi-group's error): errors of
        different signals add up in this form."""
        return self.rms / abs(self.scale) if self.scale else self.rms

    def to_dict(self) -> dict[str, Any]:
        return {
            "unit": self.unit,
            "bias": self.bias,
            "rms": self.rms,
            "rms_biased": self.rms_biased,
            "max": self.max_abs,
            "drift": self.drift,
            "scale": self.scale,
            "rms_pct_of_scale": _finite(self.pct_of_scale),
            "steps": self.n,
        }


def signal_error(
    signal: str,
    unit: str,
    t: np.ndarray,
    test: np.ndarray,
    reference: np.ndarray,
    scale: float,
) -> SignalError:
    """The statistics of test - reference over the steps of `t`."""
    diff = np.asarray(test, dtype=float) - np.asarray(reference, dtype=float)
    n = len(diff)
    if n == 0:
        return SignalError(signal, unit, 0.0, 0.0, 0.0, 0.0, 0.0, scale, math.nan, 0)
    bias = float(np.mean(diff))
    centred = diff - bias
    return SignalError(
        signal,
        unit,
        bias,
        float(np.sqrt(np.mean(centred * centred))),
        float(np.sqrt(np.mean(diff * diff))),
        float(np.max(np.abs(diff))),
        drift(t, diff),
        scale,
        float(reference[0]),
        n,
    )


def drift(t: np.ndarray, diff: np.ndarray) -> float:
    """The linear trend of `diff` over the run, end minus start: what accumulates (as the EV
    run's error did in thesis Sec. 5.2), as opposed to what follows the input."""
    if len(t) < 2 or not np.any(diff != diff[0]):
        return 0.0
    slope = float(np.polyfit(t, diff, 1)[0])
    return slope * float(t[-1] - t[0])


def centred_rms(x: np.ndarray) -> float:
    c = x - float(np.mean(x))
    return float(np.sqrt(np.mean(c * c)))


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
