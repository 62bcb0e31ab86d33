"""Vehicle presets: TOML files of figures with units and the public source of each figure.

A figure is either `name = "842 kg"` or `name = { value = "842 kg", source = "..." }`; the
packaged presets always give the source. Units are parsed by pint and converted to SI; a figure
with a dimension is never accepted as a bare number, so a slip like `mass = 842` is an error, not
a silent guess.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from hilmesh.errors import ConfigError
from hilmesh.vehicle.params import (
    ARCHITECTURES,
    STRATEGIES,
    Battery,
    Body,
    Control,
    Driveline,
    Engine,
    FuelCell,
    Generator,
    Motor,
    Ultracap,
    VehicleParams,
)

# SI unit of every figure ("" = dimensionless). Order of tables = order in a preset file.
UNITS: dict[str, dict[str, str]] = {
    "body": {
        "curb_mass": "kg",
        "payload": "kg",
        "rotating_inertia": "",
        "drag_coefficient": "",
        "frontal_area": "m^2",
        "rolling_resistance": "",
        "wheel_radius": "m",
        "air_density": "kg/m^3",
        "gravity": "m/s^2",
    },
    "driveline": {
        "final_drive": "",
        "efficiency": "",
        "gears": "",
        "shift_speed": "rad/s",
    },
    "battery": {
        "voltage": "V",
        "capacity": "A*s",
        "resistance": "ohm",
        "power_max": "W",
        "soc_initial": "",
        "soc_target": "",
        "soc_min": "",
        "soc_max": "",
    },
    "ultracap": {
        "capacitance": "F",
        "voltage_max": "V",
        "resistance": "ohm",
        "power_max": "W",
        "soc_initial": "",
        "soc_target": "",
        "soc_min": "",
        "soc_max": "",
    },
    "motor": {
        "power_max": "W",
        "torque_max": "N*m",
        "current_max": "A",
        "speed_max": "rad/s",
        "efficiency": "",
    },
    "engine": {
        "power_max": "W",
        "speed_at_power_max": "rad/s",
        "P1": "",
        "P2": "",
        "speed_idle": "rad/s",
        "speed_max": "rad/s",
        "efficiency": "",
    },
    "generator": {"power_max": "W", "efficiency": ""},
    "fuelcell": {
        "power_max": "W",
        "tau": "s",
        "efficiency": "",
        "converter_efficiency": "",
    },
    "control": {
        "regen_fraction": "",
        "regen_speed_min": "m/s",
        "assist_fraction": "",
        "charge_power": "W",
        "engine_on_power": "W",
        "ev_speed_max": "m/s",
    },
}
_CLASSES: dict[str, type] = {
    "battery": Battery,
    "ultracap": Ultracap,
    "motor": Motor,
    "engine": Engine,
    "generator": Generator,
    "fuelcell": FuelCell,
    "control": Control,
}
# Architecture -> tables it needs besides body, driveline and one storage.
_NEEDS: dict[str, tuple[str, ...]] = {
    "ev": ("motor",),
    "parallel": ("motor", "engine"),
    "split": ("motor", "engine"),
    "series": ("motor", "engine", "generator"),
    "fuelcell": ("motor", "fuelcell"),
}
_FRACTIONS = ("soc_initial", "soc_target", "soc_min", "soc_max", "efficiency")
_FRACTIONS_EXTRA = ("converter_efficiency", "regen_fraction", "assist_fraction", "rotating_inertia")


def vehicle_names() -> tuple[str, ...]:
    """Names of the packaged presets."""
    folder = resources.files("hilmesh.vehicle").joinpath("presets")
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """A packaged preset by name or a user TOML file by path; ConfigError if anything is wrong."""
    key = str(name_or_path).strip().lower()
    if isinstance(name_or_path, str) and key in vehicle_names():
        ref = resources.files("hilmesh.vehicle").joinpath("presets", f"{key}.toml")
        return _load_packaged(key, ref.read_text(encoding="utf-8"))
    path = Path(name_or_path)
    if not path.is_file():
        raise ConfigError(
            str(name_or_path),
            f"no such vehicle (packaged: {', '.join(vehicle_names())}; or a path to a TOML file)",
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), f"cannot read vehicle file: {exc}") from None
    return parse_vehicle(text, str(path))


@cache
def _load_packaged(key: str, text: str) -> VehicleParams:
    return parse_vehicle(text, f"vehicle preset {key}")


def parse_vehicle(text: str, where: str) -> VehicleParams:
    """VehicleParams from the text of a preset file; `where` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(where, f"not valid TOML: {exc}") from None
    return vehicle_from_dict(data, where)


