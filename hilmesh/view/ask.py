"""Queries a viewer makes on a session it already has: coordinator ctl, station info."""

from __future__ import annotations

import contextlib
from typing import Any

import zenoh

from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, decode_obj, encode_obj


class NoAnswer(HilmeshError):
    """Nobody answered a query in time, or the answer could not be read."""


def ask(session: zenoh.Session, key: str, req: dict[str, Any], timeout: float) -> dict[str, Any]:
    """The first reply to `req` on `key` as a map; NoAnswer when none comes within `timeout`."""
    try:
        replies = session.get(key, payload=encode_obj(req), timeout=timeout)
    except zenoh.ZError as exc:
        raise NoAnswer(f"query on {key} failed: {exc}") from None
    for reply in replies:
        if reply.ok is None:
            err = reply.err.payload.to_string() if reply.err is not None else "error reply"
            raise NoAnswer(f"{key}: {err}")
        try:
            return decode_obj(reply.ok.payload.to_bytes())
        except CodecError as exc:
            raise NoAnswer(f"unreadable reply on {key}: {exc}") from None
    raise NoAnswer(f"no answer on {key} within {timeout:g} s")


def ask_many(
    session: zenoh.Session, requests: dict[str, tuple[str, dict[str, Any]]], timeout: float
) -> dict[str, dict[str, Any] | None]:
    """Several queries at once (name -> (key, req)); each answer or None, in about `timeout`."""
    pending: dict[str, Any] = {}
    for name, (key, req) in requests.items():
        try:
            pending[name] = session.get(key, payload=encode_obj(req), timeout=timeout)
        except zenoh.ZError:
            pending[name] = None
    out: dict[str, dict[str, Any] | None] = {}
    for name, replies in pending.items():
        out[name] = None
        if replies is None:
            continue
        for reply in replies:
            if reply.ok is not None and out[name] is None:
                with contextlib.suppress(CodecError):
                    out[name] = decode_obj(reply.ok.payload.to_bytes())
    return out


def rigs_seen(session: zenoh.Session, timeout: float = 1.0) -> dict[str, list[str]]:
    """The rigs whose daemons are up on this router, and their daemons (from liveliness)."""
    out: dict[str, list[str]] = {}
    try:
        replies = session.liveliness().get("hil/*/alive/*", timeout=timeout)
    except zenoh.ZError:
        return out
    for reply in replies:
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")
        if len(parts) == 4:
            out.setdefault(parts[1], []).append(parts[3])
    return {rig: sorted(names) for rig, names in sorted(out.items())}


def elsewhere(rig: str, seen: dict[str, list[str]]) -> str:
    """One sentence for a rig nobody answers for: what this router carries instead."""
    others = [r for r in seen if r != rig]
    if rig in seen:
        return f"rig {rig}: up are {', '.join(seen[rig])}"
    if others:
        return f"nothing of rig {rig} is up on this router; it carries rig(s) {', '.join(others)}"
    return f"nothing of rig {rig} is up on this router (no daemon of any rig either)"
