"""Keeping the shadow model's state aligned with the hardware it stands in for.

The shadow model runs in the prototype domain on the same inputs as the hardware, so that a
fault or an off-line switch finds a model already where the hardware was. Two corrections keep
it there; each kind implements them on its Model (`correct`, `align_to_rest`), so this module
knows no kind:

- `correct`: each step, the state is moved by what the hardware actually received rather than
  what was commanded (storage: counting the rescaled *measured* current, which differs from the
  command by clamps and by the instrument's response);
- `align_to_rest`: when hardware comes on line, the state is re-initialised from the measured
  rest output (battery: SOC from the rest voltage through V_OC(SOC); ultracapacitor: V_OC).

Kinds without a state the hardware can reveal (motor, engine, fuel cell) pass through.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any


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


def plausible(
    outputs: Mapping[str, float], windows: Mapping[str, tuple[float, float]]
) -> str | None:
    """Why a shadow step's outputs cannot be fed to the vehicle, or None if they can.

    `windows` is the prototype's physical envelope per output (its rating's window widened by
    half its span on each side: a shadow outside it has diverged, it is not just loaded hard).
    """
    for name, v in outputs.items():
        if not math.isfinite(v):
            return f"{name} = {v!r}"
        w = windows.get(name)
        if w is not None and not w[0] <= v <= w[1]:
            return f"{name} = {v:.6g} outside [{w[0]:.6g}, {w[1]:.6g}]"
    return None
