"""The coordinator's events on `event/coordinator`: queued by any thread, put by one of their own.

A put that waits on a congested link must never be made under the bindings' lock, or it holds
up the very callbacks that would drain the link; so `emit` only encodes and queues, and one
thread puts (on a publisher that waits rather than drops: an event is never lost to a busy
link). Repeated events of one kind (a flood of refused or malformed samples) go out at
most once per interval, each carrying how many were held back.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from typing import Any

import zenoh

from hilmesh.mesh.codec import CodecError, encode_obj, make_event
from hilmesh.realtime.grant import background

INTERVAL_S = 0.1
"""Repeated events of one kind go out at most this often, with a count."""
DRAIN_S = 2.0
"""At close, how long the events still queued may take to go out (s)."""


class EventStream:
    """Events of one source, put in order from their own thread."""

    def __init__(self, source: str, interval: float = INTERVAL_S) -> None:
        self.source = source
        self.interval = interval
        self._queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._gates: dict[str, tuple[float, int]] = {}
        self._thread: threading.Thread | None = None
        self._publisher: Any = None

    def start(self, publisher: Any) -> None:
        """Put everything emitted so far and from now on through `publisher`."""
        self._publisher = publisher
        self._thread = threading.Thread(
            target=self._send, name=f"{self.source}-events", daemon=True
        )
        self._thread.start()

    def emit(self, kind: str, **detail: Any) -> None:
        """Queue one event; `k` (a step) only when it is one, non-finite values as None."""
        k = detail.pop("k", None)
        detail = {
            n: (v if not isinstance(v, float) or math.isfinite(v) else None)
            for n, v in detail.items()
        }
        step = k if isinstance(k, int) and k >= 0 else None
        with contextlib.suppress(CodecError):
            self._queue.put(encode_obj(make_event(kind, self.source, k=step, **detail)))

    def limited(self, kind: str, **detail: Any) -> None:
        """At most one event of `kind` per interval, carrying how many were held back."""
        now = time.monotonic()
        last, held = self._gates.get(kind, (-math.inf, 0))
        if now - last >= self.interval:
            self._gates[kind] = (now, 0)
            self.emit(kind, suppressed=held, **detail)
        else:
            self._gates[kind] = (last, held + 1)

    def close(self, timeout: float = DRAIN_S) -> None:
        """Put the events still queued (the last ones of a run), then stop the thread."""
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def _send(self) -> None:
        background()  # off the step path: normal priority under real time
        while (payload := self._queue.get()) is not None:
            with contextlib.suppress(zenoh.ZError):
                self._publisher.put(payload)
