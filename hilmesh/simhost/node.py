"""The simulation host node: steps the vehicle model and trades component signals with the mesh.

Each step k the host puts every bound component's prototype-domain inputs on `sim/<c>/in` and
takes its outputs from the coordinator. Distributed, the outputs come back on `sim/<c>/out`;
composed with the coordinator in one process, the host calls the coordinator's bindings directly
and the outputs come back through a sink, without the network (the keys are still published,
so a recording is the same either way). In lockstep the host waits for step k's outputs before
step k+1; in real time it is paced by the wall clock and a step whose answer missed its
deadline is counted.

The host never waits on a coordinator that is gone: it watches `alive/coordinator` and, while
that token is missing (or the mesh does not answer), answers every step from its own local
model, counts the outage and reports it as an event with its gap, again once a recorder is back.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from hilmesh import steptrace
from hilmesh.components import registry
from hilmesh.coordinator.binding import Output, output_envelope
from hilmesh.errors import HilmeshError
from hilmesh.mesh import presence
from hilmesh.mesh.codec import CodecError, Message, decode, encode, encode_obj, make_event
from hilmesh.mesh.keys import InvalidKey, Keys, parse_key
from hilmesh.node import Node, NodeError
from hilmesh.rig import Rig
from hilmesh.simhost.host import RunStats, sized_by_bindings
from hilmesh.vehicle.cycles import load_cycle
from hilmesh.vehicle.powertrain import VehicleSim
from hilmesh.vehicle.presets import load_vehicle

NAME = "simhost"
PROGRESS_S = 0.5
SPIN_S = 0.002
"""Composed: how long a step waits for its answer awake before it naps (s)."""
NAP_S = 0.0002
"""Composed: a nap between looks at the measurements once the spin is over (s)."""
SOURCES = frozenset({"hardware", "model", "predicted"})
GONE = ("", None)
"""Put on the outputs queue when the coordinator's token disappears."""

Trace = list[tuple[int, dict[str, dict[str, float]]]]


