"""The coordinator's runs and its watchdog: what happens between the steps, not on them.

A run begins with the sim host's liveliness token (the bindings start over, the stations of
the bindings that start on line are armed) and ends when it goes (bindings back to the model,
stations safe with the reason, the last shadow state recorded). The watchdog thread looks at
pending steps for staleness when no step comes (the step path looks on every step), puts each
binding's shadow state ten times a second, and does the slow work the Zenoh callbacks hand it
(arming, automatic returns, reporting latched faults to a recorder that is back). A mixin of
CoordinatorNode, for the same state as the step path.
"""

from __future__ import annotations

import contextlib
import threading
import time
from enum import Enum
from typing import TYPE_CHECKING, Any

import zenoh

from hilmesh.coordinator.binding import Binding, Result
from hilmesh.coordinator.states import State
from hilmesh.mesh.codec import CodecError, Message, encode
from hilmesh.mesh.events import EventStream
from hilmesh.mesh.vocab import FaultKind, Source

WATCH_S = 0.01
"""How often the watchdog thread looks at pending steps (s). Every step also looks, under the
lock it already holds, so a frozen station is seen at the next step; the thread covers the
silence when no step comes, without taking the lock every few milliseconds."""
STATE_S = 0.1
"""How often each binding's shadow state goes out on `sim/<binding>/state` (s)."""


class Todo(Enum):
    """Work a Zenoh callback hands to the watchdog thread (it may block: queries, waits)."""

    RETURN = "return"  # a station back: bring its binding back to the hardware (auto_return)
    ARM = "arm"  # a run begins: arm the stations
    RUN_END = "run_end"  # the sim host's token went: the run is over
    LATCHED = "latched"  # a recorder (back) on the mesh: say the latched faults again


class RunWatch:
    """A run's start and end, and the watchdog (see the module's docstring)."""

    bindings: dict[str, Binding]
    events: EventStream
    _lock: threading.Lock
    _stop: threading.Event | None
    _todo: list[tuple[Todo, str]]
    _run_active: bool
    _timeouts: dict[str, float]
    _state_pubs: dict[str, Any]
    _state_k: dict[str, int]

    if TYPE_CHECKING:  # given by CoordinatorNode and its other mixin

        def _publish(self, b: Binding, result: Result) -> None: ...

        def _arm_for_run(self, wait: float, names: Any = None) -> None: ...

        def _auto_return(self, b: Binding) -> None: ...

        def _station_ctl_async(self, station: str, req: dict[str, Any]) -> None: ...

        def _watch_comm(self, now: float) -> list[tuple[Binding, float]]: ...

        def _ask(self, asks: list[tuple[Binding, float]]) -> None: ...

    def run(self, stop: threading.Event) -> None:
        """Until stopped: staleness of pending steps, and the slow work callbacks hand over."""
        self._stop = stop
        next_state = time.monotonic()
        while not stop.wait(WATCH_S):
            now = time.monotonic()
            states: list[tuple[Any, bytes]] = []
            with self._lock:
                self._check_stale(now)
                asks = self._watch_comm(now)
                todo, self._todo = self._todo, []
                if now >= next_state:
                    next_state = now + STATE_S
                    states = self._states()
            self._put_states(states)
            self._ask(asks)
            for what, name in todo:
                if what is Todo.RETURN:
                    self._auto_return(self.bindings[name])
                elif what is Todo.ARM:
                    self._arm_for_run(5.0)
                elif what is Todo.RUN_END:
                    self._on_run(False)
                elif what is Todo.LATCHED:
                    self._report_latched()

    def _states(self) -> list[tuple[Any, bytes]]:
        """The shadow state of every binding that stepped since its last state put."""
        out = []
        for name, pub in self._state_pubs.items():
            b = self.bindings[name]
            if b.last_k < 0 or self._state_k.get(name) == b.last_k:
                continue
            self._state_k[name] = b.last_k
            state = b.model.observe(b.shadow)
            try:
                payload = encode(Message(b.last_k, b.last_t, state, Source.MODEL))
            except CodecError:  # a non-finite state: the shadow's own envelope check reports it
                continue
            out.append((pub, payload))
        return out

    @staticmethod
    def _put_states(states: list[tuple[Any, bytes]]) -> None:
        """Put what `_states` gave, off the bindings' lock (a put may wait on a busy link)."""
        for pub, payload in states:
            with contextlib.suppress(zenoh.ZError):
                pub.put(payload)

    def _check_stale(self, now: float) -> None:
        for b in self.bindings.values():
            if not b.pending:
                continue
            limit = self._timeouts[b.name]
            if b.counters.measurements < 3:
                limit = max(limit, 1.0)  # the first commands also pay the station's warm-up
            for p in b.pending.values():
                if now - p.sent > limit:
                    break
            else:
                continue  # the common case, on every step: nothing overdue
            if b.expired(now, limit):
                why = f"stale: no measurement for {limit * 1000:.0f} ms"
                self._publish(b, b.trip(why, b.last_t, FaultKind.COMMUNICATION))

    def _on_run(self, started: bool) -> None:
        """A sim host run starts (stations armed, bindings join at the first step) or ends
        (bindings back to the model, stations safe with the reason, so no timeout fires)."""
        if started:
            with self._lock:
                self._begin_run()
            self._arm_for_run(5.0)
            return
        with self._lock:
            if not self._run_active:
                return
            self._run_active = False
            states = self._states()  # the state at the run's last step, before k starts over
            for b in self.bindings.values():
                was = b.state
                self._publish(b, b.end_run(b.last_t))
                if b.hardware is not None and was in (State.ONLINE, State.PRECONDITIONING):
                    self._station_ctl_async(b.hardware.station, {"op": "safe", "why": "end of run"})
            self.events.emit(
                "run_end", bindings={n: b.state.value for n, b in self.bindings.items()}
            )
        self._put_states(states)

    def _begin_run(self) -> None:
        """The sim host's token appeared. Its token and its first steps travel apart, so the
        steps may come first: a binding with steps in flight is already in this run and keeps
        its k; any other may start the run at any k (a missed end of run leaves none behind)."""
        for b in self.bindings.values():
            if not b.pending:
                b.new_run()
        self._run_active = True
        self.events.emit("run_start")

    def _report_latched(self) -> None:
        with self._lock:
            for b in self.bindings.values():
                if b.state is State.FAULT:
                    self.events.emit(
                        "fault_latched",
                        binding=b.name,
                        reason=b.fault,
                        fault_kind=b.fault_kind,
                        k=b.last_k,
                    )
