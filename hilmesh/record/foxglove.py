"""A log as Foxglove opens it: JSON messages with jsonschemas, events as `foxglove.Log`.

Foxglove decodes json (with jsonschema), protobuf, flatbuffer, ros1 and cdr, not msgpack, so
every payload is re-encoded as JSON; the topics, messages and schemas are those of the live view
(`hilmesh view`), so one Foxglove layout serves both (a step's signals under `signals`, as the
view shows them, not the mesh's one-letter `s`). On the sim timeline (the default) every
stepped message is placed at its step's prototype time from the start of the recording, so a
cycle spans its own length whatever the wall clock did (a lockstep run of a 600 s cycle may
take 48 s); the wall timeline keeps the receive times.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from mcap.writer import CompressionType, Writer

from hilmesh.display import eventlog, schemas
from hilmesh.mesh.keys import InvalidKey, parse_key
from hilmesh.record.reader import Log, LogMessage

Timeline = Literal["sim", "wall"]


@dataclass(frozen=True)
class FoxgloveExport:
    """What an export wrote."""

    messages: int  # the log's messages, re-encoded
    log_lines: int  # events also written as foxglove.Log
    timeline: Timeline
    span_s: float  # first to last log time of the output

    def line(self, target: Path) -> str:
        return (
            f"{self.messages} messages as JSON, {self.log_lines} events as foxglove.Log, "
            f"{self.timeline} time ({self.span_s:.1f} s) -> {target}"
        )


def _jsonable(value: Any) -> Any:
    """JSON has no NaN/inf and no bytes: those become null and hex strings."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, bytes | bytearray):
        return bytes(value).hex()
    return value


def channel_schema(topic: str, metadata: dict[str, str]) -> tuple[str, dict[str, Any]]:
    """(name, jsonschema) of a recorded channel: from the component spec when the channel
    metadata names one, else from the recorded signal names and units."""
    kind = metadata.get("kind", "")
    if not kind:
        try:
            kind = parse_key(topic).kind
        except InvalidKey:
            kind = ""
    title = schemas.topic(topic)
    name, schema = schemas.schema_for(kind, metadata.get("component", ""), title)
    if name.count(".") >= 2 or kind == "event":  # spec-based (hilmesh.<component>.<kind>)
        return name, schema
    signals = [s for s in metadata.get("signals", "").split(",") if s]
    if not signals:
        return name, schema
    units = metadata.get("units", "").split(",")
    props = {
        s: {"type": "number", "description": units[i] if i < len(units) else ""}
        for i, s in enumerate(signals)
    }
    return name, {
        "title": title,
        "type": "object",
        "properties": {
            "k": {"type": "integer", "description": "step index"},
            "t": {"type": "number", "description": "time, s"},
            schemas.SIGNALS: {"type": "object", "properties": props, "additionalProperties": True},
            "src": {"type": "string"},
        },
    }


def _is_event(topic: str) -> bool:
    parts = topic.split("/")
    return len(parts) == 4 and parts[0] == "hil" and parts[2] == "event"


class SimClock:
    """Log time on the sim timeline: start of the recording + k * step for stepped messages;
    anything else (events without k, unreadable payloads) by interpolating wall -> sim over the
    stepped messages."""

    def __init__(self, log: Log, step: float | None) -> None:
        from hilmesh.record.columns import read_columns

        topics = [c.topic for c in log.channels().values() if not _is_event(c.topic)]
        cols = read_columns(log, topics, signals={t: () for t in topics}) if topics else {}
        wall = np.concatenate([c.log_time for c in cols.values()] or [np.zeros(0, np.int64)])
        ks = np.concatenate([c.k for c in cols.values()] or [np.zeros(0, np.int64)])
        stepped = ks >= 0
        wall, ks = wall[stepped], ks[stepped]
        self.step: float = step if step is not None else 0.01
        if len(ks) == 0:
            self.origin = 0
            self.wall = self.sim = np.zeros(0)
            return
        w = wall.astype(np.int64)
        k = ks.astype(np.int64)
        if step is None:  # no rig metadata: the median wall time per step
            order = np.argsort(k, kind="stable")
            dk, dw = np.diff(k[order]), np.diff(w[order])
            keep = dk > 0
            if keep.any():
                self.step = float(np.median(dw[keep] / dk[keep]) / 1e9)
        k0 = int(k.min())  # the first step, at the earliest time any channel saw it
        self.origin = int(w[k == k0].min()) - round(k0 * self.step * 1e9)
        order = np.argsort(w, kind="stable")
        self.wall = w[order].astype(np.float64)
        self.sim = (k[order] * self.step * 1e9).astype(np.float64)

    def __call__(self, m: LogMessage) -> int:
        k = m.data.get("k") if isinstance(m.data, dict) else None
        if type(k) is int and k >= 0:
            return self.origin + round(k * self.step * 1e9)
        if len(self.wall) == 0:
            return m.log_time
        return self.origin + round(float(np.interp(m.log_time, self.wall, self.sim)))


