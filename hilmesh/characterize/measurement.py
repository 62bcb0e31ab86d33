"""A characterisation log: time, current and voltage of one unit, written to CSV.

The CSV has a header naming at least the columns `t,I,V` (s, A, V; positive I discharges); other
columns are ignored (`hilmesh.cli.csv_units` reads it back, and headers in other units).
Anything that would make the regression meaningless (non-numbers, NaN, time not increasing, too
few rows, a current that never changes) is a one-line ConfigError naming the file and the row,
before any arithmetic.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hilmesh.errors import ConfigError

COLUMNS = ("t", "I", "V")
MIN_ROWS = 10


@dataclass(frozen=True)
class Measurement:
    """Samples of one unit: t (s), I (A, + = discharge), V (V), equal lengths."""

    t: np.ndarray
    I: np.ndarray  # noqa: E741 - the thesis's symbol
    V: np.ndarray
    origin: str = "<memory>"

    def __post_init__(self) -> None:
        check(self.t, self.I, self.V, self.origin)

    @property
    def n(self) -> int:
        return len(self.t)

    def window(self, start: int, stop: int | None = None) -> Measurement:
        return Measurement(self.t[start:stop], self.I[start:stop], self.V[start:stop], self.origin)


def check(t: np.ndarray, current: np.ndarray, v: np.ndarray, where: str) -> None:
    if not (len(t) == len(current) == len(v)):
        raise ConfigError(where, f"columns differ in length ({len(t)}, {len(current)}, {len(v)})")
    if len(t) < MIN_ROWS:
        raise ConfigError(where, f"needs at least {MIN_ROWS} samples, got {len(t)}")
    for name, col in (("t", t), ("I", current), ("V", v)):
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise ConfigError(where, f"not a finite number: {col[bad[0]]!r}", f"{name}[{bad[0]}]")
    steps = np.diff(t)
    back = np.flatnonzero(steps <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise ConfigError(where, f"time must increase, {t[i]!r} after {t[i - 1]!r}", f"t[{i}]")
    if float(np.ptp(current)) == 0.0:
        raise ConfigError(
            where, "the current never changes: the resistances cannot be told from V_OC", "I"
        )


def write_csv(path: str | Path, m: Measurement, extra: dict[str, np.ndarray] | None = None) -> None:
    """The measurement as CSV (full float precision), with optional extra columns."""
    extra = extra or {}
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow([*COLUMNS, *extra])
        cols = [m.t, m.I, m.V, *extra.values()]
        for i in range(m.n):
            w.writerow([repr(float(c[i])) for c in cols])
