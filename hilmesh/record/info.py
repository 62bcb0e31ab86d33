"""What a log holds: channels, counts, duration, missing steps per channel, events by kind.

Missing steps are found from `sequence` (the step k of each message): a channel that went from
k=41 to k=44 lost two messages somewhere between sender and disk.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hilmesh.record.columns import read_columns
from hilmesh.record.reader import Log, decode_payload

_MAX_GAPS = 20


@dataclass
class ChannelSummary:
    topic: str
    kind: str
    messages: int
    first_k: int | None = None
    last_k: int | None = None
    missing: int = 0
    duplicates: int = 0
    reordered: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (last k seen, next k seen)
    rate_hz: float = 0.0
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass
class LogInfo:
    path: str
    bytes: int
    indexed: bool
    damaged: bool
    damage: str
    library: str
    messages: int
    start_ns: int | None
    end_ns: int | None
    duration_s: float
    channels: list[ChannelSummary]
    events: dict[str, int]
    events_by_source: dict[str, int]
    metadata: list[str]
    attachments: list[str]
    recorder: dict[str, str]
    run: dict[str, Any] = field(default_factory=dict)  # the sim host's step statistics

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def sequence_gaps(sequence: np.ndarray) -> tuple[int, int, int, list[tuple[int, int]]]:
    """(missing, duplicates, reordered, gaps) of a channel's step numbers in file order."""
    seq = np.asarray(sequence, np.int64)
    if len(seq) == 0:
        return 0, 0, 0, []
    reordered = int(np.count_nonzero(np.diff(seq) < 0))
    unique = np.unique(seq)
    duplicates = len(seq) - len(unique)
    steps = np.diff(unique)
    where = np.flatnonzero(steps > 1)
    missing = int(np.sum(steps[where] - 1))
    gaps = [(int(unique[i]), int(unique[i + 1])) for i in where[:_MAX_GAPS]]
    return missing, duplicates, reordered, gaps


def _stepped(kind: str) -> bool:
    return kind in ("sim_in", "sim_out", "sim_model", "cmd", "meas", "unknown", "")


def log_info(path: str | Path) -> LogInfo:
    log = Log(path)
    channels = log.channels()
    event_topics = [c.topic for c in channels.values() if _kind(c.topic, c.metadata) == "event"]
    stats_topics = [c.topic for c in channels.values() if _kind(c.topic, c.metadata) == "stats"]
    columns = read_columns(path, decode=False, payloads=event_topics + stats_topics)
    header = log.header()
    starts = [int(c.log_time.min()) for c in columns.values() if len(c)]
    ends = [int(c.log_time.max()) for c in columns.values() if len(c)]
    start = min(starts) if starts else None
    end = max(ends) if ends else None
    duration = (end - start) / 1e9 if start is not None and end is not None else 0.0
    summaries = []
    events: Counter[str] = Counter()
    by_source: Counter[str] = Counter()
    for c in sorted(channels.values(), key=lambda c: c.topic):
        col = columns.get(c.topic)
        n = len(col) if col is not None else 0
        kind = _kind(c.topic, c.metadata)
        s = ChannelSummary(c.topic, kind, n, metadata=dict(c.metadata))
        if col is not None and n:
            span = (int(col.log_time.max()) - int(col.log_time.min())) / 1e9
            s.rate_hz = (n - 1) / span if span > 0 else 0.0
            if _stepped(kind) and col.sequence.any():
                s.first_k, s.last_k = int(col.sequence[0]), int(col.sequence[-1])
                s.missing, s.duplicates, s.reordered, s.gaps = sequence_gaps(col.sequence)
        if kind == "event" and col is not None and col.payloads is not None:
            for payload in col.payloads:
                body = decode_payload(payload)
                what = body.get("kind") if isinstance(body, dict) else None
                events[what if isinstance(what, str) else "(unreadable)"] += 1
                by_source[c.topic.rsplit("/", 1)[-1]] += 1
        summaries.append(s)
    run: dict[str, Any] = {}
    for topic in stats_topics:
        col = columns.get(topic)
        if col is not None and col.payloads is not None:
            run = step_stats(decode_payload(p) for p in col.payloads)
    meta = log.metadata()
    recorder: dict[str, str] = {}
    for name, data in meta:
        if name == "hilmesh.recorder":
            recorder = data
    return LogInfo(
        str(path),
        log.size,
        log.indexed,
        log.damaged,
        log.damage,
        header.library if header is not None else "",
        sum(s.messages for s in summaries),
        start,
        end,
        duration,
        summaries,
        dict(events),
        dict(by_source),
        [name for name, _ in meta],
        [a.name for a in log.attachments()],
        recorder,
        run,
    )


