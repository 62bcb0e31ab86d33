"""LineLink: a link that gives only its wire (_write, _read) gets the whole query loop."""

from __future__ import annotations

import pytest

from hilmesh.stations.errors import DriverError
from hilmesh.stations.links.line import LineLink


class Scripted(LineLink):
    """Replies from a script: None is a timeout; every write is recorded."""

    def __init__(self, replies: list[bytes | None], max_timeouts: int = 3) -> None:
        super().__init__("\n", 0.01, 0.0, max_timeouts, "scripted")
        self.replies = replies
        self.written: list[bytes] = []

    def _write(self, line: bytes) -> None:
        self.written.append(line)

    def _read(self) -> bytes | None:
        return self.replies.pop(0) if self.replies else None

    def close(self) -> None:
        return None


def test_a_timeout_repeats_the_retry_part_and_drains_late_replies() -> None:
    link = Scripted([None, b"1.5", None])  # timeout, the answer, then silence (drained)
    assert link.query("SET 1;:GET?", retry="GET?") == "1.5"
    assert link.written == [b"SET 1;:GET?", b"GET?"]
    assert link.counters() == {"sent": 2, "queries": 1, "timeouts": 1, "garbage": 0}


def test_consecutive_timeouts_make_the_instrument_frozen() -> None:
    link = Scripted([None, None], max_timeouts=2)
    with pytest.raises(DriverError, match="2 consecutive timeouts"):
        link.query("X?")


def test_garbage_is_counted_and_refused() -> None:
    link = Scripted([b"\xff\x00"])
    with pytest.raises(DriverError, match="garbage reply"):
        link.query("X?")
    assert link.garbage == 1
