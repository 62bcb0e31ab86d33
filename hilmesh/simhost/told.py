"""What a sim host's run says about itself: an outage of the mesh as it begins and ends, a
binding that overruns its deadlines, and the run's end with its summary. A mixin of
SimHostNode, for the same state as the step loop; every word goes out on its event stream.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from hilmesh.mesh.events import EventStream
from hilmesh.realtime.config import RealtimeConfig
from hilmesh.realtime.stepstats import StepStats
from hilmesh.rig import Rig
from hilmesh.simhost.host import Outages, RunStats


class RunTold:
    """The sim host's outages, overruns and end of run, told (see the module's docstring)."""

    rig: Rig
    first: int
    patience: float
    stats: RunStats
    step_stats: StepStats
    gaps: Outages
    outages: list[dict[str, Any]]
    answers: dict[str, dict[str, int]]
    realtime: RealtimeConfig
    events: EventStream
    progress: Callable[[int, int], None] | None
    _event: Callable[..., None]
    log: Callable[[str], None]

    def _outage_begins(self, k: int, now: float, waiting: set[str], up: bool) -> None:
        """Step k is answered by the local model: an outage of the mesh (or the coordinator)
        begins, said once, until the mesh answers again."""
        self.gaps.begin(k, now)
        self.stats.outages += 1
        why = "the coordinator is gone" if not up else f"no outputs within {self.patience:g} s"
        self.log(
            f"hilmesh simhost: step {k}: {why}; answering from the local model until the mesh "
            "is back"
        )
        self._event("mesh_lost", k=k, missing=sorted(waiting), why=why)

    def _outage_over(self, k: int, now: float) -> None:
        self._event("mesh_back", k=k, **self.gaps.end(k, now))

    def _end_run(self, n: int) -> dict[str, Any]:
        """The run's end: an outage still open is closed in the list, every outage said again
        (a recorder cut off by it hears it), the summary in the `done` event."""
        stats = self.stats
        self.gaps.close(self.first + stats.steps - 1, time.monotonic())
        for past in self.outages:
            self._event("outage", None, **past)
        summary = self.run_summary()
        self._event("done", k=stats.steps, n=n, **summary)
        self.events.sync()  # `done` on the wire before the run's end is told otherwise
        if self.progress is not None:
            self.progress(stats.steps, n)
        return summary

    def _overrun(self, k: int, binding: str) -> None:
        """`binding` missed `max_overruns` deadlines in a row: the coordinator falls it back."""
        st = self.step_stats
        limit = self.realtime.max_overruns
        self.log(
            f"hilmesh simhost: step {k}: binding {binding} missed {limit} deadlines in a row "
            f"({st.per_binding[binding]} in all, worst {st.late_max_ns / 1e6:.2f} ms late); "
            "falling back to its model"
        )
        self._event(
            "overrun",
            k=k,
            binding=binding,
            consecutive=limit,
            late=st.per_binding[binding],
            late_max_ms=round(st.late_max_ns / 1e6, 3),
        )

    def run_summary(self) -> dict[str, Any]:
        summary = self.step_stats.summary()
        summary.update(self.stats.summary())
        summary["sync"] = self.rig.sync
        summary["bindings"] = {name: dict(c) for name, c in self.answers.items()}
        for name, late in self.step_stats.per_binding.items():
            summary["bindings"][name]["late"] = late
        summary["gaps"] = list(self.outages)
        # The sim host's own model answered: the mesh or the coordinator was gone for a while.
        summary["fell_back"] = any(c["local"] for c in self.answers.values())
        return summary
