"""Both directions of a CAN node on python-can: an Outbox of periodic frames, an Inbox of frames
received, checked and decoded. The driver and the simulated devices are each one of each.

Outbox: one python-can periodic send task per message (`bus.send_periodic` with a modifier
callback), so frames keep their cycle time whatever the step loop does; the callback encodes the
message's current values with the next alive counter and its checksum just before each send,
and notes which values (`generation`) went out when.

Inbox: a python-can Listener (run by a Notifier thread). A frame with a wrong checksum or an
alive counter that did not advance is counted and dropped; `bad_limit` of them in a row on one
message latch a fault. Error frames (socketcan's bus-off and error-passive) and interface
errors latch a fault with one line. Good frames update the latest value of each mapped signal
with its arrival time; waiters are woken.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import can

from hilmesh.stations.drivers.can.frames import STALE_COUNTER, WRONG_CHECKSUM, FrameCodec

log = logging.getLogger(__name__)

CAN_ERR_CRTL, CAN_ERR_BUSOFF = 0x04, 0x40  # socketcan error frame classes (linux/can/error.h)
CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20  # RX / TX error passive, in data[1]


def error_frame_problem(msg: can.Message) -> str | None:
    """What a socketcan error frame reports that stops the bus: bus-off or error-passive."""
    if msg.arbitration_id & CAN_ERR_BUSOFF:
        return "bus off"
    if (
        msg.arbitration_id & CAN_ERR_CRTL
        and len(msg.data) > 1
        and msg.data[1] & CAN_ERR_CRTL_PASSIVE
    ):
        return "error passive"
    return None


def first_line(exc: BaseException) -> str:
    """An exception's message without what follows its first line (python-can's socketcand
    client puts a whole traceback into its errors' text)."""
    text = str(exc).split("Traceback (most recent call last)", 1)[0].strip()
    return text.splitlines()[0].strip() if text else type(exc).__name__


class Outbox:
    """Periodic frames of several messages on one bus, values swapped in under one lock."""

    def __init__(
        self,
        bus: can.BusABC,
        codecs: Mapping[str, FrameCodec],
        values: Mapping[str, dict[str, float]],
        lock: threading.Condition,
        before_send: Callable[[str, dict[str, float]], None] | None = None,
    ) -> None:
        self.bus = bus
        self.codecs = codecs
        self.values = {name: dict(v) for name, v in values.items()}
        self.lock = lock
        self.before_send = before_send  # a device fills in its outputs at send time
        self.generation = 0
        self.sent: dict[str, tuple[int, float, int]] = {}  # message -> (generation, first sent,
        # the alive counter of that first frame)
        self.frames = 0
        self.errors: list[str] = []
        self.tasks: dict[str, Any] = {}

    def start(self) -> None:
        for name, codec in self.codecs.items():
            with self.lock:
                frame = codec.frame(self._values(name))
            task = self.bus.send_periodic(
                frame, codec.mapped.cycle, modifier_callback=self._callback(name)
            )
            if hasattr(task, "on_error"):  # python-can's thread: a failed send ends it quietly
                task.on_error = self._send_failed(name)
            self.tasks[name] = task

    def update(self, changes: Mapping[str, Mapping[str, float]]) -> int:
        """New values for some signals of some messages (caller holds no lock); the generation
        that carries them."""
        with self.lock:
            for name, values in changes.items():
                self.values[name].update(values)
            self.generation += 1
            return self.generation

    def alive(self) -> bool:
        """Every periodic task still runs (a failed send stops python-can's thread)."""
        for task in self.tasks.values():
            thread = getattr(task, "thread", None)
            if thread is not None and not thread.is_alive():
                return False
        return True

    def stop(self) -> None:
        for task in self.tasks.values():
            try:
                task.stop()
            except Exception as exc:  # stopping is best effort: the bus shutdown stops them too
                log.debug("periodic task stop: %s", exc)
        self.tasks.clear()

    def _send_failed(self, name: str) -> Callable[[Exception], bool]:
        def failed(exc: Exception) -> bool:
            if len(self.errors) < 10:
                self.errors.append(f"{name}: {type(exc).__name__}: {first_line(exc)}")
            return False  # the task stops; `alive()` tells, `errors` says why

        return failed

    def _values(self, name: str) -> dict[str, float]:
        values = self.values[name]
        if self.before_send is not None:
            self.before_send(name, values)
        return values

    def _callback(self, name: str) -> Callable[[can.Message], None]:
        codec = self.codecs[name]

        def refresh(msg: can.Message) -> None:
            try:
                with self.lock:
                    counter = codec.counter
                    data = codec.encode(self._values(name))
                    last = self.sent.get(name)
                    if last is None or last[0] != self.generation:  # first with these values
                        self.sent[name] = (self.generation, time.monotonic(), counter)
                    self.frames += 1
                    self.lock.notify_all()
                msg.data[:] = data
            except Exception as exc:  # never let the send thread die of a bad value
                if len(self.errors) < 10:
                    self.errors.append(f"{name}: {type(exc).__name__}: {exc}")

        return refresh


