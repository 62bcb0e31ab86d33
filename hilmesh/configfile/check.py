"""Checks of the values a TOML file holds: names, strings, flags, shares, quantities with units,
and the tables and keys they sit in.

Every config reader (the rig, its sites and real-time settings, scenarios, profiles, maps)
checks with these, so a bad value reads the same wherever it is: one `ConfigError` naming the
file, the entry and what was wrong. Pure: no files, no mesh.
"""

from __future__ import annotations

import math
import re
from collections.abc import Collection, Iterable, Iterator, Mapping
from typing import Any

from hilmesh.errors import ConfigError

_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


def only(data: Mapping[str, Any], allowed: Collection[str], where: str, at: str = "") -> None:
    """Every key of `data` is one of `allowed` (`at`: where `data` stands, for the message)."""
    for key in data:
        if key not in allowed:
            prefix = f"{at}." if at else ""
            raise ConfigError(
                where, f"unknown entry (allowed: {', '.join(sorted(allowed))})", prefix + key
            )


def table(
    data: Mapping[str, Any], key: str, where: str, required: bool = False, at: str = ""
) -> Mapping:
    """The table `key` of `data` (`at`: where `data` stands), empty when it is left out."""
    full = f"{at}.{key}" if at else key
    if key not in data:
        if required:
            raise ConfigError(where, "missing section", f"[{full}]")
        return {}
    value = data[key]
    if not isinstance(value, Mapping):
        raise ConfigError(where, "must be a table", full)
    return value


def name_of(value: Any, where: str, at: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise ConfigError(
            where, f"must be a name of letters, digits, '-' or '_', got {value!r}", at
        )
    return value


def tables(data: Mapping[str, Any], key: str, where: str) -> Iterator[tuple[str, Mapping, str]]:
    """`[key.NAME]` tables, each as (NAME, its table, where it stands: `key.NAME`); every NAME a
    name, every entry a table."""
    for name, value in table(data, key, where).items():
        at = f"{key}.{name}"
        name_of(name, where, at)
        if not isinstance(value, Mapping):
            raise ConfigError(where, "must be a table", at)
        yield name, value, at


def string(value: Any, where: str, at: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(where, "missing or not a string", at)
    return value


def text(value: Any, where: str, at: str) -> str:
    """A string that may be empty (a description, a default left blank)."""
    if not isinstance(value, str):
        raise ConfigError(where, f"must be a string, got {value!r}", at)
    return value


def strings(
    value: Any, where: str, at: str, what: str = "strings", one: bool = False
) -> tuple[str, ...]:
    """A list of non-empty strings (`one`: a single string stands for a list of one)."""
    if one and isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(where, f"must be a list of {what}", at)
    return tuple(value)


def choice(value: Any, choices: Iterable[str], where: str, at: str, what: str | None = None) -> str:
    """One of a closed set of words (`what` names the word: "unknown role 'x' (one of ...)")."""
    options = tuple(choices)
    if not isinstance(value, str) or value not in options:
        if what is not None:
            known = ", ".join(str(c) for c in options)
            raise ConfigError(where, f"unknown {what} {value!r} (one of {known})", at)
        words = [repr(str(c)) for c in options]
        listed = f"{', '.join(words[:-1])} or {words[-1]}" if len(words) > 1 else words[0]
        raise ConfigError(where, f"must be {listed}, got {value!r}", at)
    return value


def integer(value: Any, where: str, at: str, lo: int | None = None, hi: int | None = None) -> int:
    """A whole number, within [lo, hi] where given."""
    ok = isinstance(value, int) and not isinstance(value, bool)
    if ok and (lo is None or value >= lo) and (hi is None or value <= hi):
        return int(value)
    if lo is not None and hi is not None:
        bound = f" from {lo} to {hi}"
    elif lo is not None:
        bound = f" >= {lo}"
    else:
        bound = f" <= {hi}" if hi is not None else ""
    raise ConfigError(where, f"must be a whole number{bound}, got {value!r}", at)


def number(
    value: Any,
    where: str,
    at: str,
    lo: float | None = None,
    hi: float | None = None,
    open_lo: bool = False,
) -> float:
    """A plain finite number (no unit) within [lo, hi] (`open_lo`: (lo, hi])."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(where, f"must be a number, got {value!r}", at)
    below = lo is not None and (value <= lo if open_lo else value < lo)
    if below or (hi is not None and value > hi):
        low = "" if lo is None else f"{'>' if open_lo else '>='} {lo:g}"
        high = "" if hi is None else f"<= {hi:g}"
        raise ConfigError(
            where, f"must be {' and '.join(b for b in (low, high) if b)}, got {value!r}", at
        )
    return float(value)


def flag(value: Any, where: str, at: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(where, f"must be true or false, got {value!r}", at)
    return value


def share(value: Any, where: str, at: str) -> float:
    """A share between 0 and 1: a number (0.001) or a percentage string ("0.1 %")."""
    si = quantity(value, "dimensionless", where, at)
    if not 0.0 <= si <= 1.0:
        raise ConfigError(where, f"must be a share from 0 to 1 (0 % to 100 %), got {value!r}", at)
    return si


def quantity(value: Any, unit: str | None, where: str, at: str, bare: bool = True) -> float:
    """A number (already SI) or a string with units, converted to SI base units.

    `bare=False`: a number without a unit is refused where `unit` has a dimension, since the
    person who wrote it meant some unit (milliohms read as ohms is a 1000x error)."""
    if isinstance(value, bool):
        raise ConfigError(where, f"must be a number or a quantity string, got {value!r}", at)
    if not bare and unit not in (None, "", "1", "dimensionless") and not _has_unit(value):
        raise ConfigError(where, f'{value!r} needs a unit (e.g. "{value} {unit}")', at)
    if isinstance(value, int | float):
        si = float(value)
    elif isinstance(value, str):
        si = _parse(value, unit, where, at)
    else:
        raise ConfigError(where, f"must be a number or a quantity string, got {value!r}", at)
    if not math.isfinite(si):
        raise ConfigError(where, "must be finite", at)
    return si


def _has_unit(value: Any) -> bool:
    """A string with letters after its number ("1.45 mohm"; "0.004" and 0.004 have none)."""
    return isinstance(value, str) and any(c.isalpha() for c in value.lstrip("+-0123456789.eE "))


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
