"""Unit strings at the edges, SI floats inside: one shared pint registry, built at first use.

A spec declares each variable's unit as a string ("ohm", "A*s", "m^2*kg*s^-3*A^-1", "rad/s",
"1"); the dimensional set matrix needs the exponents over the base dimensions, exactly. Ratings
give values as numbers in the spec's unit or as strings with their own units ("1.45 mohm",
"13.6 A*h"); inside hilmesh every value is a float in SI base units. Angles (rad) are
dimensionless to pint, so "rad/s" has dimension 1/[time], as in Table 2-1.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import re
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilmesh.errors import HilmeshError
from hilmesh.similitude import conversions
from hilmesh.similitude.conversions import Entry
from hilmesh.similitude.spec import BASE_DIMENSIONS, Dimension

if TYPE_CHECKING:
    import pint

# pint logs a warning and silently picks one reading of an ambiguous name ("amps" = atto-m/s);
# _check_names below turns that into an error instead, so the log line would only be noise.
logging.getLogger("pint").setLevel(logging.ERROR)

# pint's own disk cache of its parsed definitions: reading them takes about 0.45 s, the cached copy
# about 0.05 s, and every daemon reads its spec's units at start. The folder is
# $HILMESH_UNIT_CACHE ("" = no cache), else hilmesh/pint in the user's cache directory.
CACHE_ENV = "HILMESH_UNIT_CACHE"


def cache_folder() -> Path | None:
    """Where pint's cached definitions live (None: not cached)."""
    text = os.environ.get(CACHE_ENV)
    if text is not None:
        return Path(text) if text else None
    try:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    except RuntimeError:  # no home directory to find
        return None
    return Path(base) / "hilmesh" / "pint"


@functools.cache
def registry() -> pint.UnitRegistry:
    """The one registry every unit string of hilmesh is read with (rig, specs, ratings, presets).

    Built at first use, from pint's disk cache when it can. A cache that cannot be written costs
    only the uncached build; one that cannot be read (cut short by a killed process) is removed,
    so that the next process writes it anew.
    """
    import pint

    folder = cache_folder()
    if folder is not None:
        try:
            return pint.UnitRegistry(cache_folder=folder)
        except Exception:  # any failure of the cache falls back to no cache
            for item in folder.glob("*.pickle") if folder.is_dir() else ():
                with contextlib.suppress(OSError):
                    item.unlink()
    return pint.UnitRegistry()


_NAME = re.compile(r"[^\W\d]\w*")

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")
_MAX_DENOMINATOR = 1000


class UnitError(HilmeshError):
    """A unit or quantity string pint cannot read, or a quantity of the wrong dimension."""


def _unit(unit: str) -> pint.Unit:
    if not isinstance(unit, str):
        raise UnitError(f"unit must be a string, got {unit!r}")
    return _parsed_unit(unit)


@functools.lru_cache(maxsize=1024)
def _parsed_unit(unit: str) -> pint.Unit:
    """`unit` read once per process (a spec's few units are read for every value it rates)."""
    import pint

    ureg = registry()
    text = unit.strip()
    if text in ("", "1"):
        return ureg.dimensionless
    _check_names(unit, text)
    try:
        return ureg.parse_units(text.replace("^", "**"))
    except (pint.errors.PintError, AttributeError, TypeError, ValueError, SyntaxError) as exc:
        raise UnitError(f"unknown unit {unit!r} ({_reason(exc)})") from None


def _check_names(unit: str, text: str) -> None:
    """Reject names pint reads in several ways unless the plain (unprefixed) one comes first,
    which is the one pint picks ("Pa" = pascal, not peta-year; "amps" would be atto-m/s)."""
    for name in _NAME.findall(text):
        options = registry().parse_unit_name(name)
        if not options:
            raise UnitError(f"unknown unit {unit!r} ({name!r} is not defined)")
        if len(options) > 1 and options[0][0]:
            readings = ", ".join(f"{p}{u}{s}" for p, u, s in options)
            raise UnitError(f"ambiguous unit {unit!r} ({name!r} reads as {readings})")


