"""McapLog: the MCAP file a run is recorded into, written by one thread fed by a queue.

The mcap Writer is not thread-safe (concurrent calls corrupt the file) and Zenoh calls
subscriber callbacks on its own threads, so callbacks only `put` into a queue.SimpleQueue and a
single writer thread owns the Writer. The Writer keeps the open chunk in memory; the writer thread
closes it with `flush()` and `os.fsync` every `flush_s` seconds, so a SIGKILL or a power cut loses
at most that period. Files rotate by size or age (a new name with the next index) because the
Writer holds its indexes in memory until `finish()`. What a file holds at its start and its
end (header records, summary, index) is hilmesh.record.mcapfile's: this module is the queue, the
writer thread, the counters and the rotation.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from hilmesh.realtime.grant import background
from hilmesh.record import mcapfile
from hilmesh.record.common import Attachment, RecordError, RecorderStats, step_of, strings

__all__ = ["Attachment", "McapLog", "RecordError", "RecorderStats", "step_of"]

DEFAULT_CHUNK = 1024 * 1024
DEFAULT_MAX_QUEUE = 2_000_000

Describe = Callable[[str], Mapping[str, str]]


class _Control:
    __slots__ = ("args", "op")

    def __init__(self, op: str, *args: object) -> None:
        self.op = op
        self.args = args


class McapLog:
    """A recording: `put` from any thread, one writer thread, files rotated and finished cleanly.

    `metadata` maps record names to string maps written at the start of every file; `describe`
    returns the channel metadata of a topic (station, component, domain, signals, units, rate);
    `flush_s` bounds what a crash can lose; `rotate_bytes`/`rotate_s` start a new file (checked at
    each flush, so a file may exceed the size by one flush period of data); `on_file` is called
    with each new file's path.
    """

    def __init__(
        self,
        out_dir: str | Path,
        prefix: str = "hilmesh",
        *,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        attachments: Sequence[Attachment] = (),
        describe: Describe | None = None,
        flush_s: float = 0.5,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        chunk_size: int = DEFAULT_CHUNK,
        compression: CompressionType = CompressionType.ZSTD,
        max_queue: int = DEFAULT_MAX_QUEUE,
        fsync: bool = True,
        on_file: Callable[[Path], None] | None = None,
    ) -> None:
        if not flush_s > 0:
            raise RecordError(f"flush period must be > 0 s, got {flush_s}")
        if rotate_bytes is not None and rotate_bytes <= 0:
            raise RecordError(f"rotation size must be > 0 bytes, got {rotate_bytes}")
        if rotate_s is not None and not rotate_s > 0:
            raise RecordError(f"rotation period must be > 0 s, got {rotate_s}")
        self.out_dir = Path(out_dir)
        self.prefix = prefix
        self.flush_s = float(flush_s)
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.chunk_size = chunk_size
        self.compression = compression
        self.max_queue = max_queue
        self.fsync = fsync
        self._on_file = on_file
        self._metadata: dict[str, dict[str, str]] = {
            name: strings(data) for name, data in (metadata or {}).items()
        }
        self._attachments = tuple(attachments)
        self._describe = describe or (lambda topic: {})
        self._described: dict[str, dict[str, str]] = {}
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._dequeued = 0  # messages the writer thread took off the queue
        self._dropped = 0  # messages refused by `put`
        self._closing = False
        self._thread: threading.Thread | None = None
        self.stats = RecorderStats()
        self._stamp = time.strftime("%Y%m%d-%H%M%S")
        self._index = 0
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._file_written = 0
        self._file_opened = 0.0

    # -- producer side (any thread) --------------------------------------------------------------
    def put(
        self,
        topic: str,
        payload: bytes,
        log_time: int | None = None,
        publish_time: int | None = None,
    ) -> None:
        """Queue one message; `log_time` defaults to now (ns), `publish_time` to `log_time`.

        Lock-free except when the message is refused (queue full or closing): what is queued is
        counted by the writer thread, so counts stay exact with any number of producer threads.
        """
        if log_time is None:
            log_time = time.time_ns()
        if self._closing or self._queue.qsize() >= self.max_queue:
            with self._lock:
                self._dropped += 1
            return
        self._queue.put(
            (topic, payload, log_time, log_time if publish_time is None else publish_time)
        )

    def add_metadata(self, name: str, data: Mapping[str, object]) -> None:
        """Queue a metadata record for this file and every later one (e.g. a station's info)."""
        self._queue.put(_Control("metadata", name, strings(data)))

    def counters(self) -> dict[str, int]:
        """A snapshot of the counters, cheap enough to publish every second."""
        with self._lock:
            refused = self._dropped
        queued = self._queue.qsize()
        return {
            "received": self._dequeued + queued + refused,
            "written": self.stats.written,
            "dropped": refused + self.stats.dropped,
            "queued": self._queue.qsize(),
            "unreadable": self.stats.unreadable,
            "files": len(self.stats.files),
        }

    @property
    def path(self) -> Path | None:
        """The file being written (None before `start`)."""
        return Path(self.stats.files[-1]) if self.stats.files else None

    # -- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> Path:
        """Open the first file and start the writer thread; return the file's path."""
        if self._thread is not None:
            raise RecordError("log already started")
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordError(f"cannot create {self.out_dir}: {exc.strerror or exc}") from None
        self._open_file()
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()
        path = self.path
        assert path is not None
        return path

    def close(self, timeout: float | None = None) -> RecorderStats:
        """Write what is queued, the summary record and the index; return the final counters.

        Stop the producers first (undeclare the subscriber): a message queued after the stop
        marker is counted as dropped."""
        self._closing = True
        if self._thread is not None:
            self._queue.put(_Control("stop"))
            self._thread.join(timeout)
            self._thread = None
        late = 0
        while True:  # messages that raced the stop marker
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            late += type(item) is tuple
        with self._lock:
            self.stats.dropped += self._dropped + late
            self._dropped = 0
            self.stats.received = self._dequeued + self.stats.dropped
        return self.stats

    def __enter__(self) -> McapLog:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        background()  # off the step path: normal priority under real time
        get = self._queue.get
        next_flush = time.monotonic() + self.flush_s
        running = True
        while running:
            try:
                item = get(timeout=max(0.0, next_flush - time.monotonic()))
            except queue.Empty:
                item = None
            if item is not None:
                running = self._drain(item, next_flush)
            now = time.monotonic()
            if running and now >= next_flush:
                self._flush()
                self._maybe_rotate(now)
                next_flush = now + self.flush_s
        self._finish_file()

    def _drain(self, item: object, until: float) -> bool:
        """Write `item` and whatever follows it in the queue, until the queue is empty, a stop
        marker comes (returns False) or the flush time `until` has passed. The loop is the
        recorder's hot path: locals only, counters added up once per call."""
        get_nowait = self._queue.get_nowait
        channels = self._channels
        monotonic = time.monotonic
        writer = self._writer
        add = writer.add_message if writer is not None else None
        taken = counted = written = unreadable = dropped = 0
        running = True
        try:
            while True:
                if type(item) is tuple:
                    taken += 1
                    topic, payload, log_time, publish_time = item
                    if add is None:
                        dropped += 1
                    else:
                        cid = channels.get(topic)
                        if cid is None:
                            cid = self._register(writer, topic)  # type: ignore[arg-type]
                        seq = step_of(payload)
                        if seq is None:
                            unreadable += 1
                            seq = 0
                        try:
                            add(cid, log_time, payload, publish_time, seq)
                            written += 1
                        except OSError as exc:
                            self._fail(exc)
                            dropped += 1
                            add = None
                else:
                    assert isinstance(item, _Control)
                    if item.op == "stop":
                        running = False
                        break
                    self._control(item)
                    writer = self._writer
                    add = writer.add_message if writer is not None else None
                if not taken & 1023:
                    self._dequeued += taken - counted  # keeps `counters()` current
                    counted = taken
                    if monotonic() >= until:
                        break
                item = get_nowait()
        except queue.Empty:
            pass
        finally:
            self._dequeued += taken - counted
            self.stats.written += written
            self.stats.unreadable += unreadable
            self.stats.dropped += dropped
            self._file_written += written
        return running

    def _register(self, writer: Writer, topic: str) -> int:
        meta = self._described.get(topic)
        if meta is None:
            try:
                meta = strings(self._describe(topic))
            except Exception as exc:  # a describe bug must not stop the recording
                meta = {"describe_error": f"{type(exc).__name__}: {exc}"[:200]}
            self._described[topic] = meta
        channel = writer.register_channel(topic, mcapfile.MESSAGE_ENCODING, 0, meta)
        self._channels[topic] = channel
        self.stats.channels = max(self.stats.channels, len(self._channels))
        return channel

    def _control(self, item: _Control) -> None:
        if item.op == "metadata":
            name, data = item.args
            assert isinstance(name, str) and isinstance(data, dict)
            self._metadata[name] = data
            if self._writer is not None:
                try:
                    self._writer.add_metadata(name, data)
                except OSError as exc:
                    self._fail(exc)

    def _flush(self) -> None:
        if self._writer is None or self._stream is None:
            return
        try:
            self._writer.flush()
            if self.fsync:
                os.fsync(self._stream.fileno())
        except OSError as exc:
            self._fail(exc)

    def _maybe_rotate(self, now: float) -> None:
        if self._stream is None:
            return
        too_big = self.rotate_bytes is not None and self._stream.tell() >= self.rotate_bytes
        too_old = self.rotate_s is not None and now - self._file_opened >= self.rotate_s
        if (too_big or too_old) and self._file_written > 0:
            self._finish_file()
            try:
                self._open_file()
            except RecordError as exc:
                self.stats.error = str(exc)

    def _fail(self, exc: OSError) -> None:
        path = self.path
        self.stats.error = f"writing {path}: {exc.strerror or exc}"
        self._writer = None
        if self._stream is not None:
            with contextlib.suppress(OSError):
                self._stream.close()
            self._stream = None

    # -- files -------------------------------------------------------------------------------------
    def _next_path(self) -> Path:
        while True:
            path = self.out_dir / f"{self.prefix}-{self._stamp}-{self._index:03d}.mcap"
            self._index += 1
            if not path.exists():
                return path

    def _open_file(self) -> None:
        previous = self.stats.files[-1] if self.stats.files else ""
        path = self._next_path()
        header = {
            "index": str(len(self.stats.files)),
            "previous": Path(previous).name if previous else "",
            "opened_wall_ns": str(time.time_ns()),
            "flush_s": repr(self.flush_s),
        }
        stream, writer = mcapfile.create(
            path, header, self._metadata, self._attachments, self.chunk_size, self.compression
        )
        self._stream = stream
        self._writer = writer
        self._channels = {}
        self._file_written = 0
        self._file_opened = time.monotonic()
        self.stats.files.append(str(path))
        if self._on_file is not None:
            self._on_file(path)

    def _finish_file(self) -> None:
        writer, stream = self._writer, self._stream
        if writer is None or stream is None:
            return
        counts = self.counters()
        summary = self.stats.as_metadata()
        summary.update(
            received=str(counts["received"]),
            dropped=str(counts["dropped"]),
            file_written=str(self._file_written),
            closed_wall_ns=str(time.time_ns()),
        )
        try:
            self.stats.bytes += mcapfile.finish(writer, stream, summary, self.fsync)
        except OSError as exc:
            self._fail(exc)
        self._writer = None
        self._stream = None
