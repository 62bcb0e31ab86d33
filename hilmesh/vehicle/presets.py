"""Vehicle presets: TOML files of figures with units and the public source of each figure.

A figure is either `name = "842 kg"` or `name = { value = "842 kg", source = "..." }`; the
packaged presets always give the source. Units are parsed by pint and converted to SI; a figure
with a dimension is never accepted as a bare number, so a slip like `mass = 842` is an error, not
a silent guess.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import Any

from hilmesh.configfile.check import choice, only, quantity, string
from hilmesh.configfile.check import table as check_table
from hilmesh.configfile.packaged import Shelf
from hilmesh.configfile.read import parse_toml, read_toml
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


PRESETS = Shelf("vehicle", "hilmesh.vehicle", "presets", fold_case=True)


def vehicle_names() -> tuple[str, ...]:
    """Names of the packaged presets."""
    return PRESETS.names()


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """A packaged preset by name or a user TOML file by path; ConfigError if anything is wrong."""
    found = PRESETS.find(name_or_path)
    if found.name is not None:
        return _load_packaged(found.name, found.source.read_text(encoding="utf-8"))
    return vehicle_from_dict(read_toml(found.source, "vehicle file"), found.where)


@cache
def _load_packaged(key: str, text: str) -> VehicleParams:
    return parse_vehicle(text, f"vehicle preset {key}")


def parse_vehicle(text: str, where: str) -> VehicleParams:
    """VehicleParams from the text of a preset file; `where` names it in errors."""
    return vehicle_from_dict(parse_toml(text, where), where)


def vehicle_from_dict(data: Mapping[str, Any], where: str) -> VehicleParams:
    only(data, {"vehicle", *UNITS}, where, "")
    head = check_table(data, "vehicle", where, required=True)
    only(
        head,
        {"name", "description", "architecture", "strategy", "accessory_power"},
        where,
        "vehicle",
    )
    sources: dict[str, str] = {}
    name = string(head.get("name"), where, "vehicle.name").strip()
    arch = choice(head.get("architecture"), ARCHITECTURES, where, "vehicle.architecture")
    strategy = choice(head.get("strategy"), STRATEGIES, where, "vehicle.strategy")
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


def _figures(
    data: Mapping[str, Any], table: str, where: str, sources: dict[str, str]
) -> dict[str, Any]:
    t = check_table(data, table, where, required=True)
    units = UNITS[table]
    only(t, set(units), where, table)
    return {k: _figure(t, k, units[k], table, where, sources) for k in t}


def _figure(
    t: Mapping[str, Any], key: str, unit: str, table: str, where: str, sources: dict[str, str]
) -> Any:
    var = f"{table}.{key}"
    raw = t.get(key)
    if raw is None:
        raise ConfigError(where, "missing", var)
    if isinstance(raw, Mapping):
        only(raw, {"value", "source"}, where, var)
        if "value" not in raw:
            raise ConfigError(where, "a figure table needs exactly 'value' and 'source'", var)
        src = string(raw.get("source"), where, f"{var}.source").strip()
        if not src:
            raise ConfigError(where, "missing or not a string", f"{var}.source")
        sources[var] = src
        raw = raw["value"]
    if isinstance(raw, list):
        return [_quantity(x, unit, var, where) for x in raw]
    return _quantity(raw, unit, var, where)


def _quantity(raw: Any, unit: str, var: str, where: str) -> float:
    """A figure in SI: a figure with a dimension never as a bare number."""
    return quantity(raw, unit or "dimensionless", where, var, bare=False)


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
