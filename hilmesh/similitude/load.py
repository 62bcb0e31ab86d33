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
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

from hilmesh.errors import ConfigError
from hilmesh.similitude.matrix import dimensional_set
from hilmesh.similitude.spec import ROLES, Rating, Role, Spec, Table, Variable
from hilmesh.similitude.units import UnitError, dimension_of, parse_quantity, to_si

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_LINE = re.compile(r"\(at line (\d+), column \d+\)")
_KEY = re.compile(r"^\s*\[*\s*([^=\]]+?)\s*(?:\]|=)")
_VARIABLE_KEYS = {"unit", "role", "per", "constant", "description"}


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a duplicate key names the key, any other error the TOML problem."""
    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(where, f"cannot read file ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        if "overwrite" in message or "twice" in message:
            key = _key_at(text, message)
            raise ConfigError(where, "declared twice (duplicate key)", key) from None
        raise ConfigError(where, f"malformed TOML: {message}") from None
    except UnicodeDecodeError:
        raise ConfigError(where, "malformed TOML: not UTF-8 text") from None


def _key_at(text: str, message: str) -> str | None:
    found = _LINE.search(message)
    if not found:
        return None
    lines = text.splitlines()
    n = int(found.group(1))
    if not 1 <= n <= len(lines):
        return None
    key = _KEY.match(lines[n - 1])
    if not key:
        return None
    return key.group(1).split(".")[-1].strip().strip('"')


def _table(data: object, where: str, variable: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise ConfigError(where, "must be a table", variable)
    return cast(Mapping[str, Any], data)


def _string(data: Mapping[str, Any], key: str, where: str, variable: str, required: bool) -> str:
    value = data.get(key)
    if value is None:
        if required:
            raise ConfigError(where, f"missing {key!r}", variable)
        return ""
    if not isinstance(value, str) or (required and not value.strip()):
        raise ConfigError(where, f"{key!r} must be a non-empty string", variable)
    return value


def _unknown(data: Mapping[str, Any], allowed: set[str], where: str, variable: str) -> None:
    extra = sorted(set(data) - allowed)
    if extra:
        raise ConfigError(
            where, f"unknown key {extra[0]!r} (allowed: {', '.join(sorted(allowed))})", variable
        )


# ---------------------------------------------------------------- specs


def load_spec(path: str | Path) -> Spec:
    """Read and check a spec TOML file."""
    return spec_from_dict(read_toml(path), str(path))


def spec_from_dict(data: Mapping[str, Any], where: str) -> Spec:
    """Check a parsed spec and build it; also solves its dimensional set, so a spec whose
    repeating parameters are wrong or cannot be chosen fails here, at load."""
    _unknown(data, {"component", "variables"}, where, "spec")
    component = _table(data.get("component"), where, "component")
    _unknown(component, {"name", "repeating", "description"}, where, "component")
    name = _string(component, "name", where, "component", True)
    raw_vars = _table(data.get("variables"), where, "variables")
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
        raw_rep = component["repeating"]
        if not isinstance(raw_rep, list) or not all(isinstance(r, str) for r in raw_rep):
            raise ConfigError(where, "must be a list of parameter names", "repeating")
        repeating = tuple(raw_rep)
    spec = Spec(
        name=name,
        variables=tuple(variables),
        repeating=repeating,
        origin=where,
        description=_string(component, "description", where, "component", False),
    )
    dimensional_set(spec)
    return spec


def _variable(name: str, raw: object, where: str) -> Variable:
    if not _NAME.match(name):
        raise ConfigError(where, "variable names must be letters, digits and _", name)
    entry = _table(raw, where, name)
    _unknown(entry, _VARIABLE_KEYS, where, name)
    unit = entry.get("unit")
    if not isinstance(unit, str):
        raise ConfigError(where, 'missing \'unit\' (a string such as "ohm" or "1")', name)
    try:
        dimension = dimension_of(unit)
    except UnitError as exc:
        raise ConfigError(where, str(exc), name) from None
    role = entry.get("role")
    if role not in ROLES:
        raise ConfigError(where, f"unknown role {role!r} (one of {', '.join(ROLES)})", name)
    per_raw = entry.get("per", [])
    per = [per_raw] if isinstance(per_raw, str) else per_raw
    if not isinstance(per, list) or not all(isinstance(p, str) for p in per):
        raise ConfigError(where, "'per' must be a name or a list of names", name)
    constant = entry.get("constant", True)
    if not isinstance(constant, bool):
        raise ConfigError(where, "'constant' must be true or false", name)
    return Variable(
        name=name,
        unit=unit,
        role=cast(Role, role),
        dimension=dimension,
        per=tuple(per),
        constant=constant,
        description=_string(entry, "description", where, name, False),
    )


# ---------------------------------------------------------------- ratings


def load_rating(path: str | Path, spec: Spec) -> Rating:
    """Read and check a rating TOML file against `spec`."""
    return rating_from_dict(read_toml(path), spec, str(path))


def rating_from_dict(data: Mapping[str, Any], spec: Spec, where: str) -> Rating:
    """Check a parsed rating against `spec` and build it in SI base units."""
    _unknown(data, {"rating", "values", "tables", "limits", "maps"}, where, "rating")
    head = _table(data.get("rating"), where, "rating")
    _unknown(head, {"component", "name", "source", "description"}, where, "rating")
    component = _string(head, "component", where, "rating", True)
    if component != spec.name:
        raise ConfigError(
            where, f"rating is for component {component!r}, not {spec.name!r}", "component"
        )
    name = _string(head, "name", where, "rating", True)
    source = _string(head, "source", where, "rating", True)
    raw_values = _table(data.get("values", {}), where, "values")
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
    tables = {
        key: _rating_table(key, raw, spec, where)
        for key, raw in _table(data.get("tables", {}), where, "tables").items()
    }
    limits = _limits(_table(data.get("limits", {}), where, "limits"), spec, where)
    maps = _maps(_table(data.get("maps", {}), where, "maps"), spec, where)
    rating = Rating(
        component=component,
        name=name,
        source=source,
        values=values,
        tables=tables,
        limits=limits,
        origin=where,
        description=_string(head, "description", where, "rating", False),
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
    entry = _table(raw, where, key)
    _unknown(entry, {"of", "x", "y"}, where, key)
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