class Inbox(can.Listener):
    """Received frames of the mapped messages: checked, counted, decoded, latest values kept."""

    def __init__(
        self,
        codecs: Iterable[FrameCodec],
        bad_limit: int,
        lock: threading.Condition,
        on_frame: Callable[[str, dict[str, Any], float], None] | None = None,
    ) -> None:
        self.by_id = {(c.mapped.frame_id, c.mapped.extended): c for c in codecs}
        self.bad_limit = bad_limit
        self.lock = lock
        self.on_frame = on_frame  # called under the lock with (message, decoded, time)
        self.values: dict[str, tuple[float, float]] = {}  # signal -> (SI value, arrival)
        self.arrived: dict[str, float] = {}  # message -> arrival of its last good frame
        self.decoded: dict[str, dict[str, Any]] = {}  # message -> its last good frame's values
        self.counters = {"frames": 0, WRONG_CHECKSUM: 0, STALE_COUNTER: 0, "error_frames": 0}
        self.in_a_row: dict[str, int] = {}
        self.fault: str | None = None

    def latch(self, problem: str) -> None:
        """The first problem wins; it stays until `clear()` (an operator's reset)."""
        with self.lock:
            if self.fault is None:
                self.fault = problem
                log.error("CAN: %s", problem)
            self.lock.notify_all()

    def clear(self) -> None:
        with self.lock:
            self.fault = None
            self.in_a_row.clear()
            for codec in self.by_id.values():
                codec.last_counter = None

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            with self.lock:
                self.counters["error_frames"] += 1
            problem = error_frame_problem(msg)
            if problem is not None:
                self.latch(f"CAN {problem} (error frame 0x{msg.arbitration_id:X})")
            return
        codec = self.by_id.get((msg.arbitration_id, msg.is_extended_id))
        if codec is None:
            return  # our own frames looped back, or traffic we do not map
        name = codec.mapped.name
        now = time.monotonic()
        with self.lock:
            self.counters["frames"] += 1
            problem, decoded = codec.check(bytes(msg.data))
            if problem is not None:
                self.counters[problem] += 1
                run = self.in_a_row[name] = self.in_a_row.get(name, 0) + 1
                if run >= self.bad_limit and self.fault is None:
                    self.fault = f"{run} frames of {name} in a row with a {problem}"
                    log.error("CAN: %s", self.fault)
                    self.lock.notify_all()
                return
            self.in_a_row[name] = 0
            self.arrived[name] = now
            self.decoded[name] = decoded
            for sig in codec.mapped.signals:
                if sig.dbc in decoded:
                    self.values[sig.name] = (float(decoded[sig.dbc]) * sig.factor, now)
            if self.on_frame is not None:
                self.on_frame(name, decoded, now)
            self.lock.notify_all()

    def on_error(self, exc: Exception) -> None:
        self.latch(f"CAN interface error: {type(exc).__name__}: {first_line(exc)}")
        time.sleep(0.01)  # a dead interface raises on every read: do not spin

    def stop(self) -> None:
        return None
