"""EventStream, pure logic: a hand-driven clock and a list for the mesh (rate limits, the counts
held back, flush, order across threads, the drain at close)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from hilmesh.mesh.codec import decode_obj
from hilmesh.mesh.events import INTERVAL_S, EventStream

Event = dict[str, Any]


class Wire:
    """The fake put: decodes what the stream's thread puts, and knows which thread put it."""

    def __init__(self) -> None:
        self.events: list[Event] = []
        self.threads: set[str] = set()

    def put(self, payload: bytes) -> None:
        self.threads.add(threading.current_thread().name)
        self.events.append(decode_obj(payload))

    def kinds(self) -> list[str]:
        return [e["kind"] for e in self.events]


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def started(clock: Callable[[], float] | None = None) -> tuple[EventStream, Wire]:
    wire = Wire()
    stream = EventStream("cycler", clock=clock or Clock())
    stream.start(wire.put)
    return stream, wire


def until(cond: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "condition not met"
        time.sleep(0.005)


def test_an_event_carries_kind_source_step_wall_and_its_detail() -> None:
    stream, wire = started()
    stream.emit("armed", 3, state="armed")
    stream.emit("marker", -1, text="x", value=math.nan, worst=math.inf, n=2)
    assert stream.close()
    first, second = wire.events
    assert first["kind"] == "armed" and first["source"] == "cycler" and first["k"] == 3
    assert first["state"] == "armed" and isinstance(first["wall"], float)
    assert "suppressed" not in first  # only rate-limited events carry a count
    assert second["k"] is None and second["value"] is None and second["worst"] is None
    assert second["n"] == 2 and second["text"] == "x"
    assert wire.threads == {"cycler-events"}  # put by the stream's own thread


def test_repeats_of_a_kind_go_out_once_per_interval_with_the_count_held_back() -> None:
    clock = Clock()
    stream, wire = started(clock)
    assert stream.limited("clamp", 0, n=0)  # the first goes out at once
    clock.now = INTERVAL_S / 2
    assert not stream.limited("clamp", 1, n=1)
    assert not stream.limited("clamp", 2, n=2)
    assert stream.limited("malformed", None)  # kinds are limited apart
    assert stream.sync()
    assert [(e["kind"], e["suppressed"]) for e in wire.events] == [("clamp", 0), ("malformed", 0)]
    clock.now = INTERVAL_S
    stream.flush()
    assert stream.sync()
    last = wire.events[-1]
    assert (last["kind"], last["k"], last["n"], last["suppressed"]) == ("clamp", 2, 2, 1)
    stream.close()


def test_every_occurrence_is_accounted_for_and_the_last_held_back_goes_out_at_close() -> None:
    clock = Clock()
    stream, wire = started(clock)
    for i in range(1000):
        clock.now = i * 0.001  # 1 kHz of bad input for 1 s
        stream.limited("malformed", i)
    assert stream.close()
    sent = wire.events
    assert sum(1 + e["suppressed"] for e in sent) == 1000
    assert len(sent) <= 1 + 1.0 / INTERVAL_S + 1
    assert sent[-1]["k"] == 999  # held back at the end, flushed at close


def test_a_held_back_event_goes_out_by_itself_once_its_kind_is_due() -> None:
    clock = Clock()
    stream, wire = started(clock)
    stream.limited("refused", 0)
    stream.limited("refused", 1)
    until(lambda: len(wire.events) == 1)
    time.sleep(3 * INTERVAL_S)  # the clock stands still: nothing is due yet
    assert len(wire.events) == 1
    clock.now = INTERVAL_S
    until(lambda: len(wire.events) == 2)  # no flush(), no new event: the thread sends it
    assert wire.events[1]["k"] == 1 and wire.events[1]["suppressed"] == 0
    stream.close()


def test_events_queued_before_start_go_out_first_in_order() -> None:
    wire = Wire()
    stream = EventStream("coordinator")
    stream.emit("run_start")
    stream.emit("attached", binding="battery")
    stream.start(wire.put)
    stream.emit("run_end")
    assert stream.close()
    assert wire.kinds() == ["run_start", "attached", "run_end"]


def test_order_is_kept_per_thread_and_in_the_order_of_queueing() -> None:
    stream, wire = started()
    order: list[tuple[int, int]] = []
    lock = threading.Lock()

    def producer(t: int) -> None:
        for i in range(300):
            with lock:  # the order of queueing, as the producers saw it
                stream.emit("tick", i, thread=t)
                order.append((t, i))

    threads = [threading.Thread(target=producer, args=(t,)) for t in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert stream.close()
    assert [(e["thread"], e["k"]) for e in wire.events] == order
    assert len(order) == 1200


def test_close_drains_what_is_queued_behind_a_slow_link() -> None:
    release = threading.Event()
    wire = Wire()

    def slow(payload: bytes) -> None:
        release.wait(10)
        wire.put(payload)

    stream = EventStream("simhost")
    stream.start(slow)
    for i in range(50):
        stream.emit("progress", i)
    threading.Timer(0.2, release.set).start()
    assert stream.close(timeout=10)
    assert [e["k"] for e in wire.events] == list(range(50))


def test_close_returns_within_its_bound_when_the_link_never_takes_the_event() -> None:
    blocked = threading.Event()
    stream = EventStream("recorder")
    stream.start(lambda payload: blocked.wait(30))
    stream.emit("recording_end")
    assert stream.close(timeout=0.2) is False  # the bound, not a hang
    assert not stream.sync(timeout=0.05)
    blocked.set()


def test_a_failed_put_is_counted_and_the_stream_goes_on() -> None:
    wire = Wire()
    lost: list[int] = []

    def flaky(payload: bytes) -> None:
        if decode_obj(payload)["kind"] == "bad":
            raise RuntimeError("link down")
        wire.put(payload)

    stream = EventStream("cycler")
    stream.on_error = lambda: lost.append(1)
    stream.start(flaky)
    stream.emit("bad")
    stream.emit("good")
    stream.emit("big", blob="x" * 10_000_000)  # beyond the codec's limit: lost, counted
    assert stream.close()
    assert wire.kinds() == ["good"] and stream.errors == 2 and len(lost) == 2


def test_an_event_after_close_is_counted_not_queued_forever() -> None:
    stream, wire = started()
    assert stream.close()
    stream.emit("late")
    assert stream.limited("late_limited")  # closing: nothing is held back any more
    assert wire.events == [] and stream.errors == 2
    assert stream.close()  # idempotent


def test_a_stream_cannot_be_started_twice() -> None:
    stream, _ = started()
    with pytest.raises(RuntimeError):
        stream.start(lambda payload: None)
    stream.close()
