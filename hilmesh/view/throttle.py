"""Display decimation: at most `rate` frames a second per topic, the rest counted and dropped.

Zenoh calls `offer` from its own threads for every sample; `offer` only compares a clock and
keeps a reference, so a display that falls behind never holds up the transport (and so never
the step path). The display loop `take`s the latest frame of each topic; a frame replaced before
it was taken is counted as dropped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any


class Throttle:
    """Latest-frame slots per topic with a minimum interval between accepted frames."""

    def __init__(self, rate: float, clock: Callable[[], float] = time.monotonic) -> None:
        if rate < 0:
            raise ValueError(f"rate must be >= 0, got {rate}")
        self.interval = 1.0 / rate if rate > 0 else 0.0
        self._clock = clock
        self._due: dict[str, float] = {}
        self._slots: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self.offered = 0
        self.decimated = 0  # not shown because of --rate (display only; the recording has all)
        self.dropped = 0  # accepted but replaced before the display took it
        self.taken = 0

    def offer(self, topic: str, frame: Any) -> bool:
        """Keep `frame` for display if its topic is due; True when kept."""
        now = self._clock()
        self.offered += 1  # counters under the GIL only: a lost increment is harmless
        if now < self._due.get(topic, 0.0):  # the common case: no lock, no copy
            self.decimated += 1
            return False
        with self._lock:
            self._due[topic] = now + self.interval
            if topic in self._slots:
                self.dropped += 1
            self._slots[topic] = frame
        self._ready.set()
        return True

    def take(self) -> dict[str, Any]:
        """The frames waiting, by topic; the slots are emptied."""
        with self._lock:
            slots, self._slots = self._slots, {}
            self._ready.clear()
            self.taken += len(slots)
        return slots

    def wait(self, timeout: float) -> bool:
        """Until a frame is waiting or `timeout` s have passed."""
        return self._ready.wait(timeout)

    def counters(self) -> dict[str, int]:
        with self._lock:
            return {
                "offered": self.offered,
                "decimated": self.decimated,
                "dropped": self.dropped,
                "shown": self.taken,
            }