def export_foxglove(
    path: str | Path, output: str | Path, timeline: Timeline = "sim"
) -> FoxgloveExport:
    """A copy of the log with JSON messages and jsonschemas; every event also on the rig's
    `/hil/<rig>/events` as foxglove.Log."""
    if timeline not in ("sim", "wall"):
        raise ValueError(f"timeline must be 'sim' or 'wall', got {timeline!r}")
    src, out = Path(path).resolve(), Path(output).resolve()
    if src == out:
        raise ValueError("the export would overwrite its own input")
    log = Log(path)
    channels = log.channels()
    meta = log.metadata_dict()
    step_text = meta.get("hilmesh.rig", {}).get("step_s", "")
    try:
        step: float | None = float(step_text) if step_text else None
    except ValueError:
        step = None
    clock = SimClock(log, step) if timeline == "sim" else None
    n = lines = 0
    lo, hi = math.inf, -math.inf
    with open(out, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="hilmesh log export --format foxglove")
        ids: dict[int, int] = {}
        log_channels: dict[str, int] = {}
        log_schema = writer.register_schema(
            eventlog.LOG_SCHEMA_NAME, "jsonschema", json.dumps(eventlog.log_schema()).encode()
        )
        for c in channels.values():
            name, schema = channel_schema(c.topic, c.metadata)
            sid = writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            ids[c.id] = writer.register_channel(schemas.topic(c.topic), "json", sid, c.metadata)
            if _is_event(c.topic):
                rig = c.topic.split("/")[1]
                if rig not in log_channels:
                    log_channels[rig] = writer.register_channel(
                        schemas.events_topic(rig), "json", log_schema, {"kind": "events"}
                    )
        for name, data in log.metadata():
            writer.add_metadata(name, data)
        for att in log.attachments():
            writer.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
        for m in _messages(log):
            when = clock(m) if clock is not None else m.log_time
            lo, hi = min(lo, when), max(hi, when)
            data = m.data if m.data is not None else {"unreadable_payload": m.payload.hex()}
            data = data if _is_event(m.topic) else schemas.shown_form(data)  # `s` -> `signals`
            body = json.dumps(_jsonable(data), allow_nan=False).encode()
            writer.add_message(ids[m.channel_id], when, body, m.publish_time, m.sequence)
            n += 1
            if _is_event(m.topic) and isinstance(m.data, dict):
                entry = eventlog.event_to_log(m.data, m.log_time)
                if clock is not None:  # the log line at its place on the sim timeline
                    entry["timestamp"] = {"sec": when // 10**9, "nsec": when % 10**9}
                rig = m.topic.split("/")[1]
                body = json.dumps(_jsonable(entry)).encode()
                writer.add_message(log_channels[rig], when, body, m.publish_time, m.sequence)
                lines += 1
        writer.finish()
    span = (hi - lo) / 1e9 if n else 0.0
    return FoxgloveExport(n, lines, timeline, span)


def _messages(log: Log) -> Iterator[LogMessage]:
    yield from log.iter_messages(order="file", decode=True)
