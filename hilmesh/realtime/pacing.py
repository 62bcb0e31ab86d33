"""Pacing a real-time loop on an absolute clock.

Deadlines are `t0 + n * dt` on CLOCK_MONOTONIC, never `now + dt`, so a late step does not shift
every step after it. The wait sleeps (Python 3.11's `time.sleep` is an absolute
`clock_nanosleep`), optionally to `spin` before the deadline, and waits out the rest with
`os.sched_yield()`, which hands the CPU to any thread of equal priority (never `time.sleep(0)`,
which does not yield). With the collector frozen, a collection of the youngest generation runs
only when at least half a step of slack is left and the generation is full, counted and timed.
"""

from __future__ import annotations

import gc
import os
import time

from hilmesh.realtime.stepstats import StepStats

YOUNG = 700
"""Objects in the youngest generation before a collection in slack (the collector's default)."""


def wait_until(deadline: float, spin: float = 0.0) -> None:
    """Return at `deadline` (monotonic s): asleep until `spin` before it, then yielding."""
    left = deadline - spin - time.monotonic()
    if left > 0:
        time.sleep(left)
    if spin > 0:
        while time.monotonic() < deadline:
            os.sched_yield()


def collect_in_slack(deadline: float, dt: float, stats: StepStats) -> None:
    """A young-generation collection if the collector is off and half a step is left."""
    if gc.isenabled() or gc.get_count()[0] < YOUNG:
        return
    start = time.monotonic()
    if deadline - start < 0.5 * dt:
        return
    gc.collect(0)
    stats.gc_runs += 1
    stats.gc_ns += round((time.monotonic() - start) * 1e9)