def step_stats(blocks: Iterable[Any]) -> dict[str, Any]:
    """The run's step statistics from the sim host's blocks on `stats/simhost` (TET and
    lateness per step, counters so far): the same names as the run's summary and `ctl status`."""
    tet: list[float] = []
    last: dict[str, Any] = {}
    for b in blocks:
        if isinstance(b, dict) and isinstance(b.get("tet_us"), list):
            tet += [float(v) for v in b["tet_us"] if isinstance(v, int | float)]
            last = b
    if not last:
        return {}
    tet.sort()

    def pct(q: float) -> float | None:
        return tet[min(len(tet) - 1, int(len(tet) * q))] if tet else None

    steps = int(last.get("steps", len(tet)))
    late = int(last.get("late", 0))
    return {
        "steps": steps,
        "late": late,
        "late_share": round(late / steps, 6) if steps else 0.0,
        "late_max_ms": last.get("late_max_ms"),
        "late_by_binding": last.get("late_by_binding", {}),
        "tet_p50_us": pct(0.5),
        "tet_p99_us": pct(0.99),
        "tet_max_us": tet[-1] if tet else None,
        "recorded_steps": len(tet),
    }


def _kind(topic: str, metadata: dict[str, str]) -> str:
    if metadata.get("kind"):
        return metadata["kind"]
    parts = topic.split("/")
    if len(parts) == 4 and parts[0] == "hil" and parts[2] == "event":
        return "event"
    return "unknown"


def format_info(info: LogInfo) -> str:
    """The human-readable `hilmesh log info` text."""
    state = "indexed" if info.indexed else "NOT indexed (run `hilmesh log recover`)"
    if info.damaged:
        state += f", cut short ({info.damage})"
    lines = [
        f"{info.path}: {info.bytes} bytes, {state}",
        f"  written by {info.library or '?'}; "
        f"{info.messages} messages over {info.duration_s:.3f} s",
    ]
    if info.recorder:
        r = info.recorder
        lines.append(
            f"  recorder: received {r.get('received', '?')}, written {r.get('written', '?')}, "
            f"dropped {r.get('dropped', '?')}"
        )
    elif info.messages:
        lines.append("  recorder summary missing: the recorder did not close this file")
    width = max((len(c.topic) for c in info.channels), default=10)
    for c in info.channels:
        text = f"  {c.topic:<{width}}  {c.kind:<9} {c.messages:>9} msg  {c.rate_hz:9.1f} Hz"
        if c.first_k is not None:
            text += f"  k {c.first_k}..{c.last_k}  missing {c.missing}"
            if c.duplicates:
                text += f"  duplicates {c.duplicates}"
            if c.gaps:
                shown = ", ".join(f"{a}->{b}" for a, b in c.gaps[:5])
                more = " ..." if len(c.gaps) > 5 else ""
                text += f"  gaps {shown}{more}"
        lines.append(text)
    if info.run:
        run = info.run
        by = ", ".join(f"{n} {v}" for n, v in sorted(run["late_by_binding"].items()))
        lines.append(
            f"  run: {run['steps']} steps, late {run['late']} "
            f"({100 * run['late_share']:.3f} %), worst {run['late_max_ms']} ms late, "
            f"TET p50 {run['tet_p50_us']} us p99 {run['tet_p99_us']} us"
            + (f"; late by binding: {by}" if by else "")
        )
    if info.events:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(info.events.items()))
        lines.append(f"  events: {kinds}")
    if info.metadata:
        lines.append(f"  metadata: {', '.join(info.metadata)}")
    if info.attachments:
        lines.append(f"  attachments: {', '.join(info.attachments)}")
    return "\n".join(lines)
