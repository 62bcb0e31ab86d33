"""A station's safe envelope: clamp every command before the driver, check every measurement.

Pure functions and small values, no I/O, so the rules that keep hardware safe can be tested
exhaustively. Commands are clamped (amplitude, then nothing can leave the window) after a rate
limit relative to the last applied setpoint; a measurement outside its window is a fault, because
the station cannot clamp what the instrument does.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hilmesh.errors import ConfigError
from hilmesh.similitude.envelope import Violation, Window, violation


@dataclass(frozen=True)
class Clamp:
    """One setpoint the station changed: what was asked, what went to the driver, and why."""

    signal: str
    requested: float
    applied: float
    reason: str  # "limit", "rate" or "not finite"


@dataclass(frozen=True)
class Envelope:
    """Amplitude windows (command and measured signals) and rate limits (per second), SI."""

    limits: Mapping[str, Window] = field(default_factory=dict)
    rate_limits: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for sig, (lo, hi) in self.limits.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConfigError("station limits", f"window [{lo}, {hi}] is not lo < hi", sig)
        for sig, rate in self.rate_limits.items():
            if not (math.isfinite(rate) and rate > 0):
                raise ConfigError("station rate limits", f"must be positive, got {rate}", sig)

    def to_dict(self) -> dict[str, object]:
        return {
            "limits": {sig: [lo, hi] for sig, (lo, hi) in self.limits.items()},
            "rate_limits": dict(self.rate_limits),
        }


def merge(rig: Mapping[str, Window], rating: Mapping[str, Window]) -> dict[str, Window]:
    """The rig's windows win; the rating fills in the signals the rig leaves out."""
    return {**rating, **rig}


class CommandLimiter:
    """Clamps commands against an Envelope, rate-limited relative to the last applied setpoint.

    The time a command is granted is the caller's (the station's own clock: steps advanced times
    its hardware step), never a time from the wire. After a safe state the reference is the safe
    setpoint (zero), so arming never lets a step jump from zero past the rate limit.
    """

    __slots__ = ("_last", "envelope")

    def __init__(self, envelope: Envelope) -> None:
        self.envelope = envelope
        self._last: dict[str, float] = {}

    def reset(self, values: Mapping[str, float] | None = None) -> None:
        """Set the rate reference (after safe(): zeros)."""
        self._last = dict(values or {})

    def __call__(
        self, setpoints: Mapping[str, float], dt: float
    ) -> tuple[dict[str, float], tuple[Clamp, ...]]:
        """The setpoints to apply `dt` seconds of hardware time after the last, and what changed."""
        if not 0.0 < dt < math.inf:  # NaN, negative, zero or unbounded: no movement granted
            dt = 0.0
        limits = self.envelope.limits
        rates = self.envelope.rate_limits
        out: dict[str, float] = {}
        clamps: list[Clamp] | None = None
        for sig, value in setpoints.items():
            applied = value
            reason = ""
            if not math.isfinite(value):
                reason = "not finite"
                applied = self._last.get(sig, 0.0) if value != value else value
            rate = rates.get(sig)
            if rate is not None:
                ref = self._last.get(sig, 0.0)
                step = rate * dt
                if applied > ref + step:
                    applied, reason = ref + step, reason or "rate"
                elif applied < ref - step:
                    applied, reason = ref - step, reason or "rate"
            window = limits.get(sig)
            if window is not None:
                lo, hi = window
                if applied < lo:
                    applied, reason = lo, reason or "limit"
                elif applied > hi:
                    applied, reason = hi, reason or "limit"
            if not math.isfinite(applied):  # no window and no rate: infinity cannot go out
                applied = self._last.get(sig, 0.0)
                reason = "not finite"
            out[sig] = applied
            if reason:
                if clamps is None:
                    clamps = []
                clamps.append(Clamp(sig, value, applied, reason))
        self._last.update(out)
        return out, tuple(clamps) if clamps else ()


def outside(
    measured: Mapping[str, float],
    limits: Mapping[str, Window],
    signals: Iterable[str],
    also: Mapping[str, float] | None = None,
) -> Violation | None:
    """The first measured signal of `signals` outside its window or not finite, else None;
    then the same of `also` (what a station published under an inserted fault), if another."""
    bad = violation(measured, limits, signals)
    if bad is None and also is not None and also is not measured:
        return violation(also, limits, signals)
    return bad


def first_non_finite(values: Mapping[str, float]) -> tuple[str, float] | None:
    """The first (name, value) that is not a finite number, else None."""
    for sig, value in values.items():
        if not math.isfinite(value):
            return sig, value
    return None


def clamp_detail(clamps: Sequence[Clamp], envelope: Envelope) -> dict[str, Any]:
    """What a clamp event reports per signal: asked, applied, why, and the limits in force."""
    out: dict[str, Any] = {}
    for c in clamps:
        window = envelope.limits.get(c.signal)
        out[c.signal] = {
            "requested": c.requested if math.isfinite(c.requested) else repr(c.requested),
            "applied": c.applied,
            "reason": c.reason,
            "limit": list(window) if window else None,
            "rate": envelope.rate_limits.get(c.signal),
        }
    return out


def limit_signals(
    limits: Mapping[str, object], inputs: Sequence[str], outputs: Sequence[str]
) -> list[str]:
    """Names in a limits table that are neither inputs nor outputs of the component."""
    known = set(inputs) | set(outputs)
    return sorted(sig for sig in limits if sig not in known)
