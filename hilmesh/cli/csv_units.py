"""A characterisation log from a CSV whose headers carry units: `t (s)`, `I (mA)`, `V [V]`.

Instruments and spreadsheets write their own column names and units; `--columns
t=Time,I=Current,V=Voltage` maps ours to theirs, and the unit in a header (or in the mapping,
`I=Current (mA)`) converts the column to SI. A unit of the wrong kind (a current in volts) is a
one-line error naming the column.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hilmesh.errors import ConfigError

if TYPE_CHECKING:
    from hilmesh.characterize.measurement import Measurement

WANTED: dict[str, str] = {"t": "s", "I": "A", "V": "V"}
"""Our columns and their SI unit."""
_UNIT = re.compile(r"^\s*(?P<name>.*?)\s*(?:\((?P<p>[^()]*)\)|\[(?P<b>[^\[\]]*)\])\s*$")


def split_header(cell: str) -> tuple[str, str]:
    """`I (mA)` -> ("I", "mA"); `V [V]` -> ("V", "V"); `t` -> ("t", "")."""
    m = _UNIT.match(cell)
    if m is None:
        return cell.strip(), ""
    return m.group("name"), (m.group("p") or m.group("b") or "").strip()


def parse_columns(text: str | None) -> dict[str, str]:
    """`t=Time,I=Current (mA),V=Voltage` -> {"t": "Time", "I": "Current (mA)", "V": ...}."""
    if not text:
        return {}
    out: dict[str, str] = {}
    for part in text.split(","):
        ours, eq, theirs = part.partition("=")
        ours, theirs = ours.strip(), theirs.strip()
        if not eq or ours not in WANTED or not theirs:
            raise ConfigError(
                "--columns",
                f"expected t=COLUMN,I=COLUMN,V=COLUMN (a unit may follow in parentheses), "
                f"got {part.strip()!r}",
            )
        out[ours] = theirs
    return out


def _factor(unit: str, si: str, column: str, where: str) -> float:
    """Multiplier from `unit` to `si` (e.g. mA -> A: 0.001); offsets (degC) are refused."""
    if not unit or unit == si:
        return 1.0
    from hilmesh.similitude.units import to_si

    try:
        one = to_si(f"1 {unit}", si)
        zero = to_si(f"0 {unit}", si)
    except Exception as exc:  # UnitError or pint's own: one line naming the column
        raise ConfigError(
            where, f"column {column!r}: unit {unit!r} is not in {si} ({exc})"
        ) from None
    if zero != 0.0:
        raise ConfigError(where, f"column {column!r}: unit {unit!r} has an offset; give it in {si}")
    return one


def read_measurement(path: str | Path, columns: Mapping[str, str] | None = None) -> Measurement:
    """A `hilmesh.characterize.measurement.Measurement` from a CSV with unit-carrying headers."""
    from hilmesh.characterize.measurement import Measurement

    where = str(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise ConfigError(where, f"cannot read: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(where, f"not a CSV text file ({exc})") from None
    if not rows:
        raise ConfigError(where, "empty file (expected a header such as t (s),I (A),V (V))")
    header = [cell.strip() for cell in rows[0]]
    names = [split_header(cell) for cell in header]
    mapping = dict(columns or {})
    index: dict[str, tuple[int, float]] = {}
    for ours, si in WANTED.items():
        want = mapping.get(ours, ours)
        want_name, want_unit = split_header(want)
        found = [
            i
            for i, (cell, (name, _u)) in enumerate(zip(header, names, strict=True))
            if want in (cell, name) or want_name == name
        ]
        if not found:
            known = ", ".join(header) or "(none)"
            hint = "" if mapping else "; map yours with --columns t=...,I=...,V=..."
            what = want if want == ours else f"{ours} (column {want!r})"
            raise ConfigError(where, f"missing {what}; columns: {known}{hint}")
        if len(found) > 1:
            raise ConfigError(
                where, f"several columns match {want!r}: " + ", ".join(header[i] for i in found)
            )
        i = found[0]
        unit = names[i][1] or want_unit
        index[ours] = (i, _factor(unit, si, header[i], where))
    cols: dict[str, list[float]] = {k: [] for k in WANTED}
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        for ours, (i, factor) in index.items():
            if i >= len(row):
                raise ConfigError(
                    where, f"{len(row)} fields, header has {len(header)}", f"line {line}"
                )
            text = row[i].strip()
            try:
                value = float(text)
            except ValueError:
                raise ConfigError(
                    where, f"{header[i]} is not a number: {text!r}", f"line {line}"
                ) from None
            if not math.isfinite(value):
                raise ConfigError(where, f"{header[i]} is not finite: {text!r}", f"line {line}")
            cols[ours].append(value * factor)
    t, current, v = (np.asarray(cols[k], dtype=float) for k in WANTED)
    return Measurement(t, current, v, origin=where)
