"""The guard against a real-time thread that stops yielding.

A SCHED_FIFO thread that spins takes its CPU from every normal thread; the kernel's RT throttling
still leaves the rest of the machine a share of each second, and this watchdog runs at normal
priority in that share. It reads each real-time thread's CPU time from
`/proc/self/task/<tid>/schedstat` and, when one has run for `limit` seconds of CPU out of as
many seconds of wall time (it has not slept), puts that thread back to normal priority, says so
in one line and stops the rig through `stop`, so every node goes through its safe exit.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

from hilmesh.realtime.grant import SYSCALLS, Syscalls, background, demote

TASKS = Path("/proc/self/task")
LIMIT_S = 0.1
"""CPU time without a pause that marks a spinning thread (s)."""
BUSY = 0.95
"""The share of wall time a spinning thread was on its CPU over the window."""


def cpu_ns(tid: int) -> int | None:
    """The thread's time on a CPU so far (ns), or None if it has ended."""
    try:
        return int((TASKS / str(tid) / "schedstat").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def spinning(
    before: dict[int, tuple[int, float]], now: dict[int, tuple[int, float]], limit: float
) -> list[int]:
    """Threads whose CPU time grew by at least BUSY of the wall time between two looks, over a
    window of at least `limit` seconds. Pure: (cpu ns, wall s) per thread id in, ids out."""
    out = []
    for tid, (cpu, wall) in now.items():
        if tid not in before:
            continue
        cpu0, wall0 = before[tid]
        span = wall - wall0
        if span >= 0.99 * limit and (cpu - cpu0) / 1e9 >= BUSY * span:
            out.append(tid)
    return out


class SpinWatchdog:
    """Watches this process's real-time threads until `stop` is set."""

    def __init__(
        self,
        stop: threading.Event,
        log: Callable[[str], None],
        limit: float = LIMIT_S,
        sys_: Syscalls = SYSCALLS,
    ) -> None:
        self.stop = stop
        self.log = log
        self.limit = limit
        self.sys = sys_
        self.tripped: list[int] = []
        self._thread = threading.Thread(target=self._run, name="rt-watchdog", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _realtime_threads(self) -> dict[int, tuple[int, float]]:
        me = threading.get_native_id()
        out = {}
        for entry in TASKS.iterdir():
            tid = int(entry.name)
            if tid == me:
                continue
            try:
                if self.sys.policy(tid) not in (os.SCHED_FIFO, os.SCHED_RR):
                    continue
            except OSError:
                continue
            cpu = cpu_ns(tid)
            if cpu is not None:
                out[tid] = (cpu, time.monotonic())
        return out

    def _run(self) -> None:
        background(self.sys)
        looks: list[dict[int, tuple[int, float]]] = []
        while not self.stop.wait(self.limit / 2):
            looks.append(self._realtime_threads())
            looks = looks[-3:]
            if len(looks) < 3:
                continue
            for tid in spinning(looks[0], looks[-1], self.limit):
                demote(tid, self.sys)
                self.tripped.append(tid)
                self.log(
                    f"hilmesh: real time: thread {tid} ran {self.limit * 1000:.0f} ms at "
                    "real-time priority without yielding; put back to normal priority, "
                    "stopping the rig (instruments safe)"
                )
                self.stop.set()
