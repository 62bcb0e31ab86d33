"""The station's ctl verbs (`station/<name>/ctl`), one reply map each, never an exception:

    arm | safe [why] | reset | status         the lifecycle (hilmesh.stations.daemon.core)
    inject | clear | faults                   fault insertion (hilmesh.stations.daemon.faults)
    set {name, value} | get [name]            the station's own tunables (.tunables)

A request the station refuses answers `ok: false` with the reason, in one line.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hilmesh.mesh.codec import CodecError, decode_obj
from hilmesh.stations.daemon import tunables

if TYPE_CHECKING:
    from hilmesh.stations.daemon.core import StationCore

OPS = ("arm", "safe", "reset", "status", "inject", "clear", "faults", "set", "get")
MAX_WHY = 120


def answer(core: StationCore, payload: object) -> dict[str, Any]:
    """The reply to one ctl query payload `{"op": ...}`; `safe` takes an optional `why` (e.g.
    "end of run"), reported in the standby event."""
    try:
        body = decode_obj(payload)
    except CodecError as exc:
        return core.reply(False, f"bad ctl payload: {exc}")
    op = body.get("op")
    if op == "arm":
        return core.arm()
    if op == "safe":
        return _safe(core, body.get("why"))
    if op == "reset":
        return core.reset()
    if op == "status":
        reply = core.reply(True)
        reply["counters"] = dict(core.counters)
        return reply
    if op in ("inject", "clear", "faults"):
        return {**core.reply(True), **core.faults.answer(op, body, core.now())}
    if op in ("set", "get"):
        try:
            return {**core.reply(True), **tunables.answer(core, op, body)}
        except tunables.TuneError as exc:
            return core.reply(False, str(exc))
    if op is None:
        return core.reply(False, f"no op given (ops: {', '.join(OPS)})")
    return core.reply(False, f"unknown op {op!r:.40} (ops: {', '.join(OPS)})")


def _safe(core: StationCore, why: Any) -> dict[str, Any]:
    if why is None:
        return core.safe()
    if type(why) is not str or not why.strip():
        reply = core.safe()  # a safe request is honoured whatever else it carries
        reply["error"] = f"why must be a non-empty string, got {type(why).__name__}"
        return reply
    return core.safe(why[:MAX_WHY])