def vehicle_from_dict(data: Mapping[str, Any], where: str) -> VehicleParams:
    unknown = set(data) - {"vehicle", *UNITS}
    if unknown:
        raise ConfigError(where, f"unknown table(s): {', '.join(sorted(unknown))}")
    head = _table(data, "vehicle", where)
    sources: dict[str, str] = {}
    name = _text(head, "name", where)
    arch = _text(head, "architecture", where)
    if arch not in ARCHITECTURES:
        raise ConfigError(where, f"must be one of {', '.join(ARCHITECTURES)}", "architecture")
    strategy = _text(head, "strategy", where)
    if strategy not in STRATEGIES:
        raise ConfigError(where, f"must be one of {', '.join(STRATEGIES)}", "strategy")
    extra = set(head) - {"name", "description", "architecture", "strategy", "accessory_power"}
    if extra:
        raise ConfigError(where, f"unknown key(s) in [vehicle]: {', '.join(sorted(extra))}")
    accessory = _figure(head, "accessory_power", "W", "vehicle", where, sources)

    tables = {t: _figures(data, t, where, sources) for t in UNITS if t in data}
    for t in ("body", "driveline", *_NEEDS[arch]):
        if t not in tables:
            raise ConfigError(where, f"architecture {arch} needs a [{t}] table")
    stores = [t for t in ("battery", "ultracap") if t in tables]
    if len(stores) != 1:
        raise ConfigError(where, "exactly one of [battery] or [ultracap] is needed")
    allowed = {"body", "driveline", "control", stores[0], *_NEEDS[arch]}
    surplus = set(tables) - allowed
    if surplus:
        raise ConfigError(where, f"architecture {arch} has no {', '.join(sorted(surplus))}")
    if arch == "ev" and strategy != "charge_depleting":
        raise ConfigError(where, "architecture ev can only be charge_depleting", "strategy")

    b = tables["body"]
    body = _build(
        Body,
        {k: v for k, v in b.items() if k not in ("curb_mass", "payload")}
        | {"mass": _need(b, "curb_mass", "body", where) + b.get("payload", 0.0)},
        "body",
        where,
    )
    d = dict(tables["driveline"])
    if "gears" in d:
        d["gears"] = tuple(d["gears"])
    driveline = _build(Driveline, d, "driveline", where)
    if arch == "parallel" and not driveline.gears:
        raise ConfigError(where, "architecture parallel needs a gearbox", "driveline.gears")
    parts = {t: _build(_CLASSES[t], tables[t], t, where) for t in tables if t in _CLASSES}
    if "control" not in parts:
        parts["control"] = Control()
    params = VehicleParams(
        name=name,
        description=str(head.get("description", "")),
        architecture=arch,  # type: ignore[arg-type]
        strategy=strategy,  # type: ignore[arg-type]
        body=body,
        driveline=driveline,
        accessory_power=accessory,
        sources=sources,
        origin=where,
        **parts,
    )
    _check_ranges(params, where)
    return params


def _table(data: Mapping[str, Any], name: str, where: str) -> Mapping[str, Any]:
    t = data.get(name)
    if not isinstance(t, Mapping):
        raise ConfigError(where, "missing table", f"[{name}]")
    return t


def _text(t: Mapping[str, Any], key: str, where: str) -> str:
    v = t.get(key)
    if not isinstance(v, str) or not v.strip():
        raise ConfigError(where, "missing or not a string", key)
    return v.strip()


def _figures(
    data: Mapping[str, Any], table: str, where: str, sources: dict[str, str]
) -> dict[str, Any]:
    t = _table(data, table, where)
    units = UNITS[table]
    unknown = set(t) - set(units)
    if unknown:
        raise ConfigError(
            where,
            f"unknown figure(s) {', '.join(sorted(unknown))} (known: {', '.join(units)})",
            f"[{table}]",
        )
    return {k: _figure(t, k, units[k], table, where, sources) for k in t}


def _figure(
    t: Mapping[str, Any], key: str, unit: str, table: str, where: str, sources: dict[str, str]
) -> Any:
    var = f"{table}.{key}"
    raw = t.get(key)
    if raw is None:
        raise ConfigError(where, "missing", var)
    if isinstance(raw, Mapping):
        extra = set(raw) - {"value", "source"}
        if "value" not in raw or extra:
            raise ConfigError(where, "a figure table needs exactly 'value' and 'source'", var)
        src = raw.get("source")
        if not isinstance(src, str) or not src.strip():
            raise ConfigError(where, "source must be a non-empty string", var)
        sources[var] = src.strip()
        raw = raw["value"]
    if isinstance(raw, list):
        return [_quantity(x, unit, var, where) for x in raw]
    return _quantity(raw, unit, var, where)


