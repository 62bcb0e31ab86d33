"""Put a recorded run back on the mesh, in its order and with its timing.

Order is by log time (when the recorder received each message), then by step k for messages
received at the same instant, then by position in the file. Replaying into another rig
(`rig=`) rewrites `hil/<old>/` to `hil/<new>/`, which is how a recorded hardware response
(`station/<name>/meas`) drives a rig that has only models. Commands to stations
(`station/*/cmd`) are not replayed unless asked for by name: a replay must not drive real
hardware by accident.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from hilmesh.errors import HilmeshError
from hilmesh.mesh.keys import InvalidKey, check_name, parse_key
from hilmesh.record.reader import Log, LogMessage


class ReplayError(HilmeshError):
    """The replay cannot start (bad key expression, nothing to replay, bad speed)."""


def replay_order(messages: Iterable[LogMessage]) -> Iterator[LogMessage]:
    """Messages in (log_time, sequence) order, given messages already in log-time order;
    equal keys keep their order of arrival."""
    group: list[LogMessage] = []
    for m in messages:
        if group and m.log_time != group[0].log_time:
            if m.log_time < group[0].log_time:
                raise ReplayError("messages are not in log-time order")
            yield from sorted(group, key=lambda g: g.sequence) if len(group) > 1 else group
            group = []
        group.append(m)
    yield from sorted(group, key=lambda g: g.sequence) if len(group) > 1 else group


def is_command(topic: str) -> bool:
    try:
        return parse_key(topic).kind == "cmd"
    except InvalidKey:
        return False


def select_topics(topics: Sequence[str], key_exprs: Sequence[str] | None) -> list[str]:
    """Topics matched by any of `key_exprs`; without any, every topic except station commands."""
    if not key_exprs:
        return [t for t in topics if not is_command(t)]
    exprs = []
    for text in key_exprs:
        try:
            exprs.append(zenoh.KeyExpr(text))
        except zenoh.ZError as exc:
            raise ReplayError(f"{text!r} is not a valid key expression: {exc}") from None
    return [t for t in topics if any(e.intersects(zenoh.KeyExpr(t)) for e in exprs)]


def retarget(topic: str, rig: str | None) -> str:
    """`hil/<old>/rest` -> `hil/<rig>/rest`."""
    if rig is None:
        return topic
    parts = topic.split("/", 2)
    if len(parts) < 3 or parts[0] != "hil":
        return topic
    return f"hil/{rig}/{parts[2]}"


@dataclass
class ReplayStats:
    published: int = 0
    topics: int = 0
    span_s: float = 0.0  # recorded time covered
    elapsed_s: float = 0.0  # wall time taken
    max_late_s: float = 0.0  # worst lateness against the schedule
    stopped: bool = False

    def line(self) -> str:
        return (
            f"published {self.published} messages on {self.topics} keys, "
            f"{self.span_s:.3f} s of log in {self.elapsed_s:.3f} s "
            f"(latest {self.max_late_s * 1e3:.2f} ms behind schedule)"
            + (", stopped early" if self.stopped else "")
        )


class Replay:
    """A replay of one file: `plan()` tells what will be sent, `run(session)` sends it.

    `speed` scales time (2.0 = twice as fast); `speed=None` sends as fast as possible.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        speed: float | None = 1.0,
        topics: Sequence[str] | None = None,
        rig: str | None = None,
    ) -> None:
        if speed is not None and not speed > 0:
            raise ReplayError(f"speed must be > 0, got {speed}")
        self.log = Log(path)
        self.speed = speed
        self.rig = None if rig is None else check_name(rig, "rig name")
        recorded = sorted(c.topic for c in self.log.channels().values())
        self.topics = select_topics(recorded, topics)
        if not self.topics:
            asked = ", ".join(topics or []) or "(default: all but station commands)"
            raise ReplayError(f"{self.log.path}: no recorded channel matches {asked}")

    def messages(self) -> Iterator[LogMessage]:
        source = self.log.iter_messages(self.topics, order="log_time", decode=False)
        return replay_order(source)

    def run(self, session: Any, stop: threading.Event | None = None) -> ReplayStats:
        stop = stop or threading.Event()
        stats = ReplayStats(topics=len(self.topics))
        pubs: dict[str, Any] = {}
        block = zenoh.CongestionControl.BLOCK
        for topic in self.topics:
            pubs[topic] = session.declare_publisher(
                retarget(topic, self.rig), congestion_control=block
            )
        try:
            start_wall = time.monotonic()
            first: int | None = None
            last = 0
            for m in self.messages():
                if first is None:
                    first = m.log_time
                last = m.log_time
                if self.speed is not None:
                    due = start_wall + (m.log_time - first) / 1e9 / self.speed
                    wait = due - time.monotonic()
                    if wait > 0 and stop.wait(wait):
                        stats.stopped = True
                        break
                    stats.max_late_s = max(stats.max_late_s, -wait)
                elif stop.is_set():
                    stats.stopped = True
                    break
                pubs[m.topic].put(m.payload)
                stats.published += 1
            stats.elapsed_s = time.monotonic() - start_wall
            stats.span_s = (last - first) / 1e9 if first is not None else 0.0
        finally:
            for pub in pubs.values():
                pub.undeclare()
        return stats