class SimHostNode(Node):
    """One vehicle on one cycle; the bound components answer through the coordinator."""

    kind = NAME
    ends_run = True

    def __init__(
        self,
        rig: Rig,
        steps: int | None = None,
        wait: float = 30.0,
        trace: Trace | None = None,
        progress: Callable[[int, int], None] | None = None,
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
        # A local copy of each bound component's prototype model: the first step's feedback, and
        # the last resort when the coordinator or the mesh is gone, so the run goes on.
        self.feedback: dict[str, dict[str, float]] = {}
        self.local: dict[str, tuple[Any, Any]] = {}
        for kind, name in self.bound.items():
            cfg = rig.bindings[name]
            model = registry.model(registry.rating(cfg.prototype, kind))
            state = model.initial(**dict(cfg.initial))
            zero = {s: 0.0 for s in model.spec.inputs}
            self.feedback[kind] = dict(model.step(state, zero, 0.0)[1])
            self.local[kind] = (model, state)
        # The prototype's physical envelope of each output: what comes back from the mesh
        # outside it (a hostile or broken publisher) never reaches the vehicle.
        self.windows: dict[str, dict[str, tuple[float, float]]] = {}
        for kind, name in self.bound.items():
            proto = registry.rating(rig.bindings[name].prototype, kind)
            self.windows[kind] = output_envelope(proto, registry.spec(kind).outputs)
        self.stats = RunStats()
        self.answers: dict[str, dict[str, int]] = {
            name: {"hardware": 0, "model": 0, "local": 0, "refused": 0}
            for name in self.bound.values()
        }
        self.outages: list[dict[str, Any]] = []
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._coordinator: Any = None
        self._coord_alive = threading.Event()
        self._pubs: dict[str, Any] = {}
        self._event_pub: Any = None
        self._result: dict[str, Any] = {}
        self.stopped_by_signal = False  # the run was cut short by a stop, not by a failure

    # -- activation -----------------------------------------------------------------------------
    def on_activate(self, session: zenoh.Session) -> None:
        presence.claim(session, self.keys, NAME, "a sim host")
        d, k = self.decls, self.keys
        self._pubs = {kind: d.publisher(k.sim_in(name)) for kind, name in self.bound.items()}
        self._event_pub = d.publisher(k.event(NAME))
        local = [p for p in self.peers.values() if p.kind == "coordinator"]
        if local:
            self._coordinator = local[0]
            self._coordinator.attach_host(self._sink)
        else:
            d.subscriber(k.sim_out_all(), self._q.put)
        d.liveliness_subscriber(k.alive_all(), self._on_alive, history=True)

    def ready_line(self) -> str:
        rig = self.rig
        via = "in process" if self._coordinator is not None else "over the mesh"
        return (
            f"hilmesh simhost: ready (rig {rig.name}, vehicle {rig.vehicle}, cycle {rig.cycle}, "
            f"{self.n_steps} steps of {rig.step * 1000:g} ms, coordinator {via})"
        )

    def _sink(self, name: str, out: Output) -> None:
        self._q.put((name, out))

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
                self._q.put(GONE)  # wakes a step waiting for outputs that will not come
        elif name == "recorder" and put and self.outages:
            for past in list(self.outages):  # a recorder back on the mesh: the gaps it missed
                self._event("outage", None, **past)

    def _event(self, kind: str, k: int | None = None, **detail: Any) -> None:
        with contextlib.suppress(CodecError, zenoh.ZError):
            self._event_pub.put(encode_obj(make_event(kind, NAME, k=k, **detail)))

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
        self.decls.token(self.keys.alive(NAME))  # a run begins (the coordinator re-arms)
        if self._coordinator is not None:
            self._coordinator.host_run(True)
        try:
            self._result = self._steps(stop)
        finally:
            if self._coordinator is not None:
                self._coordinator.host_run(False)

    def _steps(self, stop: threading.Event) -> dict[str, Any]:
        pubs, by_name = self._pubs, {name: kind for kind, name in self.bound.items()}
        names = {kind: name for kind, name in self.bound.items()}
        outputs = {kind: registry.spec(kind).outputs for kind in self.bound}
        lockstep = self.rig.sync == "lockstep"
        dt, n, first = self.rig.step, self.n_steps, self.first
        stats, local, feedback, answers = self.stats, self.local, self.feedback, self.answers
        coordinator, alive, q = self._coordinator, self._coord_alive, self._q
        # Lockstep waits this long for a step's outputs before it answers from the local model;
        # once on the local model it waits only one step, until the mesh answers again.
        patience = max(1.0, 10 * dt)
        degraded_at: int | None = None
        t_start = time.monotonic()
        degraded_t = t_start
        last_progress = t_start
        received = dict.fromkeys(self.bound, -1)
        # Composed, in lockstep: wait for a step's answer on the CPU, not asleep (a sleeping
        # thread's wake-up costs more than the round trip), when a core is left for every
        # station process; otherwise, and in real time, yield the CPU while waiting.
        station_processes = sum(
            1
            for nodes in self.rig.layout().values()
            if "simhost" not in nodes and any(n.startswith("station:") for n in nodes)
        )
        spin = lockstep and (os.cpu_count() or 1) > station_processes
        trace = steptrace.TRACE
        if trace is not None:
            at_start, at_sent, at_answered = (
                trace.point(f"simhost.{p}") for p in ("start", "sent", "answered")
            )
        for k in range(first, first + n):
            if stop.is_set():
                self.stopped_by_signal = True
                break
            if trace is not None:
                trace.mark(k, at_start)
            t = k * dt
            if self.trace is not None:
                self.trace.append((k, {c: dict(v) for c, v in feedback.items()}))
            demands = self.vsim.demands(k, feedback)
            local_out: dict[str, dict[str, float]] = {}
            for kind, (model, state) in local.items():
                state, local_out[kind] = model.step(state, demands[kind], dt)
                local[kind] = (model, state)
            sent = time.monotonic()
            if trace is not None:
                trace.mark(k, at_sent)
            up = alive.is_set()
            refused = []
            if coordinator is not None and up:
                # Composed: every binding's command goes out first (all stations at once), then
                # the inputs are published for the recorder while the stations work.
                why = coordinator.host_step(k, t, {names[c]: demands[c] for c in pubs})
                for kind in pubs:
                    if why[names[kind]] is not None:
                        # Refused (outside the prototype's envelope): never answered by the
                        # mesh, so the local model answers at once rather than after a wait.
                        refused.append(kind)
                        answers[names[kind]]["refused"] += 1
                        answers[names[kind]]["local"] += 1
                        feedback[kind] = local_out[kind]
            for kind, pub in pubs.items():
                pub.put(encode(Message(k, t, demands[kind], NAME)))
            if not up:
                # No coordinator: do not wait for it; in lockstep keep the wall-clock pace of
                # the step, so that it can come back (a router restart) before the run is over.
                deadline = sent + dt if lockstep else sent
            elif lockstep:
                # The first step also pays every daemon's warm-up (and the on-line sequence).
                wait = patience if k > first else 5 * patience
                deadline = sent + (dt if degraded_at is not None else wait)
            else:
                deadline = t_start + (k - first + 1) * dt
            waiting = set(pubs).difference(refused)
            while waiting:
                if coordinator is not None:
                    # Composed: take the measurements ourselves, awake for the first SPIN_S
                    # of the wait (a sleeping thread's wake-up costs more than the round
                    # trip), then in short naps.
                    coordinator.pump()
                    try:
                        item = q.get_nowait()
                    except queue.Empty:
                        now = time.monotonic()
                        if now >= deadline:
                            break
                        if now - sent <= SPIN_S:
                            if not spin:
                                time.sleep(0)  # awake, but the CPU goes to whoever waits
                            continue
                        try:
                            item = q.get(timeout=min(NAP_S, deadline - now))
                        except queue.Empty:
                            continue
                else:
                    left = deadline - time.monotonic()
                    try:
                        item = q.get(timeout=left) if left > 0 else q.get_nowait()
                    except queue.Empty:
                        break
                if item is GONE:
                    up = False
                    break
                if type(item) is tuple:
                    name, out = item
                    got, mk, signals, src = by_name.get(name), out.k, out.signals, out.source
                else:
                    try:
                        got = by_name.get(parse_key(item.key_expr).name)
                        if got is None:
                            continue
                        msg = decode(item.payload.to_bytes(), outputs[got], outputs[got])
                    except (InvalidKey, CodecError):
                        stats.malformed += 1
                        continue
                    mk, signals, src = msg.k, msg.signals, msg.source
                if got is None or mk <= received[got] or mk > k:
                    continue
                if src not in SOURCES or _outside(signals, self.windows[got]):
                    stats.malformed += 1
                    continue
                received[got] = mk
                feedback[got] = signals
                if mk == k:
                    waiting.discard(got)
                    answers[names[got]][
                        "hardware" if src in ("hardware", "predicted") else "model"
                    ] += 1
            if not waiting:
                stats.round_trips.append(time.monotonic() - sent)
                if trace is not None:
                    trace.mark(k, at_answered)
                if degraded_at is not None:
                    gap: dict[str, Any] = {
                        "from_k": degraded_at,
                        "to_k": k - 1,
                        "gap_steps": k - degraded_at,
                        "gap_s": round(time.monotonic() - degraded_t, 3),
                    }
                    self.outages.append(gap)
                    self._event("mesh_back", k=k, **gap)
                    degraded_at = None
            elif lockstep or not up:
                for kind in waiting:
                    feedback[kind] = local_out[kind]
                    answers[names[kind]]["local"] += 1
                stats.local_steps += 1
                if degraded_at is None:
                    degraded_at, degraded_t = k, time.monotonic()
                    stats.outages += 1
                    why = (
                        "the coordinator is gone" if not up else f"no outputs within {patience:g} s"
                    )
                    self.log(
                        f"hilmesh simhost: step {k}: {why}; answering from the local model "
                        "until the mesh is back"
                    )
                    self._event("mesh_lost", k=k, missing=sorted(waiting), why=why)
            else:
                stats.deadline_misses += 1
            if not lockstep:
                pause = deadline - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
            stats.steps = k - first + 1
            now = time.monotonic()
            if now - last_progress >= PROGRESS_S:
                last_progress = now
                self._event("progress", k=k - first, n=n)
                if self.progress is not None:
                    self.progress(k - first + 1, n)
        stats.wall = time.monotonic() - t_start
        if degraded_at is not None:  # the run ended inside an outage
            last = first + stats.steps - 1
            self.outages.append(
                {
                    "from_k": degraded_at,
                    "to_k": last,
                    "gap_steps": last - degraded_at + 1,
                    "gap_s": round(time.monotonic() - degraded_t, 3),
                    "open": True,
                }
            )
        for past in self.outages:  # again at the end: a recorder cut off by the outage hears it
            self._event("outage", None, **past)
        summary = self.run_summary()
        self._event("done", k=stats.steps, n=n, **summary)
        if self.progress is not None:
            self.progress(stats.steps, n)
        return summary

    def run_summary(self) -> dict[str, Any]:
        summary = self.stats.summary()
        summary["bindings"] = {name: dict(c) for name, c in self.answers.items()}
        summary["gaps"] = list(self.outages)
        # The sim host's own model answered: the mesh or the coordinator was gone for a while.
        summary["fell_back"] = any(c["local"] for c in self.answers.values())
        return summary

    def summary(self) -> dict[str, Any]:
        return self._result or self.run_summary()

    @property
    def completed(self) -> bool:
        return self.stats.steps == self.n_steps


def _outside(signals: dict[str, float], windows: dict[str, tuple[float, float]]) -> bool:
    for name, (lo, hi) in windows.items():
        v = signals.get(name)
        if v is not None and not lo <= v <= hi:
            return True
    return False
