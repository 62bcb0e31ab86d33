"""Spec and rating TOML -> checked Spec and Rating values (SI), with one-line errors.

Spec file:
    [component]  name, optional repeating = [...], description
    [variables]  NAME = { unit = "...", role = "...", per = "n" | [...], constant = bool,
                          description = "..." }
Rating file:
    [rating]     component, name, source, optional description
    [values]     NAME = number in the spec unit | "1.45 mohm"   (every parameter, no others)
    [tables.P]   of = "SOC", x = [...], y = [...]                (numbers or strings with units)
    [limits]     SIGNAL = ["lo", "hi"], SIGNAL_rate = "1000 A/s"  (hardware envelope)
    [maps]       INPUT = ["lo", "hi"]   (the range the rating's curves are defined over)
Everything is stored in SI base units. Rating.limits keeps the envelope under the keys
"SIGNAL.lo", "SIGNAL.hi" and the slew limit under "SIGNAL.rate" (a dot cannot occur in a
variable name); `envelope()` and `rate_limits()` give them back as the rig's shapes.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

from hilmesh.configfile.check import choice, flag, only, string, strings, table, text
from hilmesh.configfile.read import read_toml
from hilmesh.errors import ConfigError
from hilmesh.similitude.matrix import dimensional_set
from hilmesh.similitude.spec import ROLES, Rating, Role, Spec, Table, Variable
from hilmesh.similitude.units import UnitError, dimension_of, parse_quantity, to_si

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_VARIABLE_KEYS = {"unit", "role", "per", "constant", "description"}


# ---------------------------------------------------------------- specs


def load_spec(path: str | Path) -> Spec:
    """Read and check a spec TOML file."""
    return spec_from_dict(read_toml(path, "spec file"), str(path))


def spec_from_dict(data: Mapping[str, Any], where: str) -> Spec:
    """Check a parsed spec and build it; also solves its dimensional set, so a spec whose
    repeating parameters are wrong or cannot be chosen fails here, at load."""
    only(data, {"component", "variables"}, where, "")
    component = table(data, "component", where, required=True)
    only(component, {"name", "repeating", "description"}, where, "component")
    name = string(component.get("name"), where, "component.name")
    raw_vars = table(data, "variables", where, required=True)
    if not raw_vars:
        raise ConfigError(where, "no variables declared", "variables")
    variables = [_variable(n, raw, where) for n, raw in raw_vars.items()]
    by_name = {v.name: v for v in variables}
    for v in variables:
        for p in v.per:
            target = by_name.get(p)
            if target is None:
                raise ConfigError(where, f"per {p!r} is not a variable", v.name)
            if target.role != "parameter" or not target.dimensionless or p == v.name:
                raise ConfigError(where, f"per {p!r} must be a dimensionless parameter", v.name)
    times = [v.name for v in variables if v.role == "time"]
    if len(times) > 1:
        raise ConfigError(where, f"only one time variable allowed, got {times}", times[1])
    for v in variables:
        if v.role == "time" and v.dimensionless:
            raise ConfigError(where, "the time variable must have a dimension", v.name)
    repeating: tuple[str, ...] | None = None
    if "repeating" in component:
        repeating = strings(component["repeating"], where, "repeating", "parameter names")
    spec = Spec(
        name=name,
        variables=tuple(variables),
        repeating=repeating,
        origin=where,
        description=text(component.get("description", ""), where, "component.description"),
    )
    dimensional_set(spec)
    return spec


def _variable(name: str, raw: object, where: str) -> Variable:
    if not _NAME.match(name):
        raise ConfigError(where, "variable names must be letters, digits and _", name)
    entry = table({name: raw}, name, where)
    only(entry, _VARIABLE_KEYS, where, name)
    unit = entry.get("unit")
    if not isinstance(unit, str):
        raise ConfigError(where, 'missing \'unit\' (a string such as "ohm" or "1")', name)
    try:
        dimension = dimension_of(unit)
    except UnitError as exc:
        raise ConfigError(where, str(exc), name) from None
    role = choice(entry.get("role"), ROLES, where, name, what="role")
    per = strings(entry.get("per", []), where, f"{name}.per", "names", one=True)
    constant = flag(entry.get("constant", True), where, f"{name}.constant")
    return Variable(
        name=name,
        unit=unit,
        role=cast(Role, role),
        dimension=dimension,
        per=per,
        constant=constant,
        description=text(entry.get("description", ""), where, f"{name}.description"),
    )


# ---------------------------------------------------------------- ratings


def load_rating(path: str | Path, spec: Spec) -> Rating:
    """Read and check a rating TOML file against `spec`."""
    return rating_from_dict(read_toml(path, "rating file"), spec, str(path))


def rating_from_dict(data: Mapping[str, Any], spec: Spec, where: str) -> Rating:
    """Check a parsed rating against `spec` and build it in SI base units."""
    only(data, {"rating", "values", "tables", "limits", "maps"}, where, "")
    head = table(data, "rating", where, required=True)
    only(head, {"component", "name", "source", "description"}, where, "rating")
    component = string(head.get("component"), where, "rating.component")
    if component != spec.name:
        raise ConfigError(
            where, f"rating is for component {component!r}, not {spec.name!r}", "component"
        )
    name = string(head.get("name"), where, "rating.name")
    source = string(head.get("source"), where, "rating.source")
    raw_values = table(data, "values", where)
    parameters = spec.parameters
    values: dict[str, float] = {}
    for key, raw in raw_values.items():
        if key not in parameters:
            raise ConfigError(where, f"not a parameter of {spec.name}", key)
        var = spec.variable(key)
        if not var.dimensionless and not _has_unit(raw):
            # A bare number is read in no particular unit by the person who wrote it: a user
            # meaning milliohms would get a 1000x error.
            raise ConfigError(
                where, f'{raw!r} needs a unit (e.g. "{raw} {var.unit}"), it is in {var.unit}', key
            )
        values[key] = _si(raw, var.unit, where, key)
    curves = {
        key: _rating_table(key, raw, spec, where)
        for key, raw in table(data, "tables", where).items()
    }
    limits = _limits(table(data, "limits", where), spec, where)
    maps = _maps(table(data, "maps", where), spec, where)
    rating = Rating(
        component=component,
        name=name,
        source=source,
        values=values,
        tables=curves,
        limits=limits,
        origin=where,
        description=text(head.get("description", ""), where, "rating.description"),
        maps=maps,
    )
    check_rating(spec, rating)
    return rating


def check_rating(spec: Spec, rating: Rating) -> None:
    """Every parameter present and finite; dimensional ones (and `per` divisors) > 0."""
    where = rating.origin
    if rating.component != spec.name:
        raise ConfigError(
            where, f"rating is for component {rating.component!r}, not {spec.name!r}", "component"
        )
    divisors = {p for v in spec.variables for p in v.per}
    for name in spec.parameters:
        if name not in rating.values:
            raise ConfigError(where, f"missing value (parameter of {spec.name})", name)
        value = rating.values[name]
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not number or not math.isfinite(value):
            raise ConfigError(where, f"value {value!r} is not a finite number", name)
        v = spec.variable(name)
        if (not v.dimensionless or name in divisors) and value <= 0:
            raise ConfigError(where, f"must be > 0, got {value:g} ({v.unit})", name)


def _has_unit(raw: object) -> bool:
    """Whether a rating value carries its own unit (a string with letters after the number)."""
    return isinstance(raw, str) and any(c.isalpha() for c in raw.lstrip("+-0123456789.eE "))


def _si(raw: object, unit: str, where: str, variable: str) -> float:
    try:
        return to_si(raw, unit)
    except UnitError as exc:
        raise ConfigError(where, str(exc), variable) from None


def _rating_table(key: str, raw: object, spec: Spec, where: str) -> Table:
    names = {v.name for v in spec.variables}
    if key not in names:
        raise ConfigError(where, f"table for unknown variable (not in spec {spec.name})", key)
    entry = table({key: raw}, key, where)
    only(entry, {"of", "x", "y"}, where, key)
    of = entry.get("of")
    if not isinstance(of, str) or of not in names or of == key:
        raise ConfigError(where, f"table 'of' must name another variable of {spec.name}", key)
    x, y = entry.get("x"), entry.get("y")
    if not isinstance(x, list) or not isinstance(y, list) or not x or len(x) != len(y):
        raise ConfigError(where, "table needs lists x and y of the same non-zero length", key)
    xs = tuple(_si(v, spec.variable(of).unit, where, f"{key}.x") for v in x)
    ys = tuple(_si(v, spec.variable(key).unit, where, f"{key}.y") for v in y)
    if any(b <= a for a, b in itertools.pairwise(xs)):
        raise ConfigError(where, "table x must be strictly increasing", key)
    if not spec.variable(key).dimensionless and spec.variable(key).role == "parameter":
        bad = [v for v in ys if v <= 0]
        if bad:
            raise ConfigError(where, f"table y must be > 0, got {bad[0]:g}", key)
    return Table(of=of, x=xs, y=ys)


def _limits(raw: Mapping[str, Any], spec: Spec, where: str) -> dict[str, float]:
    signals = {v.name: v for v in spec.variables if v.role in ("input", "output", "state")}
    out: dict[str, float] = {}
    for key, value in raw.items():
        if key.endswith("_rate") and key[: -len("_rate")] in signals:
            v = signals[key[: -len("_rate")]]
            try:
                rate, dim = parse_quantity(value)
            except UnitError as exc:
                raise ConfigError(where, str(exc), key) from None
            expected = tuple(e - (1 if i == 2 else 0) for i, e in enumerate(v.dimension))
            if dim != expected:
                raise ConfigError(where, f"rate limit must be in ({v.unit})/s", key)
            if rate <= 0:
                raise ConfigError(where, "rate limit must be > 0", key)
            out[f"{v.name}.rate"] = rate
            continue
        if key not in signals:
            raise ConfigError(where, f"not a signal of {spec.name} (input, output or state)", key)
        if not isinstance(value, list) or len(value) != 2:
            raise ConfigError(where, 'limits must be ["lo", "hi"]', key)
        lo, hi = (_si(x, signals[key].unit, where, key) for x in value)
        if not lo < hi:
            raise ConfigError(where, f"limits need lo < hi, got [{lo:g}, {hi:g}]", key)
        out[f"{key}.lo"], out[f"{key}.hi"] = lo, hi
    return out


def _maps(raw: Mapping[str, Any], spec: Spec, where: str) -> dict[str, tuple[float, float]]:
    out = {}
    for key, value in raw.items():
        if key not in spec.inputs:
            raise ConfigError(where, f"maps: not an input of {spec.name}", key)
        if not isinstance(value, list) or len(value) != 2:
            raise ConfigError(where, 'maps must be ["lo", "hi"]', key)
        lo, hi = (_si(x, spec.variable(key).unit, where, key) for x in value)
        if not lo < hi:
            raise ConfigError(where, f"maps need lo < hi, got [{lo:g}, {hi:g}]", key)
        out[key] = (lo, hi)
    return out


def envelope(rating: Rating) -> dict[str, tuple[float, float]]:
    """The rating's hardware envelope as {signal: (lo, hi)} in SI."""
    return {
        key[:-3]: (rating.limits[key], rating.limits[key[:-3] + ".hi"])
        for key in rating.limits
        if key.endswith(".lo")
    }


def rate_limits(rating: Rating) -> dict[str, float]:
    """The rating's slew limits as {signal: per-second SI}."""
    return {key[:-5]: value for key, value in rating.limits.items() if key.endswith(".rate")}
