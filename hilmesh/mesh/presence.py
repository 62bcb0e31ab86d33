"""One owner per name on a rig: a node claims its liveliness key before it declares it.

Two coordinators (or two stations of one name) on one rig would each answer every step, and
the vehicle and the instrument would see every message twice. A node therefore asks the mesh
whether its `alive/<name>` token is already held before declaring its own; if it is, the node
puts an `intruder` event on `event/<name>` (so the running owner can report it) and refuses to
start with one line. Two nodes starting in the same instant can both pass; the liveliness
subscriber of the rig then shows two tokens' worth of changes, which is as far as a mesh
without consensus can see.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable
from typing import Any

import zenoh

from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, decode_obj, encode_obj, make_event
from hilmesh.mesh.keys import Keys

CLAIM_TIMEOUT_S = 1.0


class AlreadyRunning(HilmeshError):
    """Another node already holds this name on the rig."""


def me() -> dict[str, Any]:
    """Who this process is, for intruder reports."""
    return {"pid": os.getpid(), "host": socket.gethostname()}


def held(session: zenoh.Session, key: str, timeout: float = CLAIM_TIMEOUT_S) -> bool:
    """Whether a liveliness token is alive at `key` now."""
    try:
        replies = session.liveliness().get(key, timeout=timeout)
        return any(reply.ok is not None for reply in replies)
    except zenoh.ZError:
        return False


def claim(session: zenoh.Session, keys: Keys, name: str, what: str) -> None:
    """Refuse (AlreadyRunning) if `alive/<name>` is held; report ourselves as the intruder."""
    if not held(session, keys.alive(name)):
        return
    event = make_event("intruder", name, **me())
    with contextlib.suppress(zenoh.ZError):
        session.put(keys.event(name), encode_obj(event))
    raise AlreadyRunning(
        f"{what} of rig {keys.rig!r} is already running ({keys.alive(name)} is held): "
        "stop it first, or give this one another name"
    )


def intruder_watch(name: str, report: Callable[[dict[str, Any]], None]) -> Callable[[Any], None]:
    """A subscriber callback for `event/<name>` that reports foreign `intruder` events."""
    mine = me()

    def on_event(sample: Any) -> None:
        try:
            ev = decode_obj(sample.payload.to_bytes())
        except CodecError:
            return
        if ev.get("kind") != "intruder":
            return
        if ev.get("pid") == mine["pid"] and ev.get("host") == mine["host"]:
            return
        report(ev)

    return on_event
