"""The hardware's window in a simulated run: commands held at its limits, outputs that leave it.

The same rules as the mesh: the coordinator holds each scaled command inside the station's window
(the rating's limits, a rig's limits in their place), and a measured output outside its window
trips the binding back to the model. So a prediction counts the commands held per input signal
and notes the first output that would have tripped the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from hilmesh.similitude.envelope import rating_windows
from hilmesh.similitude.spec import Rating, Spec

Limits = Mapping[str, tuple[float, float]]


@dataclass(frozen=True)
class Trip:
    """The first hardware output outside its window: where a mesh run falls back to the model."""

    signal: str
    k: int
    t: float  # s, prototype time
    value: float  # hardware domain
    lo: float
    hi: float
    held: int = 0  # commands held at a limit before it


def windows(
    hardware: Rating, spec: Spec, override: Limits | None = None
) -> dict[str, tuple[float, float]]:
    """The station's windows for a hardware rating: the rating's limits, `override` (a rig's
    limits) in their place where it names a signal."""
    signals = set(spec.inputs) | set(spec.outputs)
    out = {s: w for s, w in rating_windows(hardware.limits).items() if s in signals}
    out.update(override or {})
    return out


class Window:
    """Holds commands inside the window and counts them; notes the first output outside it."""

    __slots__ = ("clamped", "commands", "outputs", "trip")

    def __init__(self, spec: Spec, limits: Limits) -> None:
        ins, outs = set(spec.inputs), set(spec.outputs)
        self.commands = tuple((n, lo, hi) for n, (lo, hi) in limits.items() if n in ins)
        self.outputs = tuple((n, lo, hi) for n, (lo, hi) in limits.items() if n in outs)
        self.clamped: dict[str, int] = {n: 0 for n, _, _ in self.commands}
        self.trip: Trip | None = None

    def hold(self, command: dict[str, float]) -> None:
        """Clamp a hardware-domain command in place (the coordinator's rule)."""
        for name, lo, hi in self.commands:
            v = command[name]
            if v < lo or v > hi:
                command[name] = lo if v < lo else hi
                self.clamped[name] += 1

    def check(self, k: int, t: float, outputs: Mapping[str, float]) -> None:
        """Note the first hardware-domain output outside its window (or not finite)."""
        if self.trip is not None:
            return
        for name, lo, hi in self.outputs:
            v = outputs[name]
            if not (lo <= v <= hi) or not math.isfinite(v):
                self.trip = Trip(name, k, t, v, lo, hi, self.total)
                return

    @property
    def total(self) -> int:
        return sum(self.clamped.values())
