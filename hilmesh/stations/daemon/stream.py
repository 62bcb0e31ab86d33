"""The k and t of a station's command stream, checked on the station's own clock.

A command names its step k and its hardware time t; both come from the wire, so neither may
steer the rate limits: a t of 1e9 would otherwise allow any jump. The station knows its own
hardware step dt_H from the rig (the step, times the binding's time factor when the rig scales
time), so the time it grants a command is the number of steps k advanced times dt_H:

- the first command of a stream (after arm, a command timeout, safe or reset) sets the
  baseline t0 - k0 x dt_H and is granted one step;
- k must advance: k <= the last admitted k is refused;
- while commands flow, k may skip at most `max_gap` steps (a lost message or two); after a
  pause (no command for a while, e.g. the binding ran on its model) the next command may skip
  any number of steps but is granted one step only, because the instrument held its setpoint;
- t must be k x dt_H from the baseline, within half a step; anything else is refused.

Pure: no clock, no I/O, so every rule is tested exhaustively.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MAX_GAP = 100
"""Steps k may skip between two commands while a stream flows (e.g. 0.1 s at 1 kHz)."""


@dataclass(frozen=True, slots=True)
class Admitted:
    """A command that may go on: `elapsed` hardware time it is granted (the rate limits' dt)
    and `t`, its time on the station's grid (baseline + k x dt_H), which the driver gets."""

    elapsed: float
    t: float


@dataclass(frozen=True, slots=True)
class Refused:
    """A command that must not reach the driver: `what` is "k" or "t", `reason` one line."""

    what: str
    reason: str


class CommandStream:
    """The baseline and last admitted k of one command stream."""

    __slots__ = ("_base", "_last_k", "_paused", "max_gap", "step")

    def __init__(self, step: float, max_gap: int = MAX_GAP) -> None:
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"step must be a positive number of seconds, got {step!r}")
        if max_gap < 1:
            raise ValueError(f"max_gap must be >= 1, got {max_gap!r}")
        self.step = step
        self.max_gap = max_gap
        self._base: float | None = None
        self._last_k = -1
        self._paused = True

    @property
    def started(self) -> bool:
        return self._base is not None

    @property
    def last_k(self) -> int | None:
        return self._last_k if self._base is not None else None

    def restart(self) -> None:
        """A new stream: the next command sets the baseline (after arm, timeout, safe, reset)."""
        self._base = None
        self._last_k = -1
        self._paused = True

    def pause(self) -> None:
        """No command for a while: the next one may skip steps, and is granted one step."""
        self._paused = True

    def admit(self, k: int, t: float) -> Admitted | Refused:
        """Admit command (k, t) or say why not; an admitted command advances the stream."""
        step = self.step
        if self._base is None:
            self._base = t - k * step
            self._last_k = k
            self._paused = False
            return Admitted(step, t)
        last = self._last_k
        if k <= last:
            return Refused("k", f"k={k} does not advance (last applied k={last})")
        gap = k - last
        if gap > self.max_gap and not self._paused:
            return Refused(
                "k", f"k={k} skips {gap} steps after k={last} (at most {self.max_gap} in a stream)"
            )
        expected = self._base + k * step
        if not abs(t - expected) <= 0.5 * step:
            return Refused(
                "t",
                f"t={t:.9g} s is {t - expected:+.3g} s off k x step "
                f"({expected:.9g} s, step {step:.6g} s)",
            )
        elapsed = step if self._paused else gap * step
        self._last_k = k
        self._paused = False
        return Admitted(elapsed, expected)
