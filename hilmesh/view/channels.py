"""The channels the view advertises, known from the rig alone: one per key it can show.

The seam with hilmesh.view.node: this module knows which keys of a rig the view shows (each
with its kind and the binding or station it belongs to, and the batch key a station's process
may carry it on instead) and makes their Foxglove channels with their jsonschemas; the node
subscribes a key only while a client watches its channel, and logs into the channels.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from hilmesh.components import registry
from hilmesh.display import eventlog, schemas
from hilmesh.mesh.keys import Keys
from hilmesh.rig import Rig


@dataclass
class Channels:
    """The view's channels and how they map to the rig's keys."""

    by_topic: dict[str, Any] = field(default_factory=dict)  # topic -> foxglove Channel
    kinds: dict[str, tuple[str, str]] = field(default_factory=dict)  # key -> (kind, whose)
    key_of: dict[str, str] = field(default_factory=dict)  # topic -> the key it shows
    batched: dict[str, tuple[str, str]] = field(default_factory=dict)  # key -> (batch, station)


def shown_keys(rig: Rig) -> list[tuple[str, str, str]]:
    """(key, kind, binding or station) of every key the view shows, in channel order."""
    k = Keys(rig.name)
    keys: list[tuple[str, str, str]] = []
    for b in rig.bindings:
        keys += [(k.sim_in(b), "sim_in", b), (k.sim_out(b), "sim_out", b)]
        keys.append((k.sim_model(b), "sim_model", b))
        if registry.spec(rig.bindings[b].component).names("state"):
            keys.append((k.sim_state(b), "sim_state", b))
    for s in rig.stations:
        keys += [(k.cmd(s), "cmd", s), (k.meas(s), "meas", s)]
    keys.append((k.stats("simhost"), "stats", "simhost"))
    return keys


def make_channels(foxglove: Any, ctx: Any, rig: Rig) -> Channels:
    """Every channel of the rig's view on `ctx`: its keys', then the events and the status."""
    out = Channels()
    k = Keys(rig.name)

    def channel(topic: str, name: str, schema: dict[str, Any]) -> None:
        out.by_topic[topic] = foxglove.Channel(
            topic,
            message_encoding="json",
            schema=foxglove.Schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            ),
            context=ctx,
        )

    for process, stations in rig.station_groups().items():
        for s in stations:
            out.batched[k.cmd(s)] = (k.group_cmd(process), s)
            out.batched[k.meas(s)] = (k.group_meas(process), s)
    for key, kind, name in shown_keys(rig):
        out.kinds[key] = (kind, name)
        out.key_of[schemas.topic(key)] = key
        channel(schemas.topic(key), *schemas.schema_for_key(rig, key))
    channel(schemas.events_topic(rig.name), eventlog.LOG_SCHEMA_NAME, eventlog.log_schema())
    status = schemas.status_topic(rig.name)
    channel(status, "hilmesh.status", schemas.status_schema(status))
    return out