def _reason(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _dimension(dimensionality: pint.util.UnitsContainer, what: str) -> Dimension:
    exponents: dict[str, float] = {k: float(v) for k, v in dict(dimensionality).items()}  # type: ignore[arg-type]
    unknown = sorted(set(exponents) - set(BASE_DIMENSIONS))
    if unknown:
        raise UnitError(f"{what} has dimension {', '.join(unknown)} outside the SI base dimensions")
    out = []
    for name in BASE_DIMENSIONS:
        e = Fraction(exponents.get(name, 0.0)).limit_denominator(_MAX_DENOMINATOR)
        out.append(e)
    return tuple(out)


def dimension_of(unit: str) -> Dimension:
    """Exponents of `unit` over BASE_DIMENSIONS, as exact fractions ("ohm" -> (2,1,-3,-2,0,0,0))."""
    known = _conversion(unit)
    if known is not None:
        return known[1]
    return _dimension(_unit(unit).dimensionality, f"unit {unit!r}")


def _conversion(unit: str) -> Entry | None:
    """(SI factor, dimension) of `unit` as `_unit` reads it, remembered across processes; None for
    a unit with an offset or a dimension outside the SI base ones (pint converts those)."""
    if not isinstance(unit, str):
        raise UnitError(f"unit must be a string, got {unit!r}")
    key = f"unit:{unit}"
    known = conversions.lookup(key, cache_folder())
    if known is None:
        known = _entry(_unit(unit))
        if known is not None:
            conversions.remember(key, known, cache_folder())
    return known


def known_quantity(text: str, unit: str | None = None, *, base: bool = True) -> float | None:
    """A whole quantity string as pint reads one ("10 ms", "-6000 rpm", "0.1 %") in SI base
    units, by way of `unit` when given, from remembered conversions (pint reads each unit text
    once); in `unit` itself if not `base`. None where the caller's pint has to answer: an
    error, an offset unit, a number inside the unit text ("1/60 s")."""
    match = _NUMBER.match(text) if isinstance(text, str) else None
    if match is None or not match.group(2):
        return None
    given = _remembered(f"quantity:{match.group(2)}", _quantity_unit, match.group(2))
    want = None if unit is None else _remembered(f"to:{unit}", _to_unit, unit)
    if given is None or (unit is not None and (want is None or want[1] != given[1])):
        return None
    magnitude = float(match.group(1))
    if want is None:
        return magnitude * given[0]
    in_unit = magnitude * (given[0] / want[0])  # as pint converts: the ratio of root factors
    return in_unit * want[0] if base else in_unit


def _remembered(key: str, read: Callable[[str], pint.Unit | None], text: str) -> Entry | None:
    known = conversions.lookup(key, cache_folder())
    if known is None:
        unit = read(text)
        known = None if unit is None else _entry(unit)
        if known is not None:
            conversions.remember(key, known, cache_folder())
    return known


def _quantity_unit(text: str) -> pint.Unit | None:
    """The units of "N <text>" as pint reads the whole string, when they are all of it (a text
    with a number of its own in it, "1/60 s", goes to pint every time)."""
    ureg: Any = registry()
    try:
        one, two = (ureg.Quantity(f"{n} {text}") for n in (1, 2))
    except Exception:  # pint raises several unrelated types for unreadable text
        return None
    same = one.magnitude == 1 and two.magnitude == 2 and one.units == two.units
    return one.units if same else None


def _to_unit(text: str) -> pint.Unit | None:
    ureg: Any = registry()
    try:
        return ureg.parse_units(text)
    except Exception:  # as above: pint will word the error when it converts
        return None


def _entry(unit: pint.Unit) -> Entry | None:
    """The conversion of `unit` when it is a plain factor on SI base units (0 stays 0)."""
    import pint

    ureg = registry()
    try:
        zero, one, two = (ureg.Quantity(x, unit).to_base_units().magnitude for x in (0.0, 1.0, 2.0))
        dim = _dimension(unit.dimensionality, "unit")
    except (pint.errors.PintError, UnitError):
        return None
    factor = float(one)
    return (factor, dim) if zero == 0.0 and two == 2.0 * factor else None


def format_dimension(dim: Dimension) -> str:
    """ "m^2*kg*s^-3*A^-1" style text of a dimension vector ("1" when dimensionless)."""
    symbols = ("m", "kg", "s", "A", "K", "mol", "cd")
    parts = []
    for symbol, e in zip(symbols, dim, strict=True):
        if e == 0:
            continue
        if e == 1:
            parts.append(symbol)
        elif e.denominator == 1:
            parts.append(f"{symbol}^{e}")
        else:
            parts.append(f"{symbol}^({e})")
    return "*".join(parts) if parts else "1"


def to_si(value: object, unit: str) -> float:
    """`value` (a number in `unit`, or a string with its own units) as a float in SI base units.

    A string's units must have the dimension of `unit`; a bare number string is read in `unit`.
    """
    target_known = _conversion(unit)
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise UnitError(f"expected a number or a string with units, got {value!r}")
    if target_known is not None:
        fast = _known_si(value, unit, target_known)
        if fast is not None:
            return fast
    target = _unit(unit)
    if isinstance(value, str):
        match = _NUMBER.match(value)
        if match is None:
            raise UnitError(f"cannot read {value!r} as a number with units")
        magnitude = float(match.group(1))
        unit_text = match.group(2)
        given = _unit(unit_text) if unit_text else target
        if given.dimensionality != target.dimensionality:
            got = format_dimension(_dimension(given.dimensionality, value))
            want = format_dimension(_dimension(target.dimensionality, unit))
            raise UnitError(f"{value!r} has dimension {got}, expected {unit} ({want})")
    else:
        magnitude = float(value)
        given = target
    if not math.isfinite(magnitude):
        raise UnitError(f"{value!r} is not a finite number")
    si = registry().Quantity(magnitude, given).to_base_units().magnitude
    result = float(si)
    if not math.isfinite(result):
        raise UnitError(f"{value!r} is not finite in SI units")
    return result


def _known_si(value: int | float | str, unit: str, target: Entry) -> float | None:
    """`to_si` from remembered conversions; None where pint has to answer (or word the error)."""
    if isinstance(value, str):
        match = _NUMBER.match(value)
        if match is None:
            return None
        magnitude = float(match.group(1))
        given = _conversion(match.group(2)) if match.group(2) else target
        if given is None or given[1] != target[1]:
            return None
    else:
        magnitude, given = float(value), target
    if not math.isfinite(magnitude):
        raise UnitError(f"{value!r} is not a finite number")
    result = magnitude * given[0]  # as pint converts: the value times the unit's root factor
    if not math.isfinite(result):
        raise UnitError(f"{value!r} is not finite in SI units")
    return result


def from_si(value: float, unit: str) -> float:
    """The SI float `value` expressed in `unit` (for display at the edges)."""
    target = _unit(unit)
    ureg = registry()
    base = ureg.Quantity(1.0, target).to_base_units().units
    return float(ureg.Quantity(value, base).to(target).magnitude)


def parse_quantity(text: str) -> tuple[float, Dimension]:
    """A string with units ("1000 A/s") as (SI magnitude, dimension); for values whose expected
    unit is derived rather than declared (rate limits)."""
    if not isinstance(text, str):
        raise UnitError(f"expected a string with units, got {text!r}")
    match = _NUMBER.match(text)
    if match is None:
        raise UnitError(f"cannot read {text!r} as a number with units")
    unit = match.group(2) or "1"
    return to_si(text, unit), dimension_of(unit)
