"""Keeping the shadow model's state aligned with the hardware it stands in for.

The shadow model runs in the prototype domain on the same inputs as the hardware, so that a
fault or an off-line switch finds a model already where the hardware was. Two corrections keep
it there; each kind implements them on its Model (`correct`, `align_to_rest`), so this module
knows no kind:

- `correct`: each step, the state is moved by what the hardware actually received rather than
  what was commanded (storage: counting the rescaled *measured* current, which differs from the
  command by clamps and by the instrument's response);
- `align_to_rest`: when hardware comes on line, the state is re-initialised from the measured
  rest output (battery: SOC from the rest voltage less the shadow's polarisation, through
  V_OC(SOC); ultracapacitor: V_OC). `realign` does it and says by how much the shadow's
  outputs moved, so the binding keeps that move away from the vehicle and reports it.

Kinds without a state the hardware can reveal (motor, engine, fuel cell) pass through.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hilmesh.similitude.envelope import violation, worded

Window = tuple[float, float]


def correct(
    model: Any,
    state: Any,
    commanded: Mapping[str, float],
    measured: Mapping[str, float],
    dt: float,
) -> Any:
    """The state after replacing the commanded input of the last step by the measured one."""
    return model.correct(state, commanded, measured, dt)


def align_to_rest(model: Any, state: Any, rest: Mapping[str, float]) -> Any:
    """The state that explains a rest measurement (prototype domain, zero input)."""
    return model.align_to_rest(state, rest)


@dataclass(frozen=True)
class Realignment:
    """A re-alignment of the shadow to a rest measurement: the states before and after, the
    rest outputs it came from (prototype domain) and the move of the shadow's outputs."""

    state: Any
    before: dict[str, float]
    after: dict[str, float]
    rest: dict[str, float]
    shift: dict[str, float]

    @property
    def changed(self) -> bool:
        return self.before != self.after


def realign(
    model: Any,
    state: Any,
    rest: Mapping[str, float],
    inputs: Mapping[str, float],
    dt: float,
    unit: Any,
    rested: float,
) -> Realignment:
    """Align `state` to a rest measurement; `shift` is what the aligned shadow answers for
    `inputs` less what the old one does (the jump the alignment would put on the outputs).

    `unit` is the hardware's last known state (the shadow's while it ran on the hardware, or
    the initial one) and `rested` how long (s) the hardware has been at rest since: the shadow
    ran the vehicle's inputs meanwhile, the hardware did not, so the alignment starts from
    `unit` stepped at rest over that time (a polarisation relaxed as the hardware's did)."""
    base = model.step(unit, dict.fromkeys(inputs, 0.0), max(0.0, rested))[0]
    new = align_to_rest(model, base, rest)
    if new is base:
        new = state  # nothing to align (a kind without a state the hardware reveals)
    shift: dict[str, float] = {}
    if new is not state:
        _, old_out = model.step(state, inputs, dt)
        _, new_out = model.step(new, inputs, dt)
        shift = {n: new_out[n] - old_out[n] for n in new_out if n in old_out}
    return Realignment(new, model.observe(state), model.observe(new), dict(rest), shift)


def plausible(
    outputs: Mapping[str, float], windows: Mapping[str, tuple[float, float]]
) -> str | None:
    """Why a shadow step's outputs cannot be fed to the vehicle, or None if they can.

    `windows` is the prototype's physical envelope per output (its rating's window widened by
    half its span on each side: a shadow outside it has diverged, it is not just loaded hard).
    """
    return worded(
        violation(outputs, windows),
        "{name} = {v!r}",
        "{name} = {v:.6g} outside [{lo:.6g}, {hi:.6g}]",
    )
