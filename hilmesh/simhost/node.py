"""The simulation host node: steps the vehicle model and trades component signals with the mesh.

Each step k the host hands every bound component's prototype-domain inputs to its StepLink
(hilmesh.simhost.link: over the mesh, or in process with a coordinator of the same process),
then waits for the outputs by blocking on one queue until the step's deadline. In lockstep the
deadline is a patience; in real time it is the step's slot on an absolute clock, and a step
whose answer missed it is late: its task execution time (TET) and lateness are counted per step
(hilmesh.realtime.stepstats), sent in blocks on `stats/simhost`, and a binding whose answers miss
`[realtime] max_overruns` deadlines in a row is reported with an `overrun` event, on which the
coordinator falls it back to its model.

The first PRIMING_STEPS steps of a real-time run prime the path: each waits for its answers as
lockstep does (up to the patience) and the absolute clock starts at the last one's answer. They
carry every first-use cost of the path unpaced (the run's token still travelling through the
routers, the coordinator learning the step's layouts, the first shadow step, the on-line
sequence's rest step, the station's first command, the interpreter's first calls of every
function), so none of it makes a paced step late.

The host never waits on a coordinator that is gone: it watches `alive/coordinator` and, while
that token is missing (or the mesh does not answer), answers every step from its own local
model, counts the outage and reports it as an event with its gap, again once a recorder is back.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from hilmesh.components import registry
from hilmesh.errors import HilmeshError
from hilmesh.mesh import presence
from hilmesh.mesh.codec import CodecError, encode_obj
from hilmesh.mesh.events import CONGESTION, EventStream
from hilmesh.mesh.keys import InvalidKey, Keys, parse_key
from hilmesh.mesh.node import Node, NodeError
from hilmesh.mesh.vocab import Source
from hilmesh.realtime import steptrace
from hilmesh.realtime.config import RealtimeConfig
from hilmesh.realtime.pacing import collect_in_slack, wait_until
from hilmesh.realtime.stepstats import StepStats
from hilmesh.rig import Rig, SyncMode
from hilmesh.simhost.host import (
    Outages,
    RunStats,
    deadline,
    local_models,
    output_windows,
    sized_by_bindings,
)
from hilmesh.simhost.link import GONE, MALFORMED, Answers, MeshLink, StepLink
from hilmesh.simhost.told import RunTold
from hilmesh.similitude.envelope import outside
from hilmesh.vehicle.cycles import load_cycle
from hilmesh.vehicle.powertrain import VehicleSim
from hilmesh.vehicle.presets import load_vehicle

NAME = "simhost"
PROGRESS_S = 0.5
SOURCES = frozenset(Source)
ON_HARDWARE = frozenset({Source.HARDWARE, Source.PREDICTED})
"""Sources that count as a step on the hardware (a prediction stands for a late measurement)."""

PRIMING_STEPS = 8
"""The first steps of a real-time run, which wait for their answers before the clock starts: the
interpreter specialises a function's bytecode after about eight calls, so every function of the
step path, in every process, runs its warm code from the first paced step on."""
STEP_POINTS = ("start", "sent", "answered")
"""The points of a step the sim host marks in a step trace (`simhost.<point>`)."""
Trace = list[tuple[int, dict[str, dict[str, float]]]]


class SimHostNode(RunTold, Node):
    """One vehicle on one cycle; the bound components answer through the coordinator."""

    kind = NAME
    ends_run = True
    paces_steps = True

    def __init__(
        self,
        rig: Rig,
        steps: int | None = None,
        wait: float = 30.0,
        trace: Trace | None = None,
        progress: Callable[[int, int], None] | None = None,
        realtime: RealtimeConfig | None = None,
    ) -> None:
        super().__init__(NAME)
        self.rig = rig
        self.wait = wait
        self.trace = trace
        self.progress = progress
        self.keys = Keys(rig.name)
        self.bound: dict[str, str] = {}  # component kind -> binding name
        for b in rig.bindings.values():
            if b.component in self.bound:
                raise HilmeshError(f"{rig.path}: two bindings of kind {b.component!r}")
            self.bound[b.component] = b.name
        params = sized_by_bindings(load_vehicle(rig.vehicle), rig)
        self.vsim = VehicleSim(params, load_cycle(rig.cycle), rig.step, bound=tuple(self.bound))
        missing = [k for k in self.bound if k not in self.vsim.components]
        if missing:
            raise HilmeshError(
                f"{rig.path}: vehicle {rig.vehicle!r} has no {', '.join(missing)}"
                f" (it has {', '.join(self.vsim.components)})"
            )
        self.first = min(round(rig.start / rig.step), self.vsim.n_steps)  # rig.start: a segment
        n = self.vsim.n_steps - self.first
        if rig.duration is not None:
            n = min(n, round(rig.duration / rig.step))
        if steps is not None:
            n = min(n, steps)
        self.n_steps = n
        self.local, self.feedback = local_models(rig, self.bound)
        self.windows = output_windows(rig, self.bound)
        self.realtime = realtime if realtime is not None else rig.realtime
        self.stats = RunStats()
        self.step_stats = StepStats(
            self.bound.values(),
            realtime=rig.sync == SyncMode.REALTIME,
            max_overruns=self.realtime.max_overruns,
            grace_steps=round(self.realtime.grace_s / rig.step),
        )
        self.link: StepLink = MeshLink(
            {name: registry.spec(kind).outputs for kind, name in self.bound.items()}
        )
        self.answers: dict[str, dict[str, int]] = {
            name: {Source.HARDWARE: 0, Source.MODEL: 0, "local": 0, "refused": 0}
            for name in self.bound.values()
        }
        self.gaps = Outages()
        self.outages = self.gaps.past
        self._answers: Answers = queue.SimpleQueue()
        self._coord_alive = threading.Event()
        self.events = EventStream(NAME)  # off the pacer: its own thread puts them
        self._event = self.events.emit
        self._stats_pub: Any = None
        self._result: dict[str, Any] = {}
        self._by_name = {name: kind for kind, name in self.bound.items()}
        # Lockstep waits this long for a step's outputs before it answers from the local model;
        # once on the local model it waits only one step, until the mesh answers again.
        self.patience = max(1.0, 10 * rig.step)
        self._t_start = 0.0
        self.stopped_by_signal = False  # the run was cut short by a stop, not by a failure

    def use_link(self, link: StepLink) -> None:
        """Step through `link` instead of the mesh (before activation; see hilmesh.compose)."""
        self.link = link

    # -- activation -----------------------------------------------------------------------------
    def on_activate(self, session: zenoh.Session) -> None:
        presence.claim(session, self.keys, NAME, "a sim host")
        d, k = self.decls, self.keys
        self.link.open(d, k, self._answers)
        self.events.start(d.publisher(k.event(NAME), congestion_control=CONGESTION).put)
        self._stats_pub = d.publisher(k.stats(NAME))
        d.liveliness_subscriber(k.alive_all(), self._on_alive, history=True)

    def ready_line(self) -> str:
        rig = self.rig
        return (
            f"hilmesh simhost: ready (rig {rig.name}, vehicle {rig.vehicle}, cycle {rig.cycle}, "
            f"{self.n_steps} steps of {rig.step * 1000:g} ms, coordinator {self.link.via})"
        )

    def _on_alive(self, smp: Any) -> None:
        try:
            name = parse_key(smp.key_expr).name
        except InvalidKey:
            return
        put = smp.kind == zenoh.SampleKind.PUT
        if name == "coordinator":
            if put:
                self._coord_alive.set()
            else:
                self._coord_alive.clear()
                self._answers.put(GONE)  # wakes a step waiting for outputs that will not come
        elif name.startswith("recorder") and put and self.outages:
            for past in list(self.outages):  # a recorder back on the mesh: the gaps it missed
                self._event("outage", None, **past)

    def _put_stats(self, final: bool = False) -> None:
        block = self.step_stats.block(final)
        if block is not None:
            with contextlib.suppress(CodecError, zenoh.ZError):
                self._stats_pub.put(encode_obj(block))

    # -- the run --------------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.wait
        while not self._coord_alive.wait(0.05):
            if stop.is_set():
                return
            if time.monotonic() > deadline:
                raise NodeError(
                    f"no coordinator for rig {self.rig.name!r} within {self.wait:.0f} s: "
                    f"start `hilmesh coordinator --rig {self.rig.path}`"
                )
        token = self.decls.token(self.keys.alive(NAME))  # a run begins (the coordinator re-arms)
        try:
            self._result = self._steps(stop)
        finally:
            self.decls.drop(token)  # the run is over: the coordinator ends it at once

    def _steps(self, stop: threading.Event) -> dict[str, Any]:
        kinds, names = tuple(self.bound), self.bound
        lockstep = self.rig.sync == SyncMode.LOCKSTEP
        dt, n, first = self.rig.step, self.n_steps, self.first
        stats, feedback, link, alive = self.stats, self.feedback, self.link, self._coord_alive
        spin = self.realtime.spin_s if self.realtime.enabled else 0.0
        t_start = last_progress = self._t_start = time.monotonic()
        received = dict.fromkeys(kinds, -1)
        trace = steptrace.tracer()
        at_start, at_sent, at_answered = (trace.point(f"simhost.{p}") for p in STEP_POINTS)
        primes = PRIMING_STEPS
        for k in range(first, first + n):
            if stop.is_set():
                self.stopped_by_signal = True
                break
            started = time.monotonic()
            trace.mark(k, at_start)
            t = k * dt
            if self.trace is not None:
                self.trace.append((k, {c: dict(v) for c, v in feedback.items()}))
            demands = self.vsim.demands(k, feedback)
            sent = time.monotonic()
            trace.mark(k, at_sent)
            up = alive.is_set()
            waiting = set(kinds)
            inputs = {names[c]: demands[c] for c in kinds}
            refused = link.send(k, t, inputs, NAME) if up else link.publish(k, t, inputs, NAME)
            local_out = self._step_local(demands, refused, waiting)  # while the stations work
            priming = primes > 0 and not lockstep and up
            slot = t_start + (k - first + 1) * dt  # the step's deadline on the absolute clock
            deadline = self._deadline(k, sent, slot, up, lockstep, priming)
            if waiting and not self._collect(k, deadline, waiting, received, lockstep):
                up = False
            done = time.monotonic()
            if priming:  # the clock starts at the last priming step's answer: none is late
                t_start = self._t_start = done - (k - first + 1) * dt
                slot = done
                self.step_stats.priming_ns += round((done - started) * 1e9)
            primes = primes - 1 if priming and not waiting else 0  # from the start, all answered
            if not waiting:
                trace.mark(k, at_answered)
            self._settle(k, sent, done, waiting, local_out, up, lockstep)
            self._account(k, done - started, done - slot, waiting if up else (), lockstep, spin)
            stats.steps = k - first + 1
            if (now := time.monotonic()) - last_progress >= PROGRESS_S:
                last_progress = now
                self._event("progress", k=k - first, n=n, **self.step_stats.counters())
                if self.progress is not None:
                    self.progress(k - first + 1, n)
        stats.wall = time.monotonic() - t_start
        self._put_stats(final=True)
        return self._end_run(n)

    def _step_local(self, demands: Any, refused: Any, waiting: set[str]) -> dict[str, Any]:
        """The local models' step, which answers when the mesh does not; a binding refused
        (outside the prototype's envelope) never is by the mesh: its local model answers now."""
        local_out: dict[str, dict[str, float]] = {}
        for kind, (model, state) in self.local.items():
            state, local_out[kind] = model.step(state, demands[kind], self.rig.step)
            self.local[kind] = (model, state)
        for name in refused:
            kind = self._by_name[name]
            waiting.discard(kind)
            self.answers[name]["refused"] += 1
            self.answers[name]["local"] += 1
            self.feedback[kind] = local_out[kind]
        return local_out

    def _settle(
        self,
        k: int,
        sent: float,
        done: float,
        waiting: set[str],
        local: dict[str, dict[str, float]],
        up: bool,
        lockstep: bool,
    ) -> None:
        """Step k answered in full, or the kinds still `waiting` by the local models."""
        if not waiting:
            self.stats.round_trips.append(done - sent)
            if self.gaps.open is not None:
                self._outage_over(k, done)
        elif lockstep or not up:
            for kind in waiting:
                self.feedback[kind] = local[kind]
                self.answers[self.bound[kind]]["local"] += 1
            self.stats.local_steps += 1
            if self.gaps.open is None:
                self._outage_begins(k, done, waiting, up)

    def _account(
        self, k: int, tet: float, late: float, missed: Any, lockstep: bool, spin: float
    ) -> None:
        """Step k's task execution time and lateness (overruns said); in real time, the wait."""
        missing = () if lockstep else [self.bound[c] for c in missed]
        late_ns = 0 if lockstep else round(max(0.0, late) * 1e9)
        for name in self.step_stats.step(k, round(tet * 1e9), late_ns, missing):
            self._overrun(k, name)  # none in lockstep: nothing is late there
        self._put_stats()
        if not lockstep:
            slot = self._t_start + (k - self.first + 1) * self.rig.step
            collect_in_slack(slot, self.rig.step, self.step_stats)
            wait_until(slot, spin)

    def _deadline(
        self, k: int, sent: float, slot: float, up: bool, lockstep: bool, priming: bool = False
    ) -> float:
        """How long step k waits for its answers (`hilmesh.simhost.host.deadline`); the
        priming step waits the patience."""
        if priming:
            return sent + self.patience
        patience = self.patience if k > self.first else 5 * self.patience
        outage = self.gaps.open is not None
        recent = self.stats.round_trips[-50:] if outage else ()
        return deadline(sent, slot, self.rig.step, patience, up, lockstep, outage, recent)

    def _collect(
        self, k: int, deadline: float, waiting: set[str], received: dict[str, int], lockstep: bool
    ) -> bool:
        """Take answers off the queue until every kind in `waiting` has step k's (each taken
        is removed) or `deadline` passes; False when the coordinator is gone meanwhile. Only a
        known binding's newer step, from a known source and inside the prototype's envelope,
        becomes feedback."""
        get, by_name, windows = self._answers.get, self._by_name, self.windows
        feedback, answers, stats = self.feedback, self.answers, self.stats
        while waiting:
            left = deadline - time.monotonic()
            try:
                a = get(timeout=left) if left > 0 else get(block=False)
            except queue.Empty:
                return True
            if a is GONE:
                return False
            if a is MALFORMED:
                stats.malformed += 1
                continue
            got = by_name.get(a.binding)
            if got is None or a.k <= received[got] or a.k > k:
                continue
            if a.source not in SOURCES or outside(a.signals, windows[got]) is not None:
                stats.malformed += 1
                continue
            received[got] = a.k
            feedback[got] = a.signals
            if a.k == k:
                waiting.discard(got)
                answers[a.binding][
                    Source.HARDWARE if a.source in ON_HARDWARE else Source.MODEL
                ] += 1
            elif not lockstep:  # the answer of a step that already missed its deadline
                slot = self._t_start + (a.k - self.first + 1) * self.rig.step
                self.step_stats.answered_late(round((time.monotonic() - slot) * 1e9))
        return True

    def on_close(self) -> list[str]:
        self.events.close()  # the last events (outages, `done`) out before the publisher goes
        return []

    def summary(self) -> dict[str, Any]:
        return self._result or self.run_summary()

    @property
    def completed(self) -> bool:
        return self.stats.steps == self.n_steps
