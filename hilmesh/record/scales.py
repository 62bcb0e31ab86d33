"""What an error is a percentage of: the scale of a signal, from the prototype's rating.

A percentage of the value at the first step means nothing when that value is near zero (a
motor's current at rest, a fuel cell's power at idle: "nan % of the initial 0 A", "121 % of the
initial 12.5 W"). The scale of a signal is instead, in this order: the range of the prototype
rating's window for it (`I.lo`..`I.hi`), or its nominal value, the rating parameters its
pi-group divides it by (a fuel cell's mdot by mdot_max, a pack's V by V_nom*n_cells). Outputs
are compared in prototype units, so the prototype's rating is the one that applies.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from hilmesh.errors import HilmeshError

NEAR_ZERO = 0.1
"""An initial value below this fraction of the signal's scale is near zero: no % of it."""


@dataclass(frozen=True)
class Scale:
    """A signal's scale (> 0, in its unit) and the words saying what it is."""

    value: float
    words: str


def _g(x: float) -> str:
    return f"{x:.6g}"


def signal_scale(
    component: str,
    values: Mapping[str, float],
    limits: Mapping[str, float],
    signal: str,
    rating: str = "",
) -> Scale | None:
    """The scale of `signal` from a rating's window, else its pi-group's nominal value."""
    unit = _unit(component, signal)
    u = f" {unit}" if unit else ""
    of = f" of {rating}" if rating else ""
    lo, hi = limits.get(f"{signal}.lo"), limits.get(f"{signal}.hi")
    if lo is not None and hi is not None and math.isfinite(hi - lo) and hi > lo:
        return Scale(float(hi - lo), f"the range {_g(lo)}..{_g(hi)}{u}{of}")
    nominal = _nominal(component, values, signal)
    if nominal is not None:
        value, formula = nominal
        return Scale(value, f"the nominal {formula} = {_g(value)}{u}{of}")
    return None


def _unit(component: str, signal: str) -> str:
    try:
        from hilmesh.components import registry

        unit = registry.spec(component).variable(signal).unit
    except (HilmeshError, KeyError):
        return ""
    return "" if unit == "1" else unit


def _nominal(component: str, values: Mapping[str, float], signal: str) -> tuple[float, str] | None:
    """(value, formula) of the rating parameters the signal's pi-group divides it by."""
    try:
        from hilmesh.components import registry
        from hilmesh.similitude.matrix import dimensional_set, format_product

        spec = registry.spec(component)
        scale = dimensional_set(spec).group(signal).scale
    except (HilmeshError, KeyError, ValueError):
        return None
    if not scale or any(name not in values for name in scale):
        return None
    value = 1.0
    for name, e in scale.items():
        value *= float(values[name]) ** (-e.numerator / e.denominator)
    if not (math.isfinite(value) and value > 0):
        return None
    return value, format_product({n: -e for n, e in scale.items()})


def log_scale(path: str | Path, binding: str, signal: str) -> Scale | None:
    """The scale of a binding's output signal from the prototype rating a log names."""
    from hilmesh.record.reader import open_log

    try:
        meta = open_log(path).metadata_dict().get(f"hilmesh.binding.{binding}", {})
    except HilmeshError:
        return None
    component, name = meta.get("component", ""), meta.get("prototype", "")
    if not component:
        return None
    try:
        values = json.loads(meta["prototype.rating.values"])
        limits = json.loads(meta["prototype.rating.limits"])
    except (KeyError, ValueError):
        values, limits = _built_in(name, component)
    if not isinstance(values, dict) or not isinstance(limits, dict):
        return None
    return signal_scale(component, values, limits, signal, f"the prototype {name}".rstrip())


def _built_in(name: str, component: str) -> tuple[dict[str, float], dict[str, float]]:
    try:
        from hilmesh.components import registry

        r = registry.rating(name, component)
    except HilmeshError:
        return {}, {}
    return dict(r.values), dict(r.limits)


def initial_is_near_zero(initial: float, scale: float) -> bool:
    """Whether a % of `initial` would be a % of almost nothing, against `scale`."""
    if not math.isfinite(initial) or initial == 0.0:
        return True
    return math.isfinite(scale) and abs(initial) < NEAR_ZERO * scale


def percent_words(
    pct_of_initial: float, initial: float, pct_of_scale: float, scale_of: str, unit: str
) -> str:
    """`0.29 % of the initial 372.5 V; 0.69 % of the range 288..442.5 V of ...` ("" if none):
    each percentage says what it is of."""
    u = f" {unit}" if unit else ""
    parts = []
    if math.isfinite(pct_of_initial):
        parts.append(f"{pct_of_initial:.3g} % of the initial {initial:.6g}{u}")
    if math.isfinite(pct_of_scale) and scale_of:
        parts.append(f"{pct_of_scale:.3g} % of {scale_of}")
    return "; ".join(parts)
