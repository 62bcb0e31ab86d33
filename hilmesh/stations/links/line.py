"""LineLink: the one query loop every line-based link shares, written once.

As python-can's `BusABC` writes receive-with-filtering once around `_recv_internal`, the base
writes the contract of a line exchange once: a minimum spacing between lines, the line flushed
before each query so a late reply can never answer the next question, a timed-out query
repeated (as `retry` when given: the part of a compound line that is safe to repeat),
`max_timeouts` consecutive timeouts making the instrument frozen, late replies drained after a
timeout, and a reply that is not printable ASCII counted as garbage. A link gives only its
wire: `_write` (one framed line), `_read` (one reply, None on a timeout), and optionally
`_flush` (drop what is waiting) and `_unframe` (strip a frame's start byte). Adding an
instrument that talks in lines means subclassing a driver and, for a new kind of port, this.
"""

from __future__ import annotations

import abc
import time

from hilmesh.stations.errors import DriverError

MAX_QUIET = 64
"""Lines read and dropped while waiting for silence before the instrument counts as babbling."""


class LineLink(abc.ABC):
    """Lines to one instrument: `send` a line, `query` a line and read its one reply."""

    def __init__(
        self, terminator: str, timeout: float, spacing: float, max_timeouts: int, where: str
    ) -> None:
        self.end = terminator.encode()
        self.timeout = timeout
        self.spacing = spacing
        self.max_timeouts = max_timeouts
        self.where = where
        self.sent = self.queries = self.timeouts = self.garbage = 0
        self._consecutive = 0
        self._last = 0.0

    # -- the wire, per link ---------------------------------------------------------------------
    @abc.abstractmethod
    def _write(self, line: bytes) -> None:
        """Write one line (without its terminator) with the link's framing; LinkDown if the
        port is dead."""

    @abc.abstractmethod
    def _read(self) -> bytes | None:
        """One reply without its terminator, or None when none came within the timeout;
        LinkDown if the port is dead."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the port; never raises."""

    def _flush(self) -> None:
        """Drop what waits on the line before a query (default: nothing to drop)."""
        return None

    def _unframe(self, reply: bytes) -> bytes:
        """A reply without the frame's leading bytes (default: as it is)."""
        return reply

    # -- written once ---------------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "queries": self.queries,
            "timeouts": self.timeouts,
            "garbage": self.garbage,
        }

    def send(self, line: str) -> None:
        if self.spacing > 0:
            wait = self._last + self.spacing - time.monotonic()
            if wait > 0:
                time.sleep(wait)  # real units drop commands that come too close together
        self._write(line.encode("ascii"))
        self.sent += 1
        self._last = time.monotonic()

    def query(self, line: str, retry: str | None = None) -> str:
        """Send a line and read its one reply line. After a timeout the query is repeated,
        as `retry` when given (the part of a compound line that is safe to repeat)."""
        self.queries += 1
        if self._consecutive:
            self._quiet()  # the last query timed out: its reply may still be on its way
        while True:
            self._flush()
            self.send(line)
            reply = self._read()
            self._last = time.monotonic()
            if reply is not None:
                break
            self.timeouts += 1
            self._consecutive += 1
            if self._consecutive >= self.max_timeouts:
                raise DriverError(
                    f"{self.where}: no reply to {line!r}: {self._consecutive} "
                    f"consecutive timeouts of {self.timeout:g} s (frozen?)"
                )
            if retry is not None:
                line = retry
        if self._consecutive:
            self._consecutive = 0
            self._quiet()  # late replies to the repeated attempts of this same query
        reply = self._unframe(reply)
        try:
            text = reply.decode("ascii")
        except UnicodeDecodeError:
            text = ""
        if not text.isprintable() or not text:
            self.garbage += 1
            raise DriverError(f"{self.where}: garbage reply to {line!r}: {reply[:60]!r}")
        return text

    def _quiet(self) -> None:
        """Read and drop lines until the instrument stays silent for one timeout."""
        for _ in range(MAX_QUIET):
            if self._read() is None:
                return
        self.garbage += 1
        raise DriverError(f"{self.where}: the instrument does not stop talking")
