"""The device's states as the CAN driver walks them: the enable handshake (each state requested
and read back from the status message), the safe frame sequence, the operator's fault reset.
A mixin of CanDriver, which owns the bus, the Inbox and the Outbox these methods use."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from hilmesh.stations.drivers import DriverError
from hilmesh.stations.drivers.can.bus import Inbox, Outbox
from hilmesh.stations.drivers.can.mapping import CanMap


class DeviceStates:
    """Handshake, safe state and fault reset over a driver's Inbox and Outbox."""

    url: str
    map: CanMap
    lock: threading.Condition
    inbox: Inbox | None
    outbox: Outbox | None
    bus: Any
    status: int | None
    running: bool
    handshake_timeout: float
    interface: str
    channel: str | None
    safe_errors: list[str]
    _safe_failed: Callable[[str], None]  # Driver's

    def _connect(self) -> None:
        raise NotImplementedError

    def _shutdown(self) -> None:
        raise NotImplementedError

    def _enable(self) -> None:
        hs = self.map.handshake
        if hs is not None:
            for state in hs.sequence[1:]:
                self._request(state)
                self._await_state(state, "enable")
        self.running = True

    def _request(self, state: int) -> None:
        hs = self.map.handshake
        assert hs is not None and self.outbox is not None
        self.outbox.update({hs.request[0]: {hs.request[1]: state}})

    def _await_state(self, state: int, why: str) -> None:
        hs = self.map.handshake
        assert hs is not None
        self._await(lambda: self.status == state, f"{hs.status[0]} {hs.name(state)} ({why})")

    def _await(self, condition: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + self.handshake_timeout
        with self.lock:
            while not condition():
                assert self.inbox is not None
                if self.inbox.fault is not None:
                    raise DriverError(f"{self.url}: {self.inbox.fault}")
                left = deadline - time.monotonic()
                if left <= 0:
                    seen = self._state_text()
                    raise DriverError(
                        f"{self.url}: no {what} within {self.handshake_timeout:g} s ({seen})"
                    )
                self.lock.wait(left)

    def _state_text(self) -> str:
        hs = self.map.handshake
        if self.status is None or hs is None:
            frames = self.inbox.counters["frames"] if self.inbox else 0
            return f"{frames} frames received on {self.interface} {self.channel}"
        return f"device state {hs.name(self.status)}"

    def _on_frame(self, message: str, decoded: dict[str, Any], now: float) -> None:
        """Inbox callback (under the lock): state and fault of the device."""
        hs, faults = self.map.handshake, self.map.faults
        assert self.inbox is not None
        if hs is not None and message == hs.status[0]:
            self.status = int(decoded[hs.status[1]])
            if self.status in hs.fault and self.inbox.fault is None:
                self.inbox.fault = (
                    f"device reports state {hs.name(self.status)}; an operator must reset it"
                )
        active = faults is not None and message == faults.message and decoded.get(faults.active)
        if faults is not None and active and self.inbox.fault is None:
            code = int(decoded.get(faults.code, 0)) if faults.code else 0
            name = faults.names.get(code, str(code))
            self.inbox.fault = f"device fault {name} ({faults.message}); an operator must reset it"

    def safe(self) -> None:
        """The map's safe frames in order, each held, states read back; never raises."""
        self.running = False
        if self.outbox is None:
            return
        steps = self.map.safe
        for i, step in enumerate(steps):
            changes: dict[str, dict[str, float]] = {}
            for (message, signal), value in step.values.items():
                changes.setdefault(message, {})[signal] = value
            self.outbox.update(changes)
            if step.hold:
                time.sleep(step.hold)
            if step.until is not None:
                try:
                    self._await_state(step.until, "safe state")
                except Exception as exc:
                    self._safe_failed(f"safe step {i}: {exc}")
        hs = self.map.handshake
        if hs is not None and not steps:
            self._request(hs.sequence[0])

    def reset_fault(self) -> None:
        """An operator's reset: the map's reset signal held for three command cycles with the
        standby request (on a bus of its own when the driver is closed), then standby read back
        and the latched fault cleared."""
        faults, hs = self.map.faults, self.map.handshake
        if faults is None or faults.reset is None:
            return  # nothing to pulse: `open()` says whether the device still reports a fault
        was_open = self.bus is not None
        if not was_open:
            self._connect()
        assert self.outbox is not None and self.inbox is not None
        try:
            message, signal = faults.reset
            if hs is not None:
                self._request(hs.sequence[0])
            self.outbox.update({message: {signal: 1}})
            time.sleep(3 * self.map.commands[message].cycle)
            self.outbox.update({message: {signal: 0}})
            time.sleep(self.map.commands[message].cycle)
            self.inbox.clear()
            with self.lock:
                self.status = None
            if hs is not None:
                self._await_state(hs.sequence[0], "fault reset")
        finally:
            if not was_open:
                self._shutdown()
