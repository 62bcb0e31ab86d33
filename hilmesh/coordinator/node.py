"""The coordinator node: the bindings in the data path between the sim host and the stations.

The step path (`steppath`) runs where the data arrives, under one lock, so the bindings are
touched by one thread at a time and lockstep runs are deterministic. A run begins and ends with
the sim host's liveliness token, wherever the sim host runs. The node's `run` is the watchdog:
staleness, timeouts, runs starting and ending, automatic returns.

Faults come from five places: the station's liveliness token (killed process), staleness of its
measurements (frozen process or link), its own fault events (driver errors, envelope, link
down), garbage or out-of-envelope measurements, and a diverged shadow model; each latches,
falls back to the model bumplessly and commands the station safe.

Beside this module: `steppath` (inputs and measurements to commands and outputs), `stationlink`
(its queries to stations), `runs` (runs and the watchdog), `groups` (one batch a step to a
process of several stations), `heard` (events and liveliness), `published` (a Result's command,
outputs and events), `report` (status and summary).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from hilmesh.components import registry
from hilmesh.coordinator import report
from hilmesh.coordinator.binding import Binding
from hilmesh.coordinator.groups import StationGroups
from hilmesh.coordinator.heard import MeshHeard
from hilmesh.coordinator.links import LinkStats
from hilmesh.coordinator.published import Publishing
from hilmesh.coordinator.runs import RunWatch, Todo
from hilmesh.coordinator.states import State
from hilmesh.coordinator.stationlink import StationQueries
from hilmesh.coordinator.steppath import Listener, StepPath
from hilmesh.mesh import presence
from hilmesh.mesh.codec import (
    Layout,
    encode_obj,
)
from hilmesh.mesh.events import CONGESTION, EventStream
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.node import Node
from hilmesh.mesh.vocab import Source
from hilmesh.realtime import steptrace
from hilmesh.rig import Rig, SyncMode
from hilmesh.similitude.envelope import output_envelope, rating_windows

NAME = "coordinator"
LOCKSTEP_STALE_S = 0.5
"""The least silence taken for a frozen station in lockstep (s)."""


class CoordinatorNode(
    StepPath, Publishing, RunWatch, StationQueries, StationGroups, MeshHeard, Node
):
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
        self._mark = trace.mark  # bound once: the step path calls it at every point, if tracing
        self._tracing = trace is not steptrace.NULL
        self._stale_at = -math.inf  # no pending step can be overdue before this (`_stale`)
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
        self._lanes: dict[str, tuple[Any, ...]] = {}  # binding -> its lane (`_wire`)
        self._station_lanes: dict[str, tuple[Any, ...]] = {}  # station -> its binding's lane
        for name in self.bindings:
            self._wire(name, None, None, None)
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
            self._wire(name, d.publisher(k.sim_out(name)), d.publisher(k.sim_model(name)), cmd)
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
