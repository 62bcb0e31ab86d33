"""Ask the OS for what `[realtime]` names, for one process, and say what it granted.

Applied on the process's main thread before its Zenoh session opens: threads inherit the
scheduling policy, the affinity and the timer slack of the thread that creates them, so Zenoh's
runtime threads and every node's step thread start at the rig's priority. Threads that are not
on the step path (the recorder's writer, the view, event senders, logging) call `background()`
first thing and run at normal priority again.

A refusal is never silent: one line names what is missing and how to grant it, and the process
goes on at normal priority, unless the rig says `required = true` (then `RealtimeRefused`).
The kernel's RT throttling is left as it is and reported: with it on, a step thread that never
sleeps still leaves the rest of the machine its share.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError
from hilmesh.realtime.config import RealtimeConfig

MCL_CURRENT, MCL_FUTURE = 1, 2
PR_SET_TIMERSLACK = 29
THROTTLE = Path("/proc/sys/kernel/sched_rt_runtime_us")


class RealtimeRefused(HilmeshError):
    """`required = true` and the OS refused part of the real-time settings."""


class Syscalls:
    """The few OS calls real time needs; tests replace this object, nothing else."""

    def __init__(self) -> None:
        self._libc: Any = None

    def libc(self) -> Any:
        if self._libc is None:
            self._libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return self._libc

    def set_fifo(self, priority: int) -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

    def set_other(self, tid: int = 0) -> None:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))

    def policy(self, tid: int = 0) -> int:
        return os.sched_getscheduler(tid)

    def switch_interval(self, seconds: float) -> None:
        sys.setswitchinterval(seconds)

    def set_affinity(self, cpus: set[int]) -> None:
        os.sched_setaffinity(0, cpus)

    def available_cpus(self) -> set[int]:
        return set(os.sched_getaffinity(0))

    def mlockall(self) -> None:
        if self.libc().mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))

    def timer_slack(self, ns: int) -> None:
        if self.libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))

    def rtprio_limit(self) -> int:
        import resource

        return resource.getrlimit(resource.RLIMIT_RTPRIO)[0]

    def memlock_limit(self) -> int:
        import resource

        return resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]

    def throttle(self) -> str:
        try:
            runtime = int(THROTTLE.read_text().strip())
        except (OSError, ValueError):
            return "RT throttling unknown"
        if runtime < 0:
            return "RT throttling OFF: a step thread that never sleeps could starve the machine"
        return f"RT throttling on ({runtime} of 1000000 us a second for real-time threads)"


SYSCALLS = Syscalls()


@dataclass
class Granted:
    """What the OS granted one process; `lines` say it, `refused` names what it did not."""

    process: str
    fifo: bool = False
    priority: int = 0
    cpus: tuple[int, ...] = ()
    locked: bool = False
    gc_frozen: bool = False
    lines: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    threads: dict[str, str] = field(default_factory=dict)  # node thread -> "fifo" | "other"
    fifo_threads: int = 0  # of the process's threads, once every node runs

    def summary(self) -> dict[str, Any]:
        return {
            "fifo": self.fifo,
            "priority": self.priority,
            "cpus": list(self.cpus),
            "locked": self.locked,
            "gc_frozen": self.gc_frozen,
            "refused": list(self.refused),
            "threads": dict(self.threads),
            "fifo_threads": self.fifo_threads,
        }

    def note_thread(self, name: str, sys_: Syscalls = SYSCALLS) -> None:
        """Say at what policy the calling thread runs (for the process's summary)."""
        try:
            self.threads[name] = "fifo" if sys_.policy(0) == os.SCHED_FIFO else "other"
        except OSError:
            self.threads[name] = "unknown"


def fifo_thread_count() -> int:
    """How many threads of this process run at SCHED_FIFO now (Zenoh's among them)."""
    count = 0
    for task in Path("/proc/self/task").iterdir():
        try:
            count += os.sched_getscheduler(int(task.name)) == os.SCHED_FIFO
        except (OSError, ValueError):
            continue
    return count


CAP_ENV = "HILMESH_RT_PRIORITY_MAX"
"""The highest SCHED_FIFO priority any rig on this machine may take: a test run sets it low, so
its rigs never compete with a benchmark or a bench's rig at the shipped priority."""


def priority(rt: RealtimeConfig, environ: Mapping[str, str] = os.environ) -> int:
    """The rig's priority, under the machine's cap (`HILMESH_RT_PRIORITY_MAX`) if one is set."""
    cap = environ.get(CAP_ENV, "").strip()
    if cap.isdigit() and 1 <= int(cap) < rt.priority:
        return int(cap)
    return rt.priority


def apply(rt: RealtimeConfig, process: str, sys_: Syscalls = SYSCALLS) -> Granted:
    """Ask for `rt` on the calling thread (the main one, before any session opens)."""
    g = Granted(process)
    if not rt.enabled:
        return g
    rt = replace(rt, priority=priority(rt))
    cpus = rt.cpus.get(process)
    if cpus:
        have = sys_.available_cpus()
        if not set(cpus) <= have:
            g.refused.append(
                f"cpus {list(cpus)} for process {process!r}: this machine offers "
                f"{sorted(have)}; fix [realtime.cpus]"
            )
        else:
            sys_.set_affinity(set(cpus))
            g.cpus = tuple(cpus)
    try:
        sys_.set_fifo(rt.priority)
        g.fifo, g.priority = True, rt.priority
    except PermissionError:
        limit = sys_.rtprio_limit()
        g.refused.append(
            f"SCHED_FIFO priority {rt.priority} refused (RLIMIT_RTPRIO {limit}, no "
            f"CAP_SYS_NICE): grant it with LimitRTPRIO={rt.priority} in the systemd unit, "
            f"'USER - rtprio {rt.priority}' in /etc/security/limits.conf, or "
            "AmbientCapabilities=CAP_SYS_NICE"
        )
    if rt.lock_memory:
        try:
            sys_.mlockall()
            g.locked = True
        except OSError as exc:
            limit = sys_.memlock_limit()
            shown = "unlimited" if limit < 0 else f"{limit} bytes"
            g.refused.append(
                f"mlockall refused ({exc.strerror}; RLIMIT_MEMLOCK {shown}): grant it with "
                "LimitMEMLOCK=infinity in the systemd unit or 'USER - memlock unlimited' in "
                "/etc/security/limits.conf, or set lock_memory = false"
            )
    if rt.timer_slack_s > 0:
        try:
            sys_.timer_slack(max(1, round(rt.timer_slack_s * 1e9)))
        except OSError as exc:
            g.refused.append(f"timer slack refused ({exc.strerror})")
    if rt.switch_interval_s is not None:
        # A step thread woken by an answer waits for the GIL at most this long while a callback
        # thread finishes its Python (Python's own 5 ms is five steps at 1 kHz).
        sys_.switch_interval(rt.switch_interval_s)
    what = [f"SCHED_FIFO {g.priority}" if g.fifo else "normal priority"]
    if g.cpus:
        what.append(f"cpus {list(g.cpus)}")
    if g.locked:
        what.append("memory locked")
    if rt.switch_interval_s is not None:
        what.append(f"GIL switch interval {rt.switch_interval_s * 1e6:g} us")
    what.append(sys_.throttle())
    g.lines.append(f"hilmesh {process}: real time: {', '.join(what)}")
    for why in g.refused:
        tail = "" if rt.required else "; going on without it"
        g.lines.append(f"hilmesh {process}: real time: {why}{tail}")
    if g.refused and rt.required:
        raise RealtimeRefused(f"real time required by the rig but refused: {'; '.join(g.refused)}")
    return g


def freeze_gc(rt: RealtimeConfig, g: Granted | None) -> None:
    """After configure and activation: what exists now is never scanned again, and the
    collector runs only when the step loop has slack (`collect_in_slack`)."""
    if g is None or not rt.enabled or rt.gc != "freeze":
        return
    gc.collect()
    gc.freeze()
    gc.disable()
    g.gc_frozen = True


def for_router(rt: RealtimeConfig, sys_: Syscalls = SYSCALLS) -> Granted:
    """Ask for `rt` before a router's session opens, so the Zenoh threads it starts carry every
    station's step at the rig's priority (a router at normal priority behind a rig at FIFO
    delays each hop by what the machine's other work takes); `background()` after the open
    puts the calling thread back. Memory is not locked: the router's process also launches."""
    return apply(replace(rt, lock_memory=False), "router", sys_)


def background(sys_: Syscalls = SYSCALLS) -> None:
    """Run the calling thread at normal priority: it is not on the step path."""
    try:
        if sys_.policy(0) != os.SCHED_OTHER:
            sys_.set_other(0)
    except OSError:
        pass


def demote(tid: int, sys_: Syscalls = SYSCALLS) -> bool:
    """Put another thread of this process (its native id) back to normal priority."""
    try:
        sys_.set_other(tid)
        return True
    except OSError:
        return False
