"""Rate-limited station events: a flood of bad input must not become a flood on the mesh.

The first event of a kind goes out at once; later ones of the same kind at most once per
interval, each carrying `suppressed`, the number held back since the last one sent, so every
occurrence is still accounted for. The last held-back event goes out on `flush()`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

EVENT_INTERVAL = 0.1
"""Repeated events of one kind (clamp, malformed, refused) go out at most this often (s)."""

Event = dict[str, Any]


class _Gate:
    __slots__ = ("last", "pending", "suppressed")

    def __init__(self) -> None:
        self.last = -math.inf
        self.suppressed = 0
        self.pending: Event | None = None


class EventGate:
    """Sends events through `send`, limiting each kind to one per `interval` of `clock`."""

    def __init__(
        self,
        send: Callable[[Event], None],
        clock: Callable[[], float],
        interval: float = EVENT_INTERVAL,
    ) -> None:
        self._send = send
        self._clock = clock
        self.interval = interval
        self._gates: dict[str, _Gate] = {}

    def limited(self, kind: str, event: Event) -> bool:
        """Send `event` now if its kind is due, else hold it back; True if it went out now."""
        gate = self._gates.get(kind)
        if gate is None:
            gate = self._gates[kind] = _Gate()
        now = self._clock()
        gate.suppressed += 1
        if now - gate.last >= self.interval:
            event["suppressed"] = gate.suppressed - 1
            gate.suppressed = 0
            gate.pending = None
            gate.last = now
            self._send(event)
            return True
        gate.pending = event
        return False

    def flush(self) -> None:
        """Send the held-back events whose interval has passed."""
        now = self._clock()
        for gate in self._gates.values():
            if gate.pending is not None and now - gate.last >= self.interval:
                event, gate.pending = gate.pending, None
                event["suppressed"] = gate.suppressed - 1
                gate.suppressed = 0
                gate.last = now
                self._send(event)
