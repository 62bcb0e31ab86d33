"""The machine's floor for a real-time rig: what the OS and the network stack give at a rate.

Three measures, each under the settings the rig asks for (`hilmesh rt check`):
- the wake-up latency of a Python loop paced on an absolute clock, as the sim host paces its
  steps (how late each wake-up is past its deadline);
- the same by `cyclictest` (rt-tests) where it is installed: the kernel's floor without Python;
- a raw paced Zenoh round trip between two processes (a put, a subscriber that puts it back),
  with no hilmesh code on the path: the least a distributed step can cost.
Each gives p50 / p99 / p99.9 / max and the share of samples over the step's budget. A verdict
names what to change where the floor leaves a step too little room.
"""

from __future__ import annotations

import math
import os
import platform
import re
import shutil
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilmesh.realtime.pacing import wait_until


@dataclass
class Floor:
    """One measure: samples in microseconds against a budget."""

    what: str
    budget_us: float
    samples_us: list[float] = field(default_factory=list)
    missed: int = 0  # samples that never came (a round trip lost or over its wait)
    note: str = ""

    def stats(self) -> dict[str, Any]:
        v = sorted(self.samples_us)
        n = len(v) + self.missed

        def pct(q: float) -> float | None:
            if not v:
                return None
            return round(v[max(0, min(len(v) - 1, math.ceil(q * len(v)) - 1))], 1)

        over = sum(1 for x in v if x > self.budget_us) + self.missed
        return {
            "what": self.what,
            "n": n,
            "p50_us": pct(0.5),
            "p99_us": pct(0.99),
            "p999_us": pct(0.999),
            "max_us": round(v[-1], 1) if v else None,
            "over_budget": round(over / n, 6) if n else None,
            "missed": self.missed,
            "note": self.note,
        }


def wakeups(rate: float, seconds: float, spin: float = 0.0) -> Floor:
    """How late a loop paced at `rate` on an absolute clock wakes past each deadline."""
    dt = 1.0 / rate
    f = Floor("wake-up latency (Python loop, absolute clock)", budget_us=dt * 1e6)
    n = max(1, round(seconds * rate))
    t0 = time.monotonic() + dt
    out = f.samples_us
    for i in range(n):
        deadline = t0 + i * dt
        wait_until(deadline, spin)
        out.append((time.monotonic() - deadline) * 1e6)
    return f


def cyclictest(rate: float, seconds: float, priority: int | None) -> Floor | None:
    """The kernel's wake-up latency by cyclictest (None where it is not installed)."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    interval = max(1, round(1e6 / rate))
    args = [exe, "-q", "-v", "-t1", f"-i{interval}", f"-D{max(1, round(seconds))}", "-m"]
    if priority:
        args.append(f"-p{priority}")
    f = Floor("wake-up latency (cyclictest)", budget_us=1e6 / rate)
    try:
        done = subprocess.run(args, capture_output=True, text=True, timeout=seconds + 30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        f.note = f"cyclictest did not run: {exc}"
        return f
    rx = re.compile(r"^\s*\d+:\s+\d+:\s+(\d+)\s*$")
    for line in done.stdout.splitlines():
        m = rx.match(line)
        if m:
            f.samples_us.append(float(m.group(1)))
    if not f.samples_us:
        f.note = f"cyclictest gave no samples: {(done.stderr or done.stdout).strip()[:200]}"
    return f


def machine() -> dict[str, Any]:
    """What of the machine bears on real time: CPUs, kernel preemption, governor, steal."""
    preempt = preemption(platform.version())
    gov_file = Path("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor")
    try:
        governor = gov_file.read_text().strip()
    except OSError:
        governor = None
    try:
        isolated = Path("/sys/devices/system/cpu/isolated").read_text().strip() or None
    except OSError:
        isolated = None
    return {
        "cpus": os.cpu_count(),
        "kernel": platform.release(),
        "preemption": preempt,
        "governor": governor,
        "isolated": isolated,
        "steal": steal_share(),
        "load": os.getloadavg()[0],
    }


def preemption(version: str) -> str:
    """The kernel's preemption model: rt, full, voluntary, none, or dynamic (unreadable)."""
    if "PREEMPT_RT" in version:
        return "rt"
    if "PREEMPT_DYNAMIC" in version:
        try:  # "none voluntary (full)": the chosen one in brackets
            text = Path("/sys/kernel/debug/sched/preempt").read_text()
            m = re.search(r"\((\w+)\)", text)
            return m.group(1) if m else "dynamic"
        except OSError:
            return "dynamic"
    return "full" if re.search(r"\bPREEMPT\b", version) else "none"


def cpu_times() -> list[int] | None:
    """The machine's CPU time counters (/proc/stat's first line, in ticks; None if unknown)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
        values = [int(x) for x in fields]
    except (OSError, ValueError, IndexError):
        return None
    return values if len(values) >= 8 else None


def steal_between(a: list[int] | None, b: list[int] | None) -> float | None:
    """The share of CPU time the hypervisor took between two `cpu_times()` readings."""
    if a is None or b is None:
        return None
    total = sum(b) - sum(a)
    return round((b[7] - a[7]) / total, 4) if total > 0 else 0.0


def steal_share(window: float = 0.5) -> float | None:
    """The share of CPU time the hypervisor took over `window` seconds (None if unknown)."""
    a = cpu_times()
    time.sleep(window)
    return steal_between(a, cpu_times())


def verdict(floors: Sequence[Floor], info: dict[str, Any], fifo: bool) -> tuple[bool, list[str]]:
    """Whether the floor leaves a step room (every measure under 0.1 % over budget), and what
    to change where it does not."""
    bad = [f for f in floors if (f.stats()["over_budget"] or 0) > 0.001]
    advice = []
    if bad:
        if not fifo:
            advice.append("run at real-time priority: [realtime] enabled = true (or `--rt`)")
        if info.get("preemption") == "none":
            advice.append("the kernel has no preemption (PREEMPT_NONE): a PREEMPT_RT kernel")
        if not info.get("isolated") and (info.get("cpus") or 1) > 1:
            advice.append(
                "isolate a core for the step path (isolcpus= / systemd CPUAffinity=) and "
                "give it to the rig with [realtime.cpus]"
            )
        if info.get("governor") not in (None, "performance"):
            advice.append(f"CPU governor {info['governor']}: set 'performance'")
        if (info.get("steal") or 0) > 0.01:
            advice.append(
                f"the hypervisor steals {100 * info['steal']:.1f} % of the CPU: a dedicated "
                "machine or pinned vCPUs (do not pin the rig to one vCPU while it steals)"
            )
        advice.append("or a slower step: [rig] step")
    return not bad, advice
