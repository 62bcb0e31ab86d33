"""The coordinator node: the bindings in the data path between the sim host and the stations.

The step path runs where the data arrives, under one lock, so the bindings are touched by one
thread at a time and lockstep runs are deterministic: `step` takes a step's inputs (from the
Zenoh callback of `sim/<b>/in`, or called by the in-process step link of a composed rig), the
callback of `station/<s>/meas` takes the measurements, and every output goes to `sim/<b>/out`
and to the output listener, if one is set (the in-process step link: the critical path is a
call, not a publication, and every key is still published for the recorder). A run begins and
ends with the sim host's liveliness token, wherever the sim host runs. The node's `run` is the
watchdog: staleness, timeouts, runs starting and ending, automatic returns.

Faults come from five places: the station's liveliness token (killed process), staleness of its
measurements (frozen process or link), its own fault events (driver errors, envelope, link
down), garbage or out-of-envelope measurements, and a diverged shadow model; each latches,
falls back to the model bumplessly and commands the station safe.

The common step makes no object of its own: each binding leaves its command's values and its
answer in place (`Binding.take_input`, `take_measurement`), packed here by precomputed layouts
(`codec.Layout`, the bytes `encode` makes); a station's measurement is read by the layout learnt
from its first one. A Result (faults, the on-line sequence, compensation) goes to `published`.

Beside this module: `stationlink` (its queries to stations), `runs` (runs and the watchdog),
`groups` (one batch a step to a process of several stations), `heard` (events and liveliness),
`published` (a Result's command, outputs and events), `report` (status and summary).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from hilmesh.components import registry
from hilmesh.coordinator import report
from hilmesh.coordinator.binding import Binding, Did, Result
from hilmesh.coordinator.groups import StationGroups
from hilmesh.coordinator.heard import MeshHeard
from hilmesh.coordinator.links import LinkStats
from hilmesh.coordinator.published import Publishing
from hilmesh.coordinator.runs import RunWatch, Todo
from hilmesh.coordinator.states import State
from hilmesh.coordinator.stationlink import StationQueries
from hilmesh.mesh import presence
from hilmesh.mesh.codec import (
    CodecError,
    Layout,
    encode_obj,
    unpack_step,
)
from hilmesh.mesh.events import CONGESTION, EventStream
from hilmesh.mesh.keys import InvalidKey, Keys, parse_key
from hilmesh.mesh.node import Node
from hilmesh.mesh.vocab import Source
from hilmesh.realtime import steptrace
from hilmesh.rig import Rig, SyncMode
from hilmesh.similitude.envelope import output_envelope, rating_windows

NAME = "coordinator"
_REFUSED, _COMMAND, _MODEL, _HARDWARE, _SLOW = (
    Did.REFUSED,
    Did.COMMAND,
    Did.MODEL,
    Did.HARDWARE,
    Did.SLOW,
)
LOCKSTEP_STALE_S = 0.5
"""The least silence taken for a frozen station in lockstep (s)."""
MAX_LAID_OUT = 64
"""A station's measurement of at most this many signals is read by its layout, once learnt."""

Listener = Callable[[str, int, float, dict[str, float], str], None]
"""Told every output: (binding, k, t, signals, source)."""


