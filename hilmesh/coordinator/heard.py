"""What the mesh tells the coordinator besides measurements: events and liveliness.

A mixin of CoordinatorNode, run under its lock from the Zenoh callbacks: a station's fault
event, the sim host's counts of late steps and its overrun reports, and the tokens that come and
go (the sim host's begins and ends a run; a station's loss trips its binding, its return may
bring the binding back to the hardware).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import zenoh

from hilmesh.coordinator.binding import Binding, Result
from hilmesh.coordinator.recovery import CommRecovery
from hilmesh.coordinator.runs import Todo
from hilmesh.coordinator.states import State
from hilmesh.mesh import presence
from hilmesh.mesh.codec import CodecError, decode_obj
from hilmesh.mesh.keys import InvalidKey, parse_key
from hilmesh.mesh.vocab import FaultKind

NAME = "coordinator"


class MeshHeard(CommRecovery):
    """The coordinator's handlers of events and liveliness (and, through CommRecovery, the
    asking of a station that stopped answering)."""

    bindings: dict[str, Binding]
    by_station: dict[str, Binding]
    events: Any
    host: dict[str, Any]
    _todo: list[tuple[Todo, str]]

    log: Callable[[str], None]

    if TYPE_CHECKING:  # given by CoordinatorNode and its other mixins

        def _publish(self, b: Binding, result: Result) -> None: ...

        def _begin_run(self) -> None: ...

    def _on_event(self, smp: Any) -> None:
        try:
            source = parse_key(smp.key_expr).name
            ev = decode_obj(smp.payload.to_bytes())
        except (InvalidKey, CodecError):
            return
        kind = ev.get("kind")
        if source == NAME:
            if kind == "intruder" and ev.get("pid") != presence.me()["pid"]:
                self.log(f"hilmesh coordinator: another coordinator tried to start: {ev}")
                self.events.emit("intruder_seen", pid=ev.get("pid"), host=ev.get("host"))
            return
        # A run ends when the sim host's token goes, not on its `done` event: an event is a
        # put anyone on the mesh can make, a token only its owner can withdraw.
        if source == "simhost":
            self._on_host_event(kind, ev)
            return
        b = self.by_station.get(source)
        if b is None or kind != "fault":
            return
        if b.in_use:
            why = ev.get("reason", ev.get("error", "unknown"))
            self._publish(b, b.trip(f"station fault: {why}", b.last_t))

    def _on_host_event(self, kind: Any, ev: dict[str, Any]) -> None:
        """The sim host's counts of late steps (for `ctl status`), and its report of a binding
        whose answers missed `[realtime] max_overruns` deadlines in a row: that binding falls
        back to its model, latched, with the counts as the reason."""
        if kind in ("progress", "done"):
            self.host = {
                k: ev[k] for k in ("steps", "late", "late_max_ms", "late_by_binding") if k in ev
            }
        elif kind == "overrun":
            b = self.bindings.get(ev.get("binding"))  # type: ignore[arg-type]
            if b is not None and b.in_use:
                why = (
                    f"overrun: {ev.get('consecutive')} deadlines missed in a row "
                    f"({ev.get('late')} late in all, worst {ev.get('late_max_ms')} ms)"
                )
                self._publish(b, b.trip(why, b.last_t, FaultKind.COMMUNICATION))

    def _on_alive(self, smp: Any) -> None:
        try:
            name = parse_key(smp.key_expr).name
        except InvalidKey:
            return
        put = smp.kind == zenoh.SampleKind.PUT
        if name == "simhost":
            if put:
                self._begin_run()  # at once, so the run's first step is not taken as old
                self._todo.append((Todo.ARM, ""))
            else:
                self._todo.append((Todo.RUN_END, ""))
            return
        if name.startswith("recorder") and put:  # recorder, or recorder-<site>
            self._todo.append((Todo.LATCHED, ""))  # a recorder (back) on the mesh hears the faults
            return
        b = self.by_station.get(name)
        if b is None:
            return
        if not put:
            self.events.emit("station_lost", station=name, binding=b.name)
            if b.in_use:
                why = "station lost (liveliness token gone)"
                self._publish(b, b.trip(why, b.last_t, FaultKind.COMMUNICATION))
        else:
            self.events.emit("station_seen", station=name, binding=b.name)
            # A communication fault comes back through the station's answers and the hold
            # (CommRecovery); a latched one with auto_return, now the station is back.
            latched = b.state is State.FAULT and b.fault_kind != FaultKind.COMMUNICATION
            if latched and b.config.auto_return and b.hardware is not None:
                self._todo.append((Todo.RETURN, b.name))
