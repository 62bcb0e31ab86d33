"""Bumpless transfer between a binding's two sources (hardware and model).

At a switch the output must not jump, and it must not stand still either: the step the switch
happens in may be a current step, and the vehicle must see that step's response. So the offset
is taken between the two sources at one step, the old source's value being its continuation:
the vehicle's last output plus the new source's change since that output (`continuation`), the
old source's dynamics being unknown once it is gone. Two methods, both pure functions of
prototype time, so a lockstep run is deterministic:

- offset decay: the offset (old - new) at the switch is added to the new source and decays
  with time constant T_b; the new source's dynamics pass through at once.
- crossfade: the offset falls linearly to zero over T_b (a blend from the old source to the
  new, where the old one is followed through the new one's changes); a live old source passed
  to `mix` is blended as is.

T_b = 0 is a hard switch (the jump shows), which is what tests compare against.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from hilmesh.mesh.vocab import Source as Src

Method = Literal["offset", "crossfade"]
# The two sources a binding switches between (a member equals its string: a test's "hardware"
# still compares equal at run time).
Target = Literal[Src.HARDWARE, Src.MODEL]
Source = Target  # the name callers import


@dataclass(frozen=True, slots=True)
class Transfer:
    """One switch in progress: when it started, from what, and the discontinuity it absorbs."""

    to: Source
    t0: float
    method: Method
    T_b: float
    offset: Mapping[str, float]  # old - new at the switch, per signal

    def done(self, t: float) -> bool:
        if self.T_b <= 0.0:
            return True
        horizon = 8.0 * self.T_b if self.method == "offset" else self.T_b
        return t - self.t0 >= horizon


def start(
    to: Source,
    t0: float,
    old: Mapping[str, float],
    new: Mapping[str, float],
    method: Method,
    T_b: float,
) -> Transfer:
    """Begin a transfer at prototype time t0 from the `old` outputs to the `new` ones."""
    offset = {name: old[name] - new[name] for name in new if name in old}
    return Transfer(to=to, t0=t0, method=method, T_b=T_b, offset=offset)


def continuation(
    last_out: Mapping[str, float], last_ref: Mapping[str, float], ref: Mapping[str, float]
) -> dict[str, float]:
    """The old source carried on to a step: the vehicle's last output plus the change of the
    reference (the shadow model, in one basis) from that output's step to this one. Signals
    never published carry no history and take the reference's value."""
    out = dict(ref)
    for name, v in ref.items():
        if name in last_out and name in last_ref:
            out[name] = v + (last_out[name] - last_ref[name])
    return out


def mix(
    transfer: Transfer, t: float, new: Mapping[str, float], old: Mapping[str, float] | None = None
) -> dict[str, float]:
    """The output at time t while `transfer` runs; `old` is the old source if still live."""
    if transfer.T_b <= 0.0:
        return dict(new)
    elapsed = max(0.0, t - transfer.t0)
    out = dict(new)
    if transfer.method == "offset":
        decay = math.exp(-elapsed / transfer.T_b)
        for name, d in transfer.offset.items():
            out[name] = new[name] + d * decay
        return out
    w = min(1.0, elapsed / transfer.T_b)
    if old is None:
        for name, d in transfer.offset.items():
            out[name] = new[name] + (1.0 - w) * d
        return out
    for name in new:
        if name in old:
            out[name] = (1.0 - w) * old[name] + w * new[name]
    return out
