"""A communication fault clears when its station answers again: the watchdog asks it.

A binding whose station stopped answering in time (staleness, overruns, its token gone) is on
the model with a *communication* fault. The station may be healthy: the whole host stalled (a
hypervisor's steal of 50-100 ms freezes every process at once), or a link dropped a burst.
Nothing flows to a faulted binding's station, so its silence cannot end by itself; the watchdog
asks the station's `info` every PROBE_S instead. Each answer within the binding's staleness
bound is a fresh one; once the station has answered every probe for the binding's
`return_hold`, the fault clears (a `fault_cleared` event) and, with `auto_return`, the binding
goes back to the hardware through the on-line sequence (rest, alignment, a bumpless join).
An answer that says the station latched a fault of its own turns the fault into a latched one,
which only a reset clears. A mixin of CoordinatorNode, run by its watchdog thread under the lock.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import zenoh

from hilmesh.coordinator.runs import Todo
from hilmesh.coordinator.states import State
from hilmesh.mesh.codec import CodecError, decode_obj, encode_obj
from hilmesh.mesh.vocab import FaultKind

if TYPE_CHECKING:
    from hilmesh.coordinator.binding import Binding
    from hilmesh.mesh.events import EventStream
    from hilmesh.mesh.keys import Keys

PROBE_S = 0.05
"""How often the station of a binding with a communication fault is asked (s)."""


@dataclass
class Probe:
    """The asking of one binding's station: the probe out (its time) and since when every
    probe was answered in time."""

    sent: float | None = None
    last: float = -1e9
    heard_since: float | None = None


class CommRecovery:
    """Ask the stations of bindings with a communication fault until they answer again."""

    bindings: dict[str, Binding]
    events: EventStream
    keys: Keys
    _session: zenoh.Session | None
    _timeouts: dict[str, float]
    _todo: list[tuple[Todo, str]]
    _run_active: bool
    _fault_event: Callable[[Binding], None]  # published's

    def _recovery(self) -> tuple[dict[str, Probe], list[tuple[str, float, float, Any]]]:
        """The probes out per binding, and the answers the Zenoh threads handed over
        (binding, probe's time, answer's time, info), made at first use."""
        mine = vars(self)
        return mine.setdefault("_probes", {}), mine.setdefault("_probe_answers", [])

    def _watch_comm(self, now: float) -> list[tuple[Binding, float]]:
        """One look (under the lock): take the answers in, then time out, clear or probe each
        communication fault. Returns the probes to send (off the lock: `_ask`)."""
        probes, answers = self._recovery()
        while answers:
            self._answered(*answers.pop(0))
        asks = []
        for name, b in self.bindings.items():
            communicating = b.state is State.FAULT and b.fault_kind == FaultKind.COMMUNICATION
            if not communicating or b.hardware is None:
                probes.pop(name, None)
                continue
            p = probes.setdefault(name, Probe())
            if p.sent is not None and now - p.sent > self._bound(name):
                p.sent, p.heard_since = None, None  # not answered in time: the hold starts over
            if p.heard_since is not None and now - p.heard_since >= b.config.return_hold:
                del probes[name]
                self._cleared(b, now - p.heard_since)
            elif p.sent is None and now - p.last >= PROBE_S:
                p.sent = p.last = now
                asks.append((b, now))
        return asks

    def _bound(self, name: str) -> float:
        """How soon a probe's answer must come: the binding's staleness bound."""
        return max(0.02, self._timeouts.get(name, 0.1))

    def _ask(self, asks: list[tuple[Binding, float]]) -> None:
        """Each station's `info`, asked without waiting (off the lock: a station composed in
        this process answers in the asking thread); answers come on Zenoh's threads."""
        session = self._session
        if session is None:
            return
        _, answers = self._recovery()
        for b, sent in asks:
            assert b.hardware is not None

            def on_reply(reply: Any, name: str = b.name, sent: float = sent) -> None:
                if reply.ok is None:
                    return
                try:
                    info = decode_obj(reply.ok.payload.to_bytes())
                except CodecError:
                    return
                answers.append((name, sent, time.monotonic(), info))  # taken at the next look

            with contextlib.suppress(zenoh.ZError):
                session.get(
                    self.keys.info(b.hardware.station),
                    on_reply,
                    payload=encode_obj({}),
                    timeout=max(0.1, self._bound(b.name)),
                )

    def _answered(self, name: str, sent: float, at: float, info: Any) -> None:
        """A probe's answer (under the lock): fresh if it is the probe out and came in time."""
        probes, _ = self._recovery()
        p, b = probes.get(name), self.bindings.get(name)
        if p is None or b is None or p.sent != sent or b.fault_kind != FaultKind.COMMUNICATION:
            return  # an answer to an earlier probe, or the fault is gone meanwhile
        p.sent = None
        if at - sent > self._bound(name):
            p.heard_since = None
            return
        if isinstance(info, dict) and info.get("state") == "fault":
            b.fault = f"station reports a latched fault: {info.get('fault')}"
            b.fault_kind = FaultKind.LATCHED
            del probes[name]
            self._fault_event(b)
            return
        if p.heard_since is None:
            p.heard_since = sent

    def _cleared(self, b: Binding, held: float) -> None:
        """The station answered for the whole hold: the fault clears; with `auto_return` (in
        a run) the binding goes back to the hardware, else it waits on the model (standby)."""
        self.events.emit(
            "fault_cleared",
            binding=b.name,
            station=b.config.station,
            fault_kind=FaultKind.COMMUNICATION,
            reason=b.fault,
            held_s=round(held, 3),
            k=b.last_k,
        )
        if b.config.auto_return and self._run_active:
            self._todo.append((Todo.RETURN, b.name))  # the station's reset, arm and rejoin
        else:
            b.reset()
