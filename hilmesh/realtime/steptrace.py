"""Per-step timestamps across the processes of a rig: where a step's time goes, in a real run.

With `HILMESH_STEP_TRACE=DIR` in the environment, every process of a rig marks named points of
each step (the sim host's start, the command's put, the station's callback, its driver call,
the measurement's arrival, ...) in memory and writes them at exit to `DIR/steptrace-PID.csv`
(`k,point,ns`). All processes of one machine share CLOCK_MONOTONIC, so the files of one run line
up step by step; `segments()` turns them into the time between consecutive points. Unset, the
tracer is `NULL`, whose `mark`, `point` and `now` do nothing: a step path takes `tracer()` once,
at construction, and calls it unconditionally (an empty call, no test per point).

A microbenchmark times each piece on a warm CPU; a trace times them as they happen, on CPUs
that sleep between the steps of a real-time run.
"""

from __future__ import annotations

import atexit
import csv
import itertools
import os
import statistics
import threading
import time
from array import array
from collections.abc import Iterable, Sequence
from pathlib import Path

ENV = "HILMESH_STEP_TRACE"
MAX_MARKS = 5_000_000  # about 85 MB; a longer run keeps its first marks


class StepTrace:
    """Marks (k, point, ns) in preallocated arrays, from any thread; written once, at exit."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self._k = array("q")
        self._point = array("H")
        self._ns = array("q")
        self._names: list[str] = []
        self._ids: dict[str, int] = {}
        self._lock = threading.Lock()
        self.dropped = 0

    def point(self, name: str) -> int:
        """The id of a named point (registered once, outside the step path)."""
        with self._lock:
            if name not in self._ids:
                self._ids[name] = len(self._names)
                self._names.append(name)
            return self._ids[name]

    @staticmethod
    def now() -> int:
        """A time to mark with later (`time.monotonic_ns()`)."""
        return time.monotonic_ns()

    def mark(self, k: int, point: int, ns: int | None = None) -> None:
        """Step k reached `point` now (or at `ns`, a `time.monotonic_ns()` taken earlier)."""
        if len(self._ns) >= MAX_MARKS:
            self.dropped += 1
            return
        self._k.append(k)
        self._point.append(point)
        self._ns.append(time.monotonic_ns() if ns is None else ns)

    def write(self) -> Path | None:
        """Write the marks to DIR/steptrace-PID.csv; None if there are none."""
        if not self._ns:
            return None
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"steptrace-{os.getpid()}.csv"
        names = self._names
        with path.open("w", newline="", encoding="utf-8") as f:
            out = csv.writer(f)
            out.writerow(("k", "point", "ns"))
            for k, p, ns in zip(self._k, self._point, self._ns, strict=True):
                out.writerow((k, names[p], ns))
        return path


class NullTrace:
    """The tracer when tracing is off: every call does nothing (and `now` is 0)."""

    def point(self, name: str) -> int:
        return 0

    def mark(self, k: int, point: int, ns: int | None = None) -> None:
        pass

    def now(self) -> int:
        return 0


NULL = NullTrace()
Tracer = StepTrace | NullTrace


def _from_env() -> StepTrace | None:
    where = os.environ.get(ENV)
    if not where:
        return None
    trace = StepTrace(Path(where))
    atexit.register(trace.write)
    return trace


TRACE: StepTrace | None = _from_env()
"""This process's trace, or None when HILMESH_STEP_TRACE is not set."""


def tracer() -> Tracer:
    """This process's trace, or `NULL` when HILMESH_STEP_TRACE is not set."""
    return NULL if TRACE is None else TRACE


def step_path(binding: str, station: str) -> tuple[str, ...]:
    """The points one step of `binding` on `station` passes, in order (the sim host and the
    coordinator marking on one clock, the station on the same machine's)."""
    return (
        "simhost.start",
        "simhost.sent",
        f"coordinator.{binding}.cmd",
        f"station.{station}.cmd",
        f"station.{station}.driver",
        f"station.{station}.sent",
        f"coordinator.{binding}.meas",
        f"coordinator.{binding}.out",
        "simhost.answered",
    )


def load(directory: Path) -> dict[str, dict[int, int]]:
    """Every trace file of a run: point -> {k: ns} (the first mark of a step at a point)."""
    points: dict[str, dict[int, int]] = {}
    for path in sorted(directory.glob("steptrace-*.csv")):
        with path.open(newline="", encoding="utf-8") as f:
            for row in csv.DictReader(f):
                at = points.setdefault(row["point"], {})
                at.setdefault(int(row["k"]), int(row["ns"]))
    return points


def segments(
    points: dict[str, dict[int, int]], path: Sequence[str], skip: int = 10
) -> list[tuple[str, dict[str, float]]]:
    """p50/p90/p99 (us) of the time between consecutive points of `path`, over the steps that
    reached them all (after the first `skip`), plus the whole path's."""
    steps = set.intersection(*(set(points.get(p, {})) for p in path)) if path else set()
    ks = sorted(steps)[skip:]
    out = []
    pairs = [*itertools.pairwise(path), (path[0], path[-1])]
    for a, b in pairs:
        values = [(points[b][k] - points[a][k]) / 1000.0 for k in ks]
        out.append((f"{a} -> {b}", _quantiles(values)))
    return out


def _quantiles(values: Iterable[float]) -> dict[str, float]:
    xs = sorted(values)
    if not xs:
        return {"n": 0, "p50": float("nan"), "p90": float("nan"), "p99": float("nan")}
    cut = statistics.quantiles(xs, n=100, method="inclusive") if len(xs) > 1 else [xs[0]] * 99
    return {"n": len(xs), "p50": cut[49], "p90": cut[89], "p99": cut[98]}
