"""Drive cycles: speed and grade against time, loaded from CSV and checked before use.

The packaged US EPA schedules (data/cycles, see its README for the source) are verified on every
load against the published distance and top speed, so a damaged file can never drive a rig. A
fixed-step run does not interpolate per step: `Cycle.resample(dt)` precomputes the whole cycle so
the step loop only indexes arrays.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hilmesh.configfile.packaged import Shelf
from hilmesh.errors import ConfigError

MILE = 1609.344  # m
MPH = 0.44704  # m/s

TIME, SPEED, GRADE = "cycSecs", "cycMps", "cycGrade"

# The checks printed in data/cycles/README.md: (distance in miles, top speed in mph), as published
# (rounded to 0.01 mi and 0.1 mph, hence the tolerances).
PACKAGED: dict[str, tuple[float, float]] = {
    "us06": (8.01, 80.3),
    "udds": (7.45, 56.7),
    "hwfet": (10.26, 59.9),
}
_DISTANCE_TOL_MI = 0.005 + 1e-9
_SPEED_TOL_MPH = 0.05 + 1e-9


@dataclass(frozen=True, eq=False)
class Cycle:
    """A drive cycle: knots of time (s), speed (m/s) and grade (rad), linear between knots."""

    name: str
    t: np.ndarray
    speed: np.ndarray
    grade: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def distance(self) -> float:
        """Distance in m: the exact integral of the piecewise-linear speed."""
        return float(np.sum(0.5 * (self.speed[1:] + self.speed[:-1]) * np.diff(self.t)))

    @property
    def top_speed(self) -> float:
        return float(np.max(self.speed))

    def n_steps(self, dt: float) -> int:
        """Number of whole steps of dt that fit in the cycle."""
        _check_dt(dt)
        return math.floor(self.duration / dt + 1e-9)

    def at(self, t: float) -> tuple[float, float, float]:
        """(speed m/s, acceleration m/s^2, grade rad) at time t, clamped to the cycle's span.

        The acceleration is the slope of the segment that starts at or before t, so it is the
        derivative of the interpolated speed from the right (zero past the end).
        """
        ts = self.t
        if t <= ts[0]:
            i = 0
        elif t >= ts[-1]:
            return float(self.speed[-1]), 0.0, float(self.grade[-1])
        else:
            i = int(np.searchsorted(ts, t, side="right")) - 1
        h = float(ts[i + 1] - ts[i])
        f = (max(t, float(ts[0])) - float(ts[i])) / h
        v0, v1 = float(self.speed[i]), float(self.speed[i + 1])
        g0, g1 = float(self.grade[i]), float(self.grade[i + 1])
        return v0 + f * (v1 - v0), (v1 - v0) / h, g0 + f * (g1 - g0)

    def resample(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-step (v, a, grade) for a fixed-step run of `n_steps(dt)` steps.

        Step k spans [k*dt, (k+1)*dt]; v[k] is the mean speed over the step, a[k] the change of
        speed over the step divided by dt, grade[k] the grade at mid-step. With these, sum(v*dt) is
        the cycle distance and sum(m*a*v*dt) the change of kinetic energy, exactly (for steps that
        do not straddle a knot), so energy balances close without a discretisation residue.
        """
        n = self.n_steps(dt)
        edges = self.t[0] + dt * np.arange(n + 1)
        ve = np.interp(edges, self.t, self.speed)
        mid = 0.5 * (edges[:-1] + edges[1:])
        v = 0.5 * (ve[:-1] + ve[1:])
        a = np.diff(ve) / dt
        grade = np.interp(mid, self.t, self.grade)
        return v, a, grade


CYCLES = Shelf("cycle", "hilmesh.vehicle", "data/cycles", suffix=".csv", fold_case=True)


def cycle_names() -> tuple[str, ...]:
    """Names of the packaged cycles."""
    return tuple(sorted(PACKAGED))


def load_cycle(name_or_path: str | Path) -> Cycle:
    """A packaged cycle by name (case-insensitive) or a user CSV by path; ConfigError if bad."""
    found = CYCLES.find(name_or_path, cycle_names())
    if found.name is not None and found.name in PACKAGED:
        text = found.source.read_text(encoding="utf-8")
        cycle = _parse(text, found.name, f"packaged cycle {found.name}")
        verify_published(cycle)
        return cycle
    try:
        text = found.source.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(found.where, f"cannot read cycle file: {exc}") from None
    return _parse(text, Path(found.where).stem, found.where)


def _parse(text: str, name: str, where: str) -> Cycle:
    rows = list(csv.reader(text.splitlines()))
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise ConfigError(where, "empty cycle file")
    header = [c.strip() for c in rows[0]]
    for col in (TIME, SPEED):
        if col not in header:
            raise ConfigError(
                where, f"missing column (header has: {', '.join(header)})", variable=col
            )
    cols = {c: header.index(c) for c in (TIME, SPEED, GRADE) if c in header}
    data: dict[str, list[float]] = {c: [] for c in cols}
    for lineno, row in enumerate(rows[1:], start=2):
        for col, idx in cols.items():
            if idx >= len(row):
                raise ConfigError(where, f"line {lineno}: missing value", variable=col)
            try:
                x = float(row[idx])
            except ValueError:
                raise ConfigError(
                    where, f"line {lineno}: not a number: {row[idx].strip()!r}", variable=col
                ) from None
            if not math.isfinite(x):
                raise ConfigError(where, f"line {lineno}: not finite: {x}", variable=col)
            data[col].append(x)
    t = np.asarray(data[TIME], dtype=float)
    v = np.asarray(data[SPEED], dtype=float)
    g = np.asarray(data[GRADE], dtype=float) if GRADE in data else np.zeros_like(t)
    if t.size < 2:
        raise ConfigError(where, "a cycle needs at least two rows")
    if t[0] != 0.0:
        raise ConfigError(where, f"time must start at 0 s (starts at {t[0]:g})", variable=TIME)
    steps = np.diff(t)
    if np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0)) + 3  # line number of the offending row
        raise ConfigError(where, f"line {bad}: time not strictly increasing", variable=TIME)
    if np.any(v < 0):
        bad = int(np.argmax(v < 0)) + 2
        raise ConfigError(where, f"line {bad}: negative speed {v[bad - 2]:g}", variable=SPEED)
    if np.any(np.abs(g) >= 0.5):
        bad = int(np.argmax(np.abs(g) >= 0.5)) + 2
        raise ConfigError(
            where, f"line {bad}: grade {g[bad - 2]:g} rad is not a road", variable=GRADE
        )
    for arr in (t, v, g):
        arr.setflags(write=False)
    return Cycle(name=name, t=t, speed=v, grade=g)


def verify_published(cycle: Cycle) -> None:
    """Raise ConfigError unless a packaged cycle has its published distance and top speed."""
    where = f"packaged cycle {cycle.name}"
    miles, mph = PACKAGED[cycle.name]
    got_mi, got_mph = cycle.distance / MILE, cycle.top_speed / MPH
    if abs(got_mi - miles) > _DISTANCE_TOL_MI or abs(got_mph - mph) > _SPEED_TOL_MPH:
        raise ConfigError(
            where,
            f"file damaged: distance {got_mi:.3f} mi / top speed {got_mph:.2f} mph, "
            f"published {miles} mi / {mph} mph",
        )


def _check_dt(dt: float) -> None:
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"step must be a positive number of seconds, got {dt!r}")
