"""Checks of the values a TOML file holds: names, strings, flags, shares, quantities with units,
and the tables and keys they sit in.

Every config reader (the rig, its sites and real-time settings, scenarios, profiles, maps)
checks with these, so a bad value reads the same wherever it is: one `ConfigError` naming the
file, the entry and what was wrong. Pure: no files, no mesh.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

from hilmesh.errors import ConfigError

_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


def only(data: Mapping[str, Any], allowed: set[str], where: str, at: str) -> None:
    for key in data:
        if key not in allowed:
            prefix = f"{at}." if at else ""
            raise ConfigError(
                where, f"unknown entry (allowed: {', '.join(sorted(allowed))})", prefix + key
            )


def table(data: Mapping[str, Any], key: str, where: str, required: bool = False) -> Mapping:
    if key not in data:
        if required:
            raise ConfigError(where, "missing section", f"[{key}]")
        return {}
    value = data[key]
    if not isinstance(value, Mapping):
        raise ConfigError(where, "must be a table", key)
    return value


def name_of(value: Any, where: str, at: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise ConfigError(
            where, f"must be a name of letters, digits, '-' or '_', got {value!r}", at
        )
    return value


def string(value: Any, where: str, at: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(where, "missing or not a string", at)
    return value


def flag(value: Any, where: str, at: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(where, f"must be true or false, got {value!r}", at)
    return value


def share(value: Any, where: str, at: str) -> float:
    """A share between 0 and 1: a number (0.001) or a percentage string ("0.1 %")."""
    number = quantity(value, "dimensionless", where, at)
    if not 0.0 <= number <= 1.0:
        raise ConfigError(where, f"must be a share from 0 to 1 (0 % to 100 %), got {value!r}", at)
    return number


def quantity(value: Any, unit: str | None, where: str, at: str) -> float:
    """A number (already SI) or a string with units, converted to SI base units."""
    if isinstance(value, bool):
        raise ConfigError(where, f"must be a number or a quantity string, got {value!r}", at)
    if isinstance(value, int | float):
        number = float(value)
    elif isinstance(value, str):
        number = _parse(value, unit, where, at)
    else:
        raise ConfigError(where, f"must be a number or a quantity string, got {value!r}", at)
    if not math.isfinite(number):
        raise ConfigError(where, "must be finite", at)
    return number


def registry() -> Any:
    """The shared pint registry, loaded on first use."""
    from hilmesh.similitude.units import registry

    return registry()


def _parse(text: str, unit: str | None, where: str, at: str) -> float:
    from hilmesh.similitude.units import known_quantity

    known = known_quantity(text, unit)  # without pint, once a process has read the unit text
    if known is not None:
        return known
    import pint

    try:
        q = registry().Quantity(text)
        if unit is not None:
            q = q.to(unit)
        return float(q.to_base_units().magnitude)
    except (pint.errors.PintError, ValueError, TypeError, AttributeError) as exc:
        expect = f" in {unit}" if unit else ""
        raise ConfigError(
            where, f"cannot read {text!r} as a quantity{expect} ({exc})", at
        ) from None
