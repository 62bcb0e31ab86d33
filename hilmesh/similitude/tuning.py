"""What a live change of a parameter is checked by, wherever it is made (station or coordinator).

A tunable's value comes from an operator as text with units; it is turned into SI against the
parameter's unit, and a limit may only move inward: `inward` refuses a window wider than the one
loaded. Pure; each refusal is one line naming the parameter.
"""

from __future__ import annotations

import math
import re
from typing import Any

from hilmesh.errors import HilmeshError

_WINDOW = re.compile(r"^\s*\[?\s*(.+?)\s*(?:,|\.\.)\s*(.+?)\s*\]?\s*$")


class TuneError(HilmeshError):
    """A change refused; one line saying why."""


def quantity(text: Any, unit: str, what: str) -> float:
    """`text` ("2 V", 2.0) in SI against `unit`; TuneError if it is not one."""
    from hilmesh.similitude.units import UnitError, to_si

    try:
        return to_si(text, unit)
    except UnitError as exc:
        raise TuneError(f"{what}: {exc}") from None


def inward(value: Any, unit: str, what: str, edge: tuple[float, float], of: str) -> list[float]:
    """A window `"[LO, HI]"` (or a pair) with units, in SI, inside `edge` (the window `of` says
    was loaded): a limit may tighten and come back, never widen."""
    if isinstance(value, list | tuple) and len(value) == 2:
        lo_t, hi_t = value
    else:
        m = _WINDOW.match(value) if isinstance(value, str) else None
        if m is None:
            raise TuneError(f'{what}: a window is "[LO, HI]" with units, got {value!r:.60}')
        lo_t, hi_t = m.groups()
    lo, hi = quantity(lo_t, unit, what), quantity(hi_t, unit, what)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise TuneError(f"{what}: low {lo:g} must be below high {hi:g}")
    if lo < edge[0] or hi > edge[1]:
        raise TuneError(
            f"{what}: [{lo:g}, {hi:g}] {unit} is wider than {of} "
            f"[{edge[0]:g}, {edge[1]:g}] {unit}; a limit may only move inward"
        )
    return [lo, hi]
