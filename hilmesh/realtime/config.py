"""The `[realtime]` table of a rig: what a real-time run asks of the OS and how it treats overruns.

    [realtime]
    enabled = true          # ask for SCHED_FIFO (off by default; `hilmesh up --rt` / `--no-rt`)
    priority = 50           # of the step-path threads only (1..98)
    lock_memory = true      # mlockall: no page fault on the step path
    gc = "freeze"           # "freeze": collector off the step path, run in slack | "normal"
    timer_slack = "50 us"   # the kernel's timer slack for this process's sleeps
    spin = "200 us"         # wake this long before a deadline and wait it out yielding
    switch_interval = "5 ms"  # how long a thread may hold the GIL while another waits for it
    required = false        # true: refuse to start when the OS refuses any of this
    max_overruns = 50       # consecutive late answers of a binding before it falls back
    grace = "2 s"           # start-up time in which overruns are counted but not acted on
    [realtime.cpus]         # per process of the layout ([processes] names, or station-NAME)
    host = [1]

Pure: parsing only; `hilmesh.realtime.grant` does the syscalls.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from hilmesh.configfile.check import flag, only, quantity
from hilmesh.errors import ConfigError

KEYS = {
    "enabled",
    "priority",
    "lock_memory",
    "gc",
    "timer_slack",
    "spin",
    "required",
    "max_overruns",
    "grace",
    "cpus",
    "switch_interval",
}
GC_MODES = ("freeze", "normal")


@dataclass(frozen=True)
class RealtimeConfig:
    """What a rig asks for real time; `enabled` false leaves every process as the OS made it."""

    enabled: bool = False
    priority: int = 50
    lock_memory: bool = True
    gc: str = "freeze"
    timer_slack_s: float = 50e-6
    spin_s: float = 0.0
    switch_interval_s: float | None = None  # None: Python's own (5 ms)
    required: bool = False
    max_overruns: int | None = None
    grace_s: float = 2.0
    cpus: Mapping[str, tuple[int, ...]] = field(default_factory=dict)

    def with_enabled(self, enabled: bool | None) -> RealtimeConfig:
        """The same settings, switched on or off from the command line (None: as the rig says)."""
        return self if enabled is None else replace(self, enabled=enabled)


def realtime_entry(data: Mapping[str, Any], where: str) -> RealtimeConfig:
    """Read and check `[realtime]`; every problem is one line naming the entry."""
    only(data, KEYS, where, "realtime")
    at = "realtime"
    priority = data.get("priority", 50)
    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= 98:
        raise ConfigError(
            where, f"must be a whole number from 1 to 98, got {priority!r}", at + ".priority"
        )
    gc = data.get("gc", "freeze")
    if gc not in GC_MODES:
        raise ConfigError(where, f"must be 'freeze' or 'normal', got {gc!r}", at + ".gc")
    # to the nanosecond: "50 us" is 5e-05 s, not pint's 4.9999999999999996e-05
    slack = round(quantity(data.get("timer_slack", "50 us"), "s", where, at + ".timer_slack"), 9)
    spin = round(quantity(data.get("spin", "0 s"), "s", where, at + ".spin"), 9)
    grace = round(quantity(data.get("grace", "2 s"), "s", where, at + ".grace"), 9)
    switch = None
    if "switch_interval" in data:
        switch = round(quantity(data["switch_interval"], "s", where, at + ".switch_interval"), 9)
        if not 1e-5 <= switch <= 0.1:
            raise ConfigError(
                where, f"must be between 10 us and 0.1 s, got {switch:g} s", at + ".switch_interval"
            )
    bounds = (("timer_slack", slack, 0.01), ("spin", spin, 0.01), ("grace", grace, 3600.0))
    for name, value, top in bounds:
        if not 0 <= value <= top:
            raise ConfigError(
                where, f"must be between 0 and {top:g} s, got {value:g} s", f"{at}.{name}"
            )
    overruns = data.get("max_overruns")
    if overruns is not None and (
        isinstance(overruns, bool) or not isinstance(overruns, int) or overruns < 1
    ):
        raise ConfigError(
            where, f"must be a positive whole number, got {overruns!r}", at + ".max_overruns"
        )
    cpus_raw = data.get("cpus", {})
    if not isinstance(cpus_raw, Mapping):
        raise ConfigError(where, "must be a table of process = [cpu, ...]", at + ".cpus")
    cpus: dict[str, tuple[int, ...]] = {}
    for process, value in cpus_raw.items():
        if (
            not isinstance(value, list)
            or not value
            or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in value)
        ):
            raise ConfigError(
                where,
                f"must be a non-empty list of CPU numbers, got {value!r}",
                f"{at}.cpus.{process}",
            )
        cpus[process] = tuple(value)
    return RealtimeConfig(
        enabled=flag(data.get("enabled", False), where, at + ".enabled"),
        priority=priority,
        lock_memory=flag(data.get("lock_memory", True), where, at + ".lock_memory"),
        gc=gc,
        timer_slack_s=slack,
        spin_s=spin,
        switch_interval_s=switch,
        required=flag(data.get("required", False), where, at + ".required"),
        max_overruns=overruns,
        grace_s=grace,
        cpus=cpus,
    )
