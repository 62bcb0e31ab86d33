"""The coordinator's control verbs (`coordinator/ctl`), one function each (the live tunables'
`set` and `get`: hilmesh.coordinator.tunables; `inject` and `clear`, and `set` and `get` of a
station's own tunables, go on to the station).

Every verb either completes or answers `ok: false` with the reason; none leaves a binding in a
state it cannot leave. Switching to the hardware is always the on-line sequence (arm, one step
at rest, align, join), so it works after any time on the model; switching to the model puts the
station in its safe state with the reason, so no command timeout fires behind the operator.

A verb answers with the binding as it is when the verb is done. The on-line sequence ends a step
later than the verb, so that reply says `joining` (and `run`: whether a run is stepping at all);
`status` with a `binding` answers the same map for one binding, for asking again until the
sequence is over (what `hilmesh ctl` does).
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from typing import TYPE_CHECKING, Any

from hilmesh.coordinator import tunables
from hilmesh.coordinator.states import State
from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, decode_obj
from hilmesh.mesh.vocab import Source

if TYPE_CHECKING:
    from hilmesh.coordinator.binding import Binding
    from hilmesh.coordinator.node import CoordinatorNode


class Verb(StrEnum):
    """The coordinator's control verbs: a request's `op` (a member equals its word)."""

    STATUS = "status"
    SWITCH = "switch"
    ONLINE = "online"
    OFFLINE = "offline"
    ARM = "arm"
    RESET = "reset"
    STOP = "stop"
    MARK = "mark"
    INJECT = "inject"
    CLEAR = "clear"
    SET = "set"
    GET = "get"


VERBS: tuple[str, ...] = tuple(Verb)
SWITCH_TO = (Source.HARDWARE, Source.MODEL)
"""Where `switch` may send a binding."""
MARK_CHARS = 200
"""The longest marker text taken."""
ARM_WAIT_S = 2.0


class ControlError(HilmeshError):
    """A verb that cannot be carried out; the message says why."""


def answer(node: CoordinatorNode, payload: bytes) -> dict[str, Any]:
    """The reply to one control request (never raises for bad requests)."""
    try:
        req = decode_obj(payload) if payload else None
        if not isinstance(req, dict):
            raise ControlError(f"a request is a map with an op (ops: {', '.join(VERBS)})")
        op = req.get("op")
        if op is None:
            raise ControlError(f"no op given (ops: {', '.join(VERBS)})")
        verb = _VERBS.get(op) if isinstance(op, str) else None
        if verb is None:
            raise ControlError(f"unknown op {op!r:.40} (ops: {', '.join(VERBS)})")
        return verb(node, req)
    except (CodecError, HilmeshError) as exc:
        return {"ok": False, "error": str(exc)}


def _binding(node: CoordinatorNode, req: dict[str, Any]) -> Binding:
    name = req.get("binding")
    b = node.bindings.get(name) if isinstance(name, str) else None
    if b is None:
        known = ", ".join(node.bindings) or "none"
        if name is None:
            raise ControlError(f"op {req.get('op')!r} needs a binding (bindings: {known})")
        raise ControlError(f"unknown binding {name!r:.40} (bindings: {known})")
    return b


def _reply(node: CoordinatorNode, b: Binding, **extra: Any) -> dict[str, Any]:
    """One binding as it is now (call under the node's lock)."""
    joining = b.want_online or b.state is State.PRECONDITIONING
    return {
        "ok": True,
        "binding": b.name,
        **b.status(),
        "joining": joining,
        "run": bool(node._run_active),
        **extra,
    }


def status(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    """Every binding, links and counters; with `binding`, that binding's map only."""
    b = _binding(node, req) if req.get("binding") is not None else None
    with node._lock:
        return _reply(node, b) if b is not None else {"ok": True, **node.status()}


def stop(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    if node._stop is not None:
        node._stop.set()
    return {"ok": True, "stopping": True}


def switch(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    to = req.get("to")
    if to not in SWITCH_TO:
        raise ControlError("switch needs to = 'hardware' or 'model'")
    if to == Source.HARDWARE:
        return online(node, req)
    return offline(node, req, why="operator switch")


def online(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    """Arm the station; the binding joins at the next step through the on-line sequence (or,
    with `rest: false`, directly)."""
    b = _binding(node, req)
    if b.hardware is None:
        raise ControlError(f"binding {b.name!r} has no station")
    with node._lock:
        if b.state is State.FAULT:
            raise ControlError(f"binding {b.name!r} has a latched fault ({b.fault}); reset first")
        if b.state in (State.ONLINE, State.PRECONDITIONING):
            return _reply(node, b, note="already on the hardware")
    if req.get("rest", True) is False:
        # Join at once, no rest step: the shadow keeps its state, the mixer absorbs the offset.
        assert b.hardware is not None
        key = node.keys.station_ctl(b.hardware.station)
        reply = node._query(key, {"op": "arm"}, _deadline())
        if not reply or not reply.get("ok"):
            why = (reply or {}).get("error") or "no answer"
            raise ControlError(f"station {b.hardware.station!r} did not arm: {why}")
        with node._lock:
            b.switch(Source.HARDWARE, b.last_t)
            node.events.emit(
                "transfer", binding=b.name, to=Source.HARDWARE, reason="operator", k=b.last_k
            )
            return _reply(node, b, note="on the hardware from the next step, without a rest step")
    why = node._arm_and_join(b, _deadline())
    if why is not None:
        raise ControlError(why)
    with node._lock:
        return _reply(node, b, note="joins the hardware at the next step")


def offline(
    node: CoordinatorNode, req: dict[str, Any], why: str = "operator offline"
) -> dict[str, Any]:
    """Back to the model bumplessly; the station goes to its safe state."""
    b = _binding(node, req)
    with node._lock:
        was = b.state
        node._publish(b, b.to_model(b.last_t))
        if was in (State.ONLINE, State.PRECONDITIONING):
            node.events.emit(
                "transfer",
                binding=b.name,
                to=Source.MODEL,
                reason=why,
                k=b.last_k,
                offset=dict(b.transfer.offset) if b.transfer else {},
            )
        if b.hardware is not None:
            node._station_ctl_async(b.hardware.station, {"op": "safe", "why": why})
        return _reply(node, b)


def arm(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    b = _binding(node, req)
    if b.hardware is None:
        raise ControlError(f"binding {b.name!r} has no station")
    reply = node._query(node.keys.station_ctl(b.hardware.station), {"op": "arm"}, _deadline())
    if not reply or not reply.get("ok"):
        why = (reply or {}).get("error") or "no answer"
        raise ControlError(f"station {b.hardware.station!r} did not arm: {why}")
    with node._lock:
        return _reply(node, b)


def reset(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    """Clear a latched fault at the station and on the binding (which stays on the model)."""
    b = _binding(node, req)
    with node._lock:
        if b.state is not State.FAULT:
            return _reply(node, b, note="no latched fault")
    if b.hardware is not None:
        reply = node._query(node.keys.station_ctl(b.hardware.station), {"op": "reset"}, _deadline())
        if not reply or not reply.get("ok"):
            why = (reply or {}).get("error") or "no answer"
            raise ControlError(f"station {b.hardware.station!r} did not reset: {why}")
    with node._lock:
        b.reset()
        node.events.emit("reset", binding=b.name)
        return _reply(node, b)


def mark(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    """A `marker` event with the operator's text at the latest step, recorded like every event:
    "this moment" on the timeline of the run, for the view and for a scenario's checks."""
    text = req.get("text")
    if not isinstance(text, str) or not text.strip():
        raise ControlError("mark needs a text (a non-empty string)")
    if len(text) > MARK_CHARS:
        raise ControlError(f"a marker text has at most {MARK_CHARS} characters, got {len(text)}")
    with node._lock:
        steps = [b.last_k for b in node.bindings.values() if isinstance(b.last_k, int)]
    k = max(steps) if steps else None
    node.events.emit("marker", text=text, k=k)
    return {"ok": True, "marker": text, "k": k}


def station_fault(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    """`inject` {station, fault, params, for} or `clear` {station, fault?}: passed on to the
    station, which inserts the fault between its driver and the mesh (or in its emulator) and
    puts the event; the station's faults after it."""
    station = req.get("station")
    if not isinstance(station, str) or station not in node.rig.stations:
        known = ", ".join(node.rig.stations) or "none"
        raise ControlError(f"{req['op']} needs a station of the rig (stations: {known})")
    body: dict[str, Any] = {k: req[k] for k in ("op", "fault", "params", "for") if k in req}
    reply = node._query(node.keys.station_ctl(station), body, _deadline())
    if not reply:
        raise ControlError(f"station {station!r} did not answer")
    if not reply.get("ok"):
        raise ControlError(f"station {station}: {reply.get('error') or 'refused'}")
    return {"ok": True, "station": station, "faults": reply.get("faults", [])}


def set_tunable(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    """`set` {name, value}: a binding's tunable here, a station's passed on to the station."""
    target = tunables.station_target(node, req.get("name"))
    if target is None:
        return tunables.set_value(node, req)
    station, name = target
    reply = _ask_station(node, station, {"op": "set", "name": name, "value": req.get("value")})
    return {k: reply[k] for k in ("ok", "name", "old", "new", "unit") if k in reply}


def get_tunables(node: CoordinatorNode, req: dict[str, Any]) -> dict[str, Any]:
    """`get` [name]: the binding's tunables, and each declaring station's, asked of it."""
    target = tunables.station_target(node, req.get("name"))
    if target is not None:
        reply = _ask_station(node, target[0], {"op": "get", "name": target[1]})
        return {"ok": True, "tunables": reply.get("tunables", {})}
    out = tunables.get_values(node, req)
    if req.get("name") is None:
        for station, cfg in node.rig.stations.items():
            if cfg.tunable:
                reply = _ask_station(node, station, {"op": "get"})
                out["tunables"].update(reply.get("tunables", {}))
    return out


def _ask_station(node: CoordinatorNode, station: str, body: dict[str, Any]) -> dict[str, Any]:
    reply = node._query(node.keys.station_ctl(station), body, _deadline())
    if not reply:
        raise ControlError(f"station {station!r} did not answer")
    if not reply.get("ok"):
        raise ControlError(str(reply.get("error") or f"station {station}: refused"))
    return reply


def _deadline() -> float:
    import time

    return time.monotonic() + ARM_WAIT_S


_VERBS: dict[str, Callable[[CoordinatorNode, dict[str, Any]], dict[str, Any]]] = {
    Verb.STATUS: status,
    Verb.SWITCH: switch,
    Verb.ONLINE: online,
    Verb.OFFLINE: offline,
    Verb.ARM: arm,
    Verb.RESET: reset,
    Verb.STOP: stop,
    Verb.MARK: mark,
    Verb.INJECT: station_fault,
    Verb.CLEAR: station_fault,
    Verb.SET: set_tunable,
    Verb.GET: get_tunables,
}