def _quantity(raw: Any, unit: str, var: str, where: str) -> float:
    if isinstance(raw, bool):
        raise ConfigError(where, f"expected a number, got {raw!r}", var)
    if isinstance(raw, int | float):
        if unit:
            raise ConfigError(where, f"{raw!r} has no unit (expected one in {unit})", var)
        x = float(raw)
    elif isinstance(raw, str):
        x = _to_si(raw, unit, var, where)
    else:
        raise ConfigError(where, f"expected a number or a quantity string, got {raw!r}", var)
    if not math.isfinite(x):
        raise ConfigError(where, f"not finite: {raw!r}", var)
    return x


def _to_si(text: str, unit: str, var: str, where: str) -> float:
    from hilmesh.similitude.units import known_quantity, registry

    known = known_quantity(text, unit or "dimensionless", base=False)
    if known is not None:
        return known
    import pint  # imported here: only preset files need it, and it is slow to load

    ureg: Any = registry()
    try:
        q = ureg.Quantity(text)
        return float(q.to(unit or "dimensionless").magnitude)
    except pint.DimensionalityError:
        raise ConfigError(where, f"{text!r} is not in units of {unit or '1'}", var) from None
    except Exception as exc:  # pint raises several unrelated types for unparsable text
        raise ConfigError(where, f"cannot read quantity {text!r}: {exc}", var) from None


def _need(t: Mapping[str, Any], key: str, table: str, where: str) -> float:
    if key not in t:
        raise ConfigError(where, "missing", f"{table}.{key}")
    return float(t[key])


def _build(cls: type, values: Mapping[str, Any], table: str, where: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    required = {
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }
    missing = sorted(required - set(values))
    if missing:
        raise ConfigError(where, "missing", f"{table}.{missing[0]}")
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(where, "not a figure of this table", f"{table}.{unknown[0]}")
    return cls(**values)


def _check_ranges(p: VehicleParams, where: str) -> None:
    def positive(table: str, obj: Any, *names: str) -> None:
        for n in names:
            if not getattr(obj, n) > 0:
                raise ConfigError(where, f"must be > 0 (got {getattr(obj, n)})", f"{table}.{n}")

    def fraction(table: str, obj: Any) -> None:
        for n in (*_FRACTIONS, *_FRACTIONS_EXTRA):
            if hasattr(obj, n) and not 0 <= getattr(obj, n) <= 1:
                raise ConfigError(
                    where, f"must be in [0, 1] (got {getattr(obj, n)})", f"{table}.{n}"
                )

    b = p.body
    positive("body", b, "mass", "drag_coefficient", "frontal_area", "wheel_radius", "air_density")
    positive("body", b, "gravity")
    if not 0 <= b.rolling_resistance < 0.1:
        raise ConfigError(where, "must be in [0, 0.1)", "body.rolling_resistance")
    fraction("body", b)
    positive("driveline", p.driveline, "final_drive", "efficiency")
    fraction("driveline", p.driveline)
    if any(not g > 0 for g in p.driveline.gears):
        raise ConfigError(where, "gear ratios must be > 0", "driveline.gears")
    if p.accessory_power < 0:
        raise ConfigError(where, "must be >= 0", "vehicle.accessory_power")
    s = p.storage
    table = p.storage_kind
    positive(table, s, "capacity", "power_max", "voltage")
    fraction(table, s)
    if not s.soc_min <= s.soc_target <= s.soc_max or not s.soc_min <= s.soc_initial <= s.soc_max:
        raise ConfigError(where, "need soc_min <= soc_target, soc_initial <= soc_max", table)
    if s.resistance < 0:
        raise ConfigError(where, "must be >= 0", f"{table}.resistance")
    for t in ("motor", "engine", "generator", "fuelcell"):
        obj = getattr(p, t)
        if obj is None:
            continue
        positive(t, obj, *(n for n in UNITS[t] if n not in ("P1", "P2")))
        fraction(t, obj)
    if p.engine is not None:
        e = p.engine
        if not e.speed_idle < e.speed_at_power_max <= e.speed_max:
            raise ConfigError(where, "need speed_idle < speed_at_power_max <= speed_max", "engine")
    fraction("control", p.control)
