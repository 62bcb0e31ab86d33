"""Ratings between prototype and hardware, one characteristic group at a time.

A hardware rating is fixed by its size (the repeating parameters and the cell count) and by its
characteristic groups (battery: pi1 = Q*R_int/(tau*V_nom), pi2 = R_c/R_int, pi6 = V_OC/V_nom;
Eq. 3.6, Table 5-3). Keeping the hardware's size and taking each group from the prototype (P) or
the hardware (H) gives the family of units in between: all P is the hardware-sized unit that is
dynamically similar to the prototype (its HIL error is zero to rounding), all H is the hardware
itself. Each group's non-repeating variable x is solved from the group, x = pi / R with R the
product of repeating parameters (Group.scale), and its table (x over SOC) is scaled with it.

When the run keeps real time (no time scaling, the thesis's chapter 5) the time group is a
requirement too (erratum 18): taking it from P sets the repeating parameter it holds to the one
that gives the prototype's time scale (the battery's tau; the ultracapacitor's C, the factor of
R*C that no signal gain involves), taking it from H keeps the hardware's; the other groups are
then solved around it. Tables of different points are blended on the union of their points.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Literal

import numpy as np

from hilmesh.errors import HilmeshError
from hilmesh.similitude.law import ScalingLaw
from hilmesh.similitude.matrix import Group, format_product
from hilmesh.similitude.spec import Rating, Table

Side = Literal["P", "H"]


@dataclass(frozen=True)
class GroupRef:
    """One group the hardware may differ in: its name, what it is made of, its P and H values."""

    name: str
    formula: str
    variable: str  # the parameter it sets (the repeating parameter, for the time group)
    time: bool
    prototype: float
    hardware: float
    # H/P over the operating points of the tables the group is made of (V_OC(SOC), R_c(SOC)):
    # a group equal at the rating's point may still differ along the curve.
    low: float = math.nan
    high: float = math.nan

    @property
    def ratio(self) -> float:
        return self.hardware / self.prototype if self.prototype else float("nan")

    @property
    def spread(self) -> tuple[float, float]:
        """The lowest and highest H/P the models see over the operating range: along the tables
        where a factor has one (the rating's scalar is then only its characterisation point),
        else the ratio."""
        if math.isfinite(self.low) and math.isfinite(self.high):
            return self.low, self.high
        return self.ratio, self.ratio

    @property
    def mismatch(self) -> float:
        """max |ln(H/P)| over the operating range: 0 for a group the hardware matches."""
        lo, hi = self.spread
        if not (lo > 0 and hi > 0):
            return math.inf
        return max(abs(math.log(lo)), abs(math.log(hi)))


def _product(values: Mapping[str, float], exponents: Mapping[str, object]) -> float:
    out = 1.0
    for name, e in exponents.items():
        out *= values[name] ** float(e)  # type: ignore[arg-type]
    return out


@dataclass(frozen=True)
class TimeHold:
    """How a real-time run holds the time group: its period (tau, or R*C for an ultracapacitor)
    is set through one repeating parameter that no other gain involves, so the unit keeps its
    size (the gains of its signals) and only its time scale moves."""

    parameter: str
    period: Mapping[str, Fraction]  # exponents of the period, e.g. {"R": 1, "C": 1}

    def of(self, values: Mapping[str, float]) -> float:
        return _product(values, self.period)


def _time_hold(law: ScalingLaw) -> TimeHold | None:
    if law.time_scaling or law.time_variable is None:
        return None
    g = law.group(law.time_variable)
    period = {n: -e for n, e in g.scale.items()}
    if len(period) == 1:
        return TimeHold(next(iter(period)), period)
    others = {
        name
        for signal, gain in law.gains.items()
        if signal != law.time_variable
        for name, _side in gain.factors
    }
    free = [n for n in period if n not in others]
    if len(free) != 1:
        raise HilmeshError(
            f"{law.spec.name}: in real time the time group {g.formula()} must match, and it "
            f"involves {', '.join(period)}, none of which can move alone without changing the "
            "other gains; run with --time-scaling (time mapped by the hardware's time scale), "
            "where the time group holds by construction"
        )
    return TimeHold(free[0], period)


def groups(law: ScalingLaw) -> tuple[GroupRef, ...]:
    """The groups a hardware unit can differ in under `law` (the time group only in real time)."""
    p, h = law.prototype.values, law.hardware.values
    out = []
    for g in law.groups:
        if g.characteristic:
            lo, hi = _along(law, g.composite)
            out.append(
                GroupRef(
                    g.name,
                    g.formula(),
                    g.variable,
                    False,
                    _product(p, g.composite),
                    _product(h, g.composite),
                    lo,
                    hi,
                )
            )
    hold = _time_hold(law)
    if hold is not None:
        assert law.time_variable is not None
        g = law.group(law.time_variable)
        formula = f"{g.formula()}: {format_product(dict(hold.period))} (real time)"
        lo, hi = _along(law, hold.period)
        out.append(GroupRef(g.name, formula, hold.parameter, True, hold.of(p), hold.of(h), lo, hi))
    return tuple(out)


def _along(law: ScalingLaw, exponents: Mapping[str, Fraction]) -> tuple[float, float]:
    """min and max of the group's H/P over the union of its tables' points (nan: no table)."""
    proto, hw = law.prototype, law.hardware
    tabled = [n for n in exponents if n in proto.tables or n in hw.tables]
    if not tabled:
        return math.nan, math.nan
    xs = sorted({x for n in tabled for r in (proto, hw) if n in r.tables for x in r.tables[n].x})

    def at(r: Rating) -> np.ndarray:
        out = np.ones(len(xs))
        for n, e in exponents.items():
            t = r.tables.get(n)
            v = np.interp(xs, t.x, t.y) if t is not None else np.full(len(xs), r.values[n])
            out *= v ** float(e)
        return out

    ratio = at(hw) / at(proto)
    return float(ratio.min()), float(ratio.max())


def blend(law: ScalingLaw, choice: Mapping[str, Side | float]) -> Rating:
    """The hardware-sized rating whose groups come from P or H as `choice` says (default H).

    A number f in [0, 1] instead of "P"/"H" takes the group geometrically between them,
    pi = pi_P**(1 - f) * pi_H**f (f = 0 is P, f = 1 is H): the error's growth with the mismatch.
    """
    refs = {r.name: r for r in groups(law)}
    unknown = sorted(set(choice) - set(refs))
    if unknown:
        raise HilmeshError(f"not a group of this law: {', '.join(unknown)} (groups: {set(refs)})")
    frac = {name: _fraction(name, choice.get(name, "H")) for name in refs}
    proto, hw = law.prototype, law.hardware
    values = dict(hw.values)
    tables: dict[str, Table | None] = dict(hw.tables)
    hold = _time_hold(law)
    if hold is not None:
        f = frac[next(r.name for r in refs.values() if r.time)]
        tp = hold.parameter
        if f < 1.0:
            # The value of tp that gives the prototype's period with the hardware's other
            # factors; with one factor (tau) that is the prototype's own tau.
            e = float(hold.period[tp])
            at_p = hw.values[tp] * (hold.of(proto.values) / hold.of(hw.values)) ** (1.0 / e)
            if len(hold.period) == 1:
                at_p = proto.values[tp]
            values[tp] = at_p ** (1.0 - f) * hw.values[tp] ** f
            to_p = at_p / proto.values[tp]
            flat = (proto.values[tp], hw.values[tp])
            tables[tp] = _mix(proto.tables.get(tp), hw.tables.get(tp), flat, to_p, 1.0, f, tp)
    for g in law.groups:
        if not g.characteristic:
            continue
        f, x = frac[g.name], g.variable
        to_p, to_h = _factor(g, proto.values, values), _factor(g, hw.values, values)
        values[x] = (proto.values[x] * to_p) ** (1.0 - f) * (hw.values[x] * to_h) ** f
        flat = (proto.values[x], hw.values[x])
        tables[x] = _mix(proto.tables.get(x), hw.tables.get(x), flat, to_p, to_h, f, x)
    kept = {k: t for k, t in tables.items() if t is not None}
    tag = ",".join(f"{n}={_tag(frac[n])}" for n in sorted(refs))
    return Rating(
        component=hw.component,
        name=f"{hw.name}[{tag}]",
        source=f"{hw.name} sized, groups from prototype {proto.name} or hardware: {tag}",
        values=values,
        tables=kept,
        limits=hw.limits,
        origin=hw.origin,
    )


def _fraction(name: str, c: Side | float) -> float:
    if c == "P":
        return 0.0
    if c == "H":
        return 1.0
    if isinstance(c, int | float) and 0.0 <= c <= 1.0:
        return float(c)
    raise HilmeshError(f"group {name}: choice must be 'P', 'H' or a number in [0, 1], got {c!r}")


def _tag(f: float) -> str:
    return "P" if f == 0.0 else "H" if f == 1.0 else f"{f:g}"


def _mix(
    p: Table | None,
    h: Table | None,
    flat: tuple[float, float],
    to_p: float,
    to_h: float,
    f: float,
    name: str,
) -> Table | None:
    """The table of a blended parameter: P's or H's scaled, or their geometric blend on the union
    of their points (each read by linear interpolation held flat at its ends, as the models read
    them; a side without a table is its scalar value `flat`, flat)."""
    if f == 0.0:
        return None if p is None else Table(p.of, p.x, tuple(y * to_p for y in p.y))
    if f == 1.0:
        return None if h is None else Table(h.of, h.x, tuple(y * to_h for y in h.y))
    if p is None and h is None:
        return None
    if p is not None and h is not None and p.of != h.of:
        raise HilmeshError(
            f"{name}: the prototype's table is a function of {p.of}, the hardware's of {h.of}; "
            "a group between them needs one operating-point variable"
        )
    of = p.of if p is not None else h.of  # type: ignore[union-attr]
    xs = sorted({*(p.x if p is not None else ()), *(h.x if h is not None else ())})
    yp = _read(p, xs, flat[0])
    yh = _read(h, xs, flat[1])
    ys = tuple((a * to_p) ** (1.0 - f) * (b * to_h) ** f for a, b in zip(yp, yh, strict=True))
    return Table(of, tuple(xs), ys)


def _read(t: Table | None, xs: list[float], flat: float) -> list[float]:
    """A table's values at the points xs (no table: the scalar value at every point)."""
    if t is None:
        return [flat] * len(xs)
    return [float(v) for v in np.interp(xs, t.x, t.y)]


def _factor(g: Group, source: Mapping[str, float], target: Mapping[str, float]) -> float:
    """x_target / x_source that keeps g = x * R(repeating) at the source's value (exponent of x
    is 1 in every group)."""
    return _product(source, g.scale) / _product(target, g.scale)
