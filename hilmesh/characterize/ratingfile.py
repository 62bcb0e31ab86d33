"""A characterised unit as a rating TOML file that `hilmesh scale` (and every registry user) reads.

The regression measures only some parameters, at one state of charge: for a battery V_OC, R_c,
R_int and tau (thesis Table 5-2). Everything else comes from a rating of a like unit (`--like`):
the capacity Q and V_nom (Table 5-4 takes Q from the datasheet and V_nom by convention), the cell
count, the safe limits and the operating-point tables. Tables of the fitted parameters are dropped
(the fit is one point, the scalar replaces them) except V_OC(SOC): one measured point cannot give a
curve, so the like unit's curve shape is kept, moved by the fitted V_OC minus the like unit's, so
that it passes through the fitted V_OC where the like unit's passes through its own (the
characterisation SOC; the unit is assumed tested there too).
The text is checked by loading it back before it is returned.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

from hilmesh.configfile.read import parse_toml
from hilmesh.errors import ConfigError
from hilmesh.similitude.load import rating_from_dict
from hilmesh.similitude.spec import Rating, Spec
from hilmesh.similitude.units import from_si

KEEP_TABLES = frozenset({"V_OC"})


def _q(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)  # a TOML basic string


def _num(value: float) -> str:
    return repr(float(value))


def _with_unit(value: float, unit: str) -> str:
    if unit in ("", "1"):
        return str(int(value)) if float(value).is_integer() else _num(value)
    return _q(f"{_num(from_si(value, unit))} {unit}")


def rating_toml(
    spec: Spec,
    like: Rating,
    name: str,
    values: Mapping[str, float],
    source: str,
    description: str = "",
    comments: tuple[str, ...] = (),
) -> tuple[str, Rating]:
    """The TOML text of `like` with `values` (SI, per cell) replaced, and the Rating it loads as."""
    unknown = sorted(set(values) - set(spec.parameters))
    if unknown:
        raise ConfigError(f"rating {name}", f"not parameters of {spec.name}", ", ".join(unknown))
    merged = {**like.values, **values}
    lines = [f"# {c}" for c in comments]
    lines += [
        "[rating]",
        f"component = {_q(spec.name)}",
        f"name = {_q(name)}",
        f"source = {_q(source)}",
    ]
    if description:
        lines.append(f"description = {_q(description)}")
    lines += ["", "[values]"]
    for p in spec.parameters:
        if p in merged:
            lines.append(f"{p} = {_with_unit(merged[p], spec.variable(p).unit)}")
    for key, table in like.tables.items():
        if key in values and key not in KEEP_TABLES:
            continue
        unit_y = spec.variable(key).unit
        unit_x = spec.variable(table.of).unit
        shift = values[key] - like.values[key] if key in values and key in like.values else 0.0
        xs = ", ".join(_num(from_si(x, unit_x)) for x in table.x)
        ys = ", ".join(_num(from_si(y + shift, unit_y)) for y in table.y)
        lines += ["", f"[tables.{key}]", f"of = {_q(table.of)}", f"x = [{xs}]", f"y = [{ys}]"]
    limit_lines = []
    for key, v in like.limits.items():
        sig, _, part = key.partition(".")
        unit = spec.variable(sig).unit
        if part == "lo":
            hi = like.limits[f"{sig}.hi"]
            limit_lines.append(f"{sig} = [{_with_unit(v, unit)}, {_with_unit(hi, unit)}]")
        elif part == "rate":
            per_s = f"{unit}/s" if unit.isalnum() else f"({unit})/s"
            limit_lines.append(f"{sig}_rate = {_q(f'{_num(from_si(v, unit))} {per_s}')}")
    if limit_lines:
        lines += ["", "[limits]", *limit_lines]
    text = "\n".join(lines) + "\n"
    where = f"rating {name}"
    rating = rating_from_dict(parse_toml(text, where), spec, where)  # read back, as a user would
    return text, rating
