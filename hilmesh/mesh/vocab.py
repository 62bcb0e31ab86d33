"""The closed sets of words the mesh's messages carry, as enums whose members are their strings.

A member compares equal to its string and encodes as it (msgpack, JSON), so the wire format is
the words themselves; code names the member, so a misspelt word is a NameError, not a silent
miss.
"""

from __future__ import annotations

from enum import StrEnum


class Source(StrEnum):
    """Who answered a binding's step on `sim/<binding>/out` (the message's `src`)."""

    HARDWARE = "hardware"  # the station's measurement, rescaled to the prototype
    MODEL = "model"  # the binding's shadow model (off line, or falling back)
    PREDICTED = "predicted"  # the model carried forward over a late hardware answer


class FaultKind(StrEnum):
    """What a binding's fault is (a fault event's `fault_kind`): what clears it."""

    COMMUNICATION = "communication"  # the station did not answer in time: clears when it answers
    LATCHED = "latched"  # the station's own, or the binding's checks: only a reset clears it


def one_of(kind: type[StrEnum], raw: object) -> str:
    """ "'a', 'b' or 'c'": the words `raw` had to be one of, for a one-line error."""
    words = [repr(m.value) for m in kind]
    return f"must be {', '.join(words[:-1])} or {words[-1]}, got {raw!r}"


class MeshMode(StrEnum):
    """A Zenoh session's mode (here, not in `mesh.config`, so that reading a rig needs no zenoh)."""

    PEER = "peer"  # talks to the router and directly to other peers
    CLIENT = "client"  # talks to the router only
    ROUTER = "router"
