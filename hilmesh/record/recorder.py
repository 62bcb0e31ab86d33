"""The recorder daemon: every key of a rig into an McapLog, plus what the mesh says about itself.

The subscriber callback only stamps and queues (Zenoh runs it on its own thread and a slow
callback pushes back on the whole transport). Station `info` and the coordinator's status are
asked once, in the background and with a timeout, so a missing station never delays the start
of a recording; what they answer is added as metadata. Liveliness changes are recorded as
`alive/<name>` messages, and the recorder's counters are put on `event/recorder` every second.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from hilmesh.mesh import batch
from hilmesh.mesh.codec import CodecError, decode_obj, encode_obj, make_event
from hilmesh.mesh.events import CONGESTION, EventStream
from hilmesh.mesh.keys import Keys
from hilmesh.record.mcaplog import Attachment, McapLog, RecorderStats
from hilmesh.record.meta import channel_describer, host_info, rig_metadata, software_versions
from hilmesh.rig import Rig

SOURCE = "recorder"
STATS_PERIOD_S = 1.0


def _ns(sample: Any) -> int | None:
    ts = sample.timestamp
    if ts is None:
        return None
    try:
        return int(ts.get_time_as_ntp64().as_nanos())
    except (AttributeError, ValueError, OverflowError):
        return None


def _flat(reply: dict[str, Any]) -> dict[str, str]:
    return {
        str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
        for k, v in reply.items()
    }


def make_log(
    rig: Rig,
    out_dir: str | Path,
    flush_s: float = 0.5,
    rotate_bytes: int | None = None,
    rotate_s: float | None = None,
    on_file: Callable[[Path], None] | None = None,
    site: str | None = None,
) -> McapLog:
    """The McapLog of a rig: rig, law, station, software and host metadata, the rig file."""
    metadata = dict(rig_metadata(rig))
    metadata["hilmesh.software"] = software_versions()
    metadata["hilmesh.host"] = host_info()
    if site is not None:  # `hilmesh log merge` tells the sites' recordings apart by it
        metadata["hilmesh.site"] = {"site": site}
    name = Path(rig.path).name if rig.path else f"{rig.name}.toml"
    attachments = [Attachment(name, rig.text.encode(), "application/toml")] if rig.text else []
    return McapLog(
        out_dir,
        rig.name,
        metadata=metadata,
        attachments=attachments,
        describe=channel_describer(rig),
        flush_s=flush_s,
        rotate_bytes=rotate_bytes,
        rotate_s=rotate_s,
        on_file=on_file,
    )


def _kind(payload: bytes) -> object:
    try:
        return decode_obj(payload).get("kind")
    except CodecError:
        return None


class Recorder:
    """Subscribes `hil/<rig>/**` on `session` and writes it to `log` until `stop` is set."""

    def __init__(
        self,
        rig: Rig,
        session: zenoh.Session,
        log: McapLog,
        info_timeout: float = 2.0,
        name: str = SOURCE,
    ):
        self.rig = rig
        self.name = name  # recorder-<site> when the rig has sites
        self.session = session
        self.log = log
        self.keys = Keys(rig.name)
        self.info_timeout = info_timeout
        self._decls: list[Any] = []
        self.events = EventStream(name)  # `recording`, `recorder_stats`, `recording_end`
        self._end_heard = threading.Event()  # the `recording_end` close() waits for

    def start(self, wait: float = 2.0) -> bool:
        """Subscribe, then put a `recording` event and wait until it comes back through the
        router: once it has, the subscription is in place and nothing published is missed.
        Returns False if it did not come back within `wait` seconds."""
        put = self.log.put
        own = self.keys.event(self.name)
        heard = threading.Event()

        group = f"{self.keys.prefix}/group/"

        def on_sample(sample: Any) -> None:
            now = time.time_ns()
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            if key.startswith(group):  # a batch of stations: recorded as each station's message
                try:
                    for part_key, part in batch.split(key, payload):
                        put(part_key, part, now, _ns(sample) or now)
                    return
                except CodecError:
                    pass  # a malformed batch is kept as it came
            put(key, payload, now, _ns(sample) or now)
            if key == own:
                heard.set()
                if _kind(payload) == "recording_end":
                    self._end_heard.set()

        def on_alive(sample: Any) -> None:
            now = time.time_ns()
            key = str(sample.key_expr)
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            name = key.rsplit("/", 1)[-1]
            put(key, encode_obj(make_event(kind, self.name, name=name)), now, now)

        self._decls.append(self.session.declare_subscriber(self.keys.everything(), on_sample))
        self._decls.append(self.session.liveliness().declare_token(self.keys.alive(self.name)))
        self._decls.append(
            self.session.liveliness().declare_subscriber(
                self.keys.alive_all(), on_alive, history=True
            )
        )
        self._decls.append(self.session.declare_publisher(own, congestion_control=CONGESTION))
        self.events.start(self._decls[-1].put)
        path = str(self.log.path or "")
        deadline = time.monotonic() + wait
        while not heard.is_set() and time.monotonic() < deadline:
            self.events.emit("recording", path=path)
            heard.wait(0.05)
        threading.Thread(target=self._ask_mesh, name="recorder-info", daemon=True).start()
        return heard.is_set()

    def _ask(self, selector: str, payload: bytes) -> list[dict[str, Any]]:
        replies = []
        try:
            for reply in self.session.get(selector, payload=payload, timeout=self.info_timeout):
                if reply.ok is None:
                    continue
                try:
                    replies.append(decode_obj(reply.ok.payload.to_bytes()))
                except CodecError:
                    continue
        except zenoh.ZError:
            pass
        return replies

    def _ask_mesh(self) -> None:
        """Best effort: each station's info and the coordinator's status, as metadata."""
        for station in self.rig.stations:
            for info in self._ask(self.keys.info(station), encode_obj({}))[:1]:
                self.log.add_metadata(f"hilmesh.station.{station}.info", _flat(info))
        for status in self._ask(self.keys.ctl(), encode_obj({"op": "status"}))[:1]:
            self.log.add_metadata("hilmesh.coordinator.status", _flat(status))

    def run(
        self, stop: threading.Event, on_stats: Callable[[dict[str, int]], None] | None = None
    ) -> None:
        """Put the counters on `event/recorder` every second until `stop`."""
        while not stop.wait(STATS_PERIOD_S):
            counters = self.log.counters()
            self.events.emit("recorder_stats", **counters)
            if on_stats is not None:
                on_stats(counters)

    def close(self, wait: float = 2.0) -> RecorderStats:
        """Stop recording. First a `recording_end` event of its own, waited for (up to `wait`
        s): the subscription delivers in order, so once it is back every sample this process
        published before it is in the log, however far behind its callback thread ran."""
        if self._decls:
            self.events.emit("recording_end")
            self._end_heard.wait(wait)
        self.events.close()
        for decl in reversed(self._decls):  # the watch on alive/* before its own token goes
            with contextlib.suppress(zenoh.ZError):
                decl.undeclare()
        self._decls.clear()
        return self.log.close()
