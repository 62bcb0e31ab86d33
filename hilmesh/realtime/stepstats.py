"""What each step of a run cost, as Simulink Real-Time's TET monitor counts it.

Per step: the task execution time (TET, from the step's start to its last answer, or to the
moment it gave up) and the lateness (how far past its deadline the answer came, 0 when in time).
A step is *late* when any bound binding's answer missed its deadline; per binding, consecutive
misses are counted too, so a rig can fall a binding back after `max_overruns` of them (after a
start-up grace). The late steps inside the grace are counted apart (`late_in_grace`): a lab reads
"0 late after the grace" off the summary, whatever the first steps cost. The first steps of a
real-time run prime the path (the sim host waits for their answers and starts the clock at the
last one's), so their time is kept apart too (`priming_ms`). The values go out in blocks on
`stats/simhost` (recorded with everything else) and sum up into the run's summary under the
same names `ctl status` and `log info` use.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterable
from typing import Any

BLOCK = 200
"""Steps per block on the stats channel."""


def _pct(values: list[int], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return round(s[min(len(s) - 1, int(len(s) * q))] / 1e3, 1)  # ns -> us


class StepStats:
    """Counters and per-step arrays of one run; `step` is called once per step, allocation free
    on the step path apart from the arrays' amortised growth."""

    def __init__(
        self,
        bindings: Iterable[str],
        realtime: bool,
        max_overruns: int | None = None,
        grace_steps: int = 0,
    ) -> None:
        self.realtime = realtime
        self.max_overruns = max_overruns
        self.grace_steps = grace_steps
        self.steps = 0
        self.late = 0
        self.late_max_ns = 0
        self.tet_ns = array("q")
        self.late_ns = array("q")
        self.k0 = -1
        self.sent = 0  # steps already put out in blocks
        self.per_binding = {name: 0 for name in bindings}  # late answers
        self.consecutive = dict.fromkeys(self.per_binding, 0)
        self.gc_runs = 0
        self.gc_ns = 0
        self.late_in_grace = 0
        self.priming_ns = 0

    def step(self, k: int, tet_ns: int, late_ns: int, missed: Iterable[str]) -> list[str]:
        """Step k took `tet_ns` and came `late_ns` past its deadline; `missed` are the bindings
        whose answer was not in by then; the step is late if any answer missed or its work
        ended past the deadline. Returns the bindings whose overruns just reached
        `max_overruns` (after the grace)."""
        if self.k0 < 0:
            self.k0 = k
        self.steps += 1
        self.tet_ns.append(tet_ns)
        self.late_ns.append(late_ns)
        tripped: list[str] = []
        any_missed = False
        consecutive, limit = self.consecutive, self.max_overruns
        for name in missed:
            any_missed = True
            self.per_binding[name] += 1
            n = consecutive[name] = consecutive[name] + 1
            if limit is not None and n == limit and self.steps > self.grace_steps:
                tripped.append(name)
        if any_missed or late_ns > 0:
            self.late += 1
            if self.steps <= self.grace_steps:
                self.late_in_grace += 1
            if late_ns > self.late_max_ns:
                self.late_max_ns = late_ns
            for name in consecutive:
                if name not in missed:
                    consecutive[name] = 0
        elif limit is not None:
            for name in consecutive:
                consecutive[name] = 0
        return tripped

    def answered_late(self, late_ns: int) -> None:
        """An answer of an earlier, already missed step came in `late_ns` after its deadline."""
        if late_ns > self.late_max_ns:
            self.late_max_ns = late_ns

    def block(self, final: bool = False) -> dict[str, Any] | None:
        """The next block of per-step values for the stats channel, when one is full (or the
        rest, at the end); None when there is nothing to send."""
        n = len(self.tet_ns) - self.sent
        if n <= 0 or (n < BLOCK and not final):
            return None
        lo, hi = self.sent, self.sent + (n if final else BLOCK)
        self.sent = hi
        return {
            "k0": self.k0 + lo,
            "tet_us": [round(v / 1e3, 1) for v in self.tet_ns[lo:hi]],
            "late_us": [round(v / 1e3, 1) for v in self.late_ns[lo:hi]],
            **self.counters(),
        }

    def counters(self) -> dict[str, Any]:
        """The run's counters so far, under the names every report uses."""
        return {
            "steps": self.steps,
            "late": self.late,
            "late_max_ms": round(self.late_max_ns / 1e6, 3),
            "late_by_binding": dict(self.per_binding),
            "gc_runs": self.gc_runs,
            "grace_steps": self.grace_steps,
            "late_in_grace": self.late_in_grace,
        }

    def summary(self) -> dict[str, Any]:
        tet = list(self.tet_ns)
        return {
            **self.counters(),
            "late_share": round(self.late / self.steps, 6) if self.steps else 0.0,
            "tet_p50_us": _pct(tet, 0.5),
            "tet_p99_us": _pct(tet, 0.99),
            "tet_max_us": round(max(tet) / 1e3, 1) if tet else None,
            "gc_ms": round(self.gc_ns / 1e6, 3),
            "priming_ms": round(self.priming_ns / 1e6, 3),
        }
