"""One node's events on `event/<source>`: queued by any thread, put in order by one of their own.

Every node (station, coordinator, sim host, recorder) reports through one `EventStream`. Why a
thread of its own: a put may wait on a congested link (events are put on a publisher that
waits rather than drops, so none is lost to a busy link), and that wait must never be made on
the step path or under a node's lock, where it would hold up the very callbacks that drain the
link. So `emit` only builds, encodes and queues; the stream's thread, at normal priority, puts.

A flood of bad input must not become a flood on the mesh: `limited` lets the first event of a
kind out at once and later ones of that kind at most once per `INTERVAL_S`. The latest one held
back waits and goes out when its kind is due again (the stream's thread sends it then), carrying
`suppressed`, how many were held back since the one before, so every occurrence is accounted for
(`sum(1 + suppressed)` is the number of occurrences). `close` sends what is still held back, then
drains the queue within a bound.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from hilmesh.mesh.codec import CodecError, encode_obj, make_event
from hilmesh.realtime.grant import background

INTERVAL_S = 0.1
"""Repeated events of one kind (clamp, malformed, refused) go out at most this often (s)."""
DRAIN_S = 2.0
"""At close, how long the events still queued may take to go out (s)."""
CONGESTION = zenoh.CongestionControl.BLOCK
"""An events publisher waits for a congested link rather than dropping (the wait is the
stream's thread's, never the step path's)."""

Event = dict[str, Any]
Put = Callable[[bytes], object]


class _Gate:
    """One kind's rate limit: when it last went out, how many since, the latest held back."""

    __slots__ = ("held", "last", "pending")

    def __init__(self) -> None:
        self.last = -math.inf
        self.held = 0
        self.pending: Event | None = None


def clean(k: object, detail: dict[str, Any]) -> tuple[int | None, dict[str, Any]]:
    """`k` only when it is a step (an int >= 0), non-finite floats as None: a report never
    fails to encode on a value a reader could not show anyway."""
    step = k if type(k) is int and k >= 0 else None
    return step, {
        n: (None if isinstance(v, float) and not math.isfinite(v) else v) for n, v in detail.items()
    }


class EventStream:
    """Events of one `source`; rate limits on `clock`, puts through `start(put)`'s function."""

    def __init__(
        self,
        source: str,
        *,
        clock: Callable[[], float] = time.monotonic,
        interval: float = INTERVAL_S,
    ) -> None:
        self.source = source
        self.interval = interval
        self.errors = 0
        """Events lost: not encodable, a put that raised, or queued after the stream closed."""
        self.on_error: Callable[[], None] | None = None
        """Called (on the thread that saw it) for each event lost, e.g. to count it."""
        self._clock = clock
        self._cond = threading.Condition()
        self._queue: collections.deque[bytes] = collections.deque()
        self._gates: dict[str, _Gate] = {}
        self._queued = 0
        self._done = 0  # taken from the queue and put (or failed)
        self._closing = False
        self._ended = False
        self._thread: threading.Thread | None = None

    # -- the producers' side (any thread) -------------------------------------------------------
    def emit(self, kind: str, k: int | None = None, **detail: Any) -> None:
        """Queue one event `{"kind", "source", "k", "wall", ...detail}` now."""
        event = self._make(kind, k, detail)
        if event is not None:
            payload = self._encode(event)
            with self._cond:
                self._enqueue(payload)

    def limited(self, kind: str, k: int | None = None, **detail: Any) -> bool:
        """Queue the event if its kind is due, else hold it back (the latest held back goes
        out when the kind is due again, with `suppressed`); True if it was queued now."""
        event = self._make(kind, k, detail)
        if event is None:
            return False
        with self._cond:
            gate = self._gates.get(kind)
            if gate is None:
                gate = self._gates[kind] = _Gate()
            gate.held += 1
            now = self._clock()
            if self._closing or now - gate.last >= self.interval:
                self._release(gate, event, now)
                return True
            if gate.pending is None:
                self._cond.notify_all()  # the thread may have to wake earlier for it
            gate.pending = event
            return False

    def flush(self) -> None:
        """Queue the held-back events whose kind is due (the thread does so too, on its own)."""
        with self._cond:
            self._release_due(self._clock())

    # -- lifecycle --------------------------------------------------------------------------
    def start(self, put: Put) -> None:
        """Put everything queued so far and from now on through `put` (e.g. a publisher's)."""
        if self._thread is not None:
            raise RuntimeError(f"events of {self.source}: started twice")
        self._thread = threading.Thread(
            target=self._send, args=(put,), name=f"{self.source}-events", daemon=True
        )
        self._thread.start()

    def sync(self, timeout: float = DRAIN_S) -> bool:
        """Wait until every event queued so far has been put; False if not within `timeout`
        (e.g. the `done` of a run, on the wire before the run's end is announced otherwise)."""
        with self._cond:
            target = self._queued
            return self._cond.wait_for(lambda: self._done >= target, timeout)

    def close(self, timeout: float = DRAIN_S) -> bool:
        """Queue what is held back, put everything queued, stop the thread; True if all went
        out within `timeout` (a link blocked for longer keeps the rest, and the thread ends
        with the process). Idempotent."""
        with self._cond:
            for gate in self._gates.values():
                if gate.pending is not None:
                    self._release(gate, gate.pending, self._clock())
            self._closing = True
            self._cond.notify_all()
        thread = self._thread
        if thread is None:
            with self._cond:
                return not self._queue
        thread.join(timeout)
        return not thread.is_alive()

    # -- internals ----------------------------------------------------------------------------
    def _make(self, kind: str, k: object, detail: dict[str, Any]) -> Event | None:
        step, detail = clean(k, detail)
        try:
            return make_event(kind, self.source, step, **detail)
        except CodecError:
            self._lost()
            return None

    def _encode(self, event: Event) -> bytes | None:
        try:
            return encode_obj(event)
        except CodecError:
            self._lost()
            return None

    def _enqueue(self, payload: bytes | None) -> None:
        """With the lock held: one encoded event at the end of the queue."""
        if payload is None:
            return
        if self._ended:
            self._lost()
            return
        self._queue.append(payload)
        self._queued += 1
        self._cond.notify_all()

    def _release(self, gate: _Gate, event: Event, now: float) -> None:
        """With the lock held: `event` goes out for its kind, carrying the count held back."""
        event["suppressed"] = gate.held - 1
        gate.held = 0
        gate.pending = None
        gate.last = now
        self._enqueue(self._encode(event))

    def _release_due(self, now: float) -> None:
        for gate in self._gates.values():
            if gate.pending is not None and now - gate.last >= self.interval:
                self._release(gate, gate.pending, now)

    def _wait(self) -> float | None:
        """With the lock held: how long until the first held-back event is due (None: none)."""
        due = [g.last + self.interval for g in self._gates.values() if g.pending is not None]
        return max(min(due) - self._clock(), 0.001) if due else None

    def _send(self, put: Put) -> None:
        background()  # off the step path: normal priority under real time
        while True:
            with self._cond:
                while True:
                    self._release_due(self._clock())
                    if self._queue or self._closing:
                        break
                    self._cond.wait(self._wait())
                batch = list(self._queue)
                self._queue.clear()
                if not batch:  # closing, and everything is out
                    self._ended = True
                    return
            for payload in batch:
                try:
                    put(payload)
                except Exception:  # a report lost is counted; it must not end the stream
                    self._lost()
            with self._cond:
                self._done += len(batch)
                self._cond.notify_all()

    def _lost(self) -> None:
        with self._cond:  # re-entrant: also called with it held
            self.errors += 1
        hook = self.on_error
        if hook is not None:
            hook()