class CoordinatorNode(Publishing, RunWatch, StationQueries, StationGroups, MeshHeard, Node):
    """Owns the bindings of one rig and moves every step's signals between the two domains."""

    kind = NAME

    def __init__(self, rig: Rig, wait: float = 20.0) -> None:
        super().__init__(NAME)
        self.rig = rig
        self.wait = wait
        self.keys = Keys(rig.name)
        self._lock = threading.Lock()
        self.bindings: dict[str, Binding] = {}
        self.by_station: dict[str, Binding] = {}
        self.links: dict[str, LinkStats] = {}
        self.malformed = 0
        self._pubs: dict[str, tuple[Any, Any, Any]] = {}  # binding -> (out, model, cmd|None)
        self._layouts: dict[str, tuple[Layout, Layout, Layout]] = {}  # (cmd, model, hardware)
        self._meas_layouts: dict[str, Layout] = {}  # station -> its measurement's, once seen
        self._in_layouts: dict[str, Layout] = {}  # binding -> its inputs', once seen
        self._session: zenoh.Session | None = None
        self._timeouts: dict[str, float] = {}  # binding -> staleness limit (s)
        self._listener: Listener | None = None
        self._todo: list[tuple[Todo, str]] = []  # (what, binding) for the watchdog thread
        self._run_active = False
        self._stop: threading.Event | None = None
        self.events = EventStream(NAME)
        self.host: dict[str, Any] = {}  # the sim host's late-step counts, from its events
        self._state_pubs: dict[str, Any] = {}
        self._state_k: dict[str, int] = {}  # the step of each binding's last state put
        self._trace = trace = steptrace.tracer()
        self._mark = trace.mark  # bound once: the step path calls it at every point
        self._points = {  # binding -> (cmd, meas, out)
            name: tuple(trace.point(f"coordinator.{name}.{p}") for p in ("cmd", "meas", "out"))
            for name in rig.bindings
        }
        self._batches: dict[str, dict[str, bytes]] = {}  # this step's commands to groups
        for cfg in rig.bindings.values():
            spec = registry.spec(cfg.component)
            prototype = registry.rating(cfg.prototype, cfg.component)
            inputs = {n: w for n, w in rating_windows(prototype.limits).items() if n in spec.inputs}
            inputs.update({n: w for n, w in cfg.limits.items() if n in spec.inputs})
            outputs = output_envelope(prototype, spec.outputs)
            b = Binding(
                cfg,
                spec,
                prototype,
                registry.model(prototype),
                rig.step,
                rig.time_scaling,
                input_windows=inputs,
                output_windows=outputs,
            )
            self.bindings[cfg.name] = b
            self._layouts[cfg.name] = (  # the step path's messages, packed by precomputed layouts
                Layout(spec.inputs, NAME),
                Layout(spec.outputs, Source.MODEL),
                Layout(spec.outputs, Source.HARDWARE),
            )
            if cfg.station:
                self.by_station[cfg.station] = b
                st = rig.stations[cfg.station]
                # A frozen station shows only as silence: N missed steps of wall time. In
                # lockstep a step has no wall-clock deadline, so a busy machine's pause is not
                # taken for a frozen station: at least LOCKSTEP_STALE_S.
                floor = LOCKSTEP_STALE_S if rig.sync == SyncMode.LOCKSTEP else 0.02
                self._timeouts[cfg.name] = max(floor, st.miss_limit * rig.step)
        self._init_groups(set(self.by_station))

    # -- activation -----------------------------------------------------------------------------
    def on_activate(self, session: zenoh.Session) -> None:
        self._session = session
        presence.claim(session, self.keys, NAME, "the coordinator")
        d, k = self.decls, self.keys
        # Events wait for a congested link rather than being dropped after 1 ms: they have
        # their own thread, so the wait costs the step path nothing.
        self.events.start(d.publisher(k.event(NAME), congestion_control=CONGESTION).put)
        for name, b in self.bindings.items():
            cmd = d.publisher(k.cmd(b.config.station)) if b.config.station else None
            self._pubs[name] = (d.publisher(k.sim_out(name)), d.publisher(k.sim_model(name)), cmd)
            if b.spec.names("state"):  # engine and motor maps hold none
                self._state_pubs[name] = d.publisher(k.sim_state(name))
        on = self._guarded
        if self._listener is None:  # an in-process step link hands the inputs over itself
            d.subscriber(k.sim_in_all(), on("in", self._on_input))
        d.subscriber(k.meas_all(), on("meas", self._on_meas))
        self._declare_groups(d, on)
        d.subscriber(k.events(), on("event", self._on_event))
        d.liveliness_subscriber(k.alive_all(), on("alive", self._on_alive), history=True)
        d.queryable(k.ctl(), self._on_ctl)
        self._attach_stations(self.wait)
        self._arm_for_run(self.wait)
        d.token(k.alive(NAME))  # in the data path: the sim host waits for this

    def ready_line(self) -> str:
        modes = ", ".join(f"{n}={b.state.value}" for n, b in self.bindings.items())
        return f"hilmesh coordinator: ready (rig {self.rig.name}, {self.rig.sync}, {modes})"

    def _guarded(self, where: str, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        """A Zenoh callback that runs `handler` under the bindings' lock; it never raises.

        The step path runs in the callback itself rather than behind a queue: every hand-off
        between threads costs a wake-up and a GIL transfer.
        """
        lock = self._lock

        def callback(item: Any) -> None:
            with lock:
                try:
                    handler(item)
                except Exception as exc:  # a bad sample must never stop the data path
                    self.malformed += 1
                    self.events.limited("error", where=where, error=f"{type(exc).__name__}: {exc}")

        return callback

    # -- the step path --------------------------------------------------------------------------
    def listen(self, listener: Listener) -> None:
        """Every output also goes to `listener` (called under the lock, from the thread that
        produced it), before it is published; set before activation, and the inputs are then
        handed to `step` rather than taken from `sim/<b>/in`."""
        self._listener = listener

    def step(self, k: int, t: float, inputs: Mapping[str, dict[str, float]]) -> dict[str, str]:
        """Step k of the bindings named in `inputs`: every command goes out first, so the stations
        work in parallel, then the reference and immediate outputs are published. Returns the
        bindings whose input was refused, with why."""
        now = time.monotonic()
        bindings, pubs, layouts = self.bindings, self._pubs, self._layouts
        with self._lock:
            batches = self._batches
            for name, signals in inputs.items():
                b = bindings[name]
                did = b.take_input(k, t, signals, now)
                if did == _COMMAND:
                    self._command(b, k, batches)
                elif did == _SLOW:
                    self._command_of(b, k, b.result, batches)  # type: ignore[arg-type]
            if batches:
                self._send_batches(batches)
                batches.clear()
            refused: dict[str, str] = {}
            for name in inputs:
                b = bindings[name]
                did = b.did
                if _COMMAND <= did <= _MODEL:  # the reference, and the model's answer
                    model, pub = layouts[name][1], pubs[name]
                    pub[1].put(model.pack_map(k, t, b.model_out))
                    if did == _MODEL:
                        self._answer(b, pub[0], model)
                elif (why := self._after_input(b, k, t)) is not None:
                    refused[name] = why
            self._check_stale(now)
            return refused

    def _after_input(self, b: Binding, k: int, t: float) -> str | None:
        """Step k's reference and immediate answer (after every command of the step is out);
        why its input was refused, or None."""
        did = b.did
        if did == _REFUSED:
            self.events.limited("refused", binding=b.name, k=k, reason=b.refused)
            return b.refused
        pubs, (_, model, _) = self._pubs[b.name], self._layouts[b.name]
        if did == _SLOW:
            r: Result = b.result  # type: ignore[assignment]
            if r.refused is not None:
                self.events.limited("refused", binding=b.name, k=k, reason=r.refused)
            if r.model_out is not None:
                pubs[1].put(model.pack_map(k, t, r.model_out))
            self._publish(b, r)
            return r.refused
        pubs[1].put(model.pack_map(k, t, b.model_out))
        if did == _MODEL:
            self._answer(b, pubs[0], model)
        return None

    def _on_input(self, smp: Any) -> None:
        try:
            name = parse_key(smp.key_expr).name
        except InvalidKey:
            return
        b = self.bindings.get(name)
        if b is None:
            return
        payload = smp.payload.to_bytes()
        layout = self._in_layouts.get(name)  # as for a measurement: learnt from a good one
        got = layout.unpack(payload) if layout is not None else None
        if layout is not None and got is not None:
            self._step_input(b, got[0], got[1], dict(zip(layout.names, got[2:], strict=False)))
            return
        try:
            body = unpack_step(payload, b.spec.inputs, b.spec.inputs)
        except CodecError as exc:
            b.counters.malformed += 1
            self.events.limited("malformed", binding=name, key=str(smp.key_expr), error=str(exc))
            return
        if layout is None:
            self._in_layouts[name] = Layout(tuple(body["s"]), body.get("src", ""))
        self._step_input(b, body["k"], body["t"], body["s"])

    def _step_input(self, b: Binding, k: int, t: float, inputs: dict[str, float]) -> None:
        """One binding's input from the mesh (under the lock): as `step`, for one binding."""
        did = b.take_input(k, t, inputs, time.monotonic())
        # The command first: the station's round trip is the critical path, the rest overlaps it.
        if did == _COMMAND:
            self._command(b, k)
        elif did == _SLOW:
            self._command_of(b, k, b.result)  # type: ignore[arg-type]
        self._after_input(b, k, t)
        self._check_stale(time.monotonic())

    def _command(
        self, b: Binding, k: int, batches: dict[str, dict[str, bytes]] | None = None
    ) -> None:
        """The binding's command (`cmd_values` at `t_hw`) on its station's key, or into
        `batches` when its station takes it with the rest of its process's stations (sent
        once every binding is done)."""
        cmd_pub = self._pubs[b.name][2]
        if cmd_pub is None:
            return
        payload = self._layouts[b.name][0].pack(k, b.t_hw, b.cmd_values)
        self._mark(k, self._points[b.name][0])
        if batches is None or not self._group_of:
            cmd_pub.put(payload)
        else:
            self._send(b, cmd_pub, payload, batches)

    def _on_meas(self, smp: Any) -> None:
        arrived = self._trace.now()
        try:
            station = parse_key(smp.key_expr).name
        except InvalidKey:
            return
        self._meas(station, smp.payload.to_bytes(), smp.timestamp, arrived)

    def _meas(self, station: str, payload: bytes, stamp: Any, arrived: int) -> None:
        """One station's measurement (alone on its key, or a part of its group's batch)."""
        b = self.by_station.get(station)
        if b is None:
            return
        link = self.links.get(station)
        if link is not None and stamp is not None:
            link.add(time.time() - stamp.get_time().timestamp())
        layout = self._meas_layouts.get(station)
        got = layout.unpack(payload) if layout is not None else None
        if layout is not None and got is not None:  # the station's layout, read by struct
            k, meas = got[0], dict(zip(layout.names, got[2:], strict=False))
        else:
            try:
                body = unpack_step(payload)
            except CodecError as exc:
                b.counters.malformed += 1
                if b.pending:
                    self._publish(b, b.trip(f"garbage measurement ({exc})", b.last_t))
                return
            k, meas = body["k"], body["s"]
            if layout is None and len(meas) <= MAX_LAID_OUT:  # learnt once, from a good one
                self._meas_layouts[station] = Layout(tuple(meas), body.get("src", ""))
        self._mark(k, self._points[b.name][1], arrived)
        did = b.take_measurement(k, meas)
        if did == _HARDWARE:
            out, pub, lay = b.out, self._pubs[b.name][0], self._layouts[b.name][2]
            self._mark(b.out_k, self._points[b.name][2])
            if self._listener is not None:  # the sim host goes on while the output is put
                self._listener(b.name, b.out_k, b.out_t, out, lay.source)
            pub.put(lay.pack_map(b.out_k, b.out_t, out))
        elif did == _SLOW:
            self._publish(b, b.result)  # type: ignore[arg-type]

    def _answer(self, b: Binding, pub: Any, layout: Layout) -> None:
        """The step path's answer (`out` of step `out_k`) to the vehicle: network and sink."""
        k, t, out = b.out_k, b.out_t, b.out
        self._mark(k, self._points[b.name][2])
        listener = self._listener
        if listener is not None:
            listener(b.name, k, t, out, layout.source)  # the sim host goes on meanwhile
        pub.put(layout.pack_map(k, t, out))

    # -- control (hilmesh.coordinator.control holds the verbs) ----------------------------------
    def _on_ctl(self, query: Any) -> None:
        from hilmesh.coordinator.control import answer

        try:
            reply = answer(self, query.payload.to_bytes() if query.payload is not None else b"")
        except Exception as exc:  # a control request must never take the node down
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        try:
            query.reply(query.key_expr, encode_obj(reply))
        except zenoh.ZError:
            pass
        finally:
            query.drop()

    def status(self) -> dict[str, Any]:
        return report.node_status(self)

    def summary(self) -> dict[str, Any]:
        return report.node_summary(self)

    # -- deactivation ---------------------------------------------------------------------------
    def on_close(self) -> list[str]:
        """Send the events still queued (the last ones of the run), then stop their thread."""
        self.events.close()
        return []

    def on_deactivate(self) -> None:
        """End a run still open (its last state and `run_end` recorded, stations safe), then
        answer every pending step from the model; stations in use go safe."""
        self._on_run(False)
        with self._lock:
            for b in self.bindings.values():
                was = b.state
                self._publish(b, b.to_model(b.last_t))
                if b.hardware is not None and was in (State.ONLINE, State.PRECONDITIONING):
                    self._station_ctl_async(
                        b.hardware.station, {"op": "safe", "why": "coordinator stopped"}
                    )
