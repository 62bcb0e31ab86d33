"""A TCP relay that makes a long, imperfect link on one host: delay, jitter, loss, a bandwidth
cap, cuts and flapping, in each direction.

Labs are tens to thousands of kilometres apart; tests and benchmarks here run on loopback or in
network namespaces whose kernel has no netem. Put this relay between a client and the router
(client -> relay -> router), or between two sites' routers, and each direction gets the
`LinkFaults` of `hilmesh.mesh.linkfaults` (what they mean for a TCP-carried Zenoh link is said
there: a lost segment is a late burst, never a hole), with order kept (one FIFO per direction,
released in arrival order) and bounded memory (a reader stops reading once `max_buffer` bytes
wait, so TCP flow control pushes back on the sender).

`cut()` takes the link down until `restore()`: by default it drops every connection (what is
held is dropped and counted) and refuses new ones, as a link whose router resets them; with
`hold=True` it goes silent instead (nothing read or passed on, new connections refused), as a
WAN whose packets vanish: Zenoh then finds the link dead when its lease runs out. Flapping
(`LinkFaults.flap_every`) cuts by itself on a schedule. Every cut is kept in `outages` with its
wall-clock start and end.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import TracebackType

from hilmesh.mesh.linkfaults import LinkFaults

MAX_BUFFER = 4 << 20
"""Bytes held per direction before the relay stops reading from the sender."""
_CHUNK = 65536


@dataclass
class Outage:
    """One cut of the link: wall-clock start and end (s since the epoch; None while down)."""

    start: float
    end: float | None = None
    dropped_bytes: int = 0


def _nodelay(sock: socket.socket) -> None:
    # Nagle would add its own, variable delay on top of ours.
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class _Pipe:
    """One direction of one connection: a reader thread fills a FIFO, a writer releases it."""

    def __init__(
        self, link: _Link, src: socket.socket, dst: socket.socket, up: bool, name: str
    ) -> None:
        self.link = link
        self.relay = link.relay
        self.src, self.dst = src, dst
        self.up = up
        self.shaper = self.relay.faults.shaper(link.n, up)
        self.fifo: deque[tuple[float, bytes]] = deque()
        self.buffered = 0
        self.eof = False
        self.broken = False
        self.cond = threading.Condition()
        self.threads = [
            threading.Thread(target=self._read, name=f"relay-r-{name}", daemon=True),
            threading.Thread(target=self._write, name=f"relay-w-{name}", daemon=True),
        ]

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def _read(self) -> None:
        relay = self.relay
        size = relay.faults.read_size(_CHUNK)
        try:
            while True:
                with self.cond:
                    while (self.buffered >= relay.max_buffer or relay.holding) and not self.broken:
                        self.cond.wait(0.1)
                    if self.broken:
                        return
                data = self.src.recv(size)
                if not data:
                    break
                with self.cond:
                    due = self.shaper.due(time.monotonic(), len(data))
                    self.fifo.append((due, data))
                    self.buffered += len(data)
                    self.cond.notify_all()
        except OSError:
            pass
        with self.cond:
            self.eof = True
            self.cond.notify_all()

    def _write(self) -> None:
        try:
            while True:
                with self.cond:
                    while (
                        (not self.fifo and not self.eof) or self.relay.holding
                    ) and not self.broken:
                        self.cond.wait(0.1)
                    if self.broken or (not self.fifo and self.eof):
                        break
                    due, data = self.fifo[0]
                left = due - time.monotonic()
                if left > 0:
                    time.sleep(left)
                self.dst.sendall(data)
                with self.cond:
                    self.fifo.popleft()
                    self.buffered -= len(data)
                    self.cond.notify_all()
                self.relay._count(self.up, len(data))
            if not self.broken:
                self.dst.shutdown(socket.SHUT_WR)  # pass the sender's half-close on
        except OSError:
            self.link.drop()  # the far end is gone: so is the whole connection
            return
        self.link.finished()

    def stop(self) -> int:
        """Stop both threads; the bytes still held, dropped with the connection."""
        with self.cond:
            self.broken = True
            self.cond.notify_all()
            return self.buffered

    def wake(self) -> None:
        with self.cond:
            self.cond.notify_all()

    def join(self, timeout: float) -> None:
        for t in self.threads:
            t.join(timeout)


class _Link:
    """One relayed connection: two sockets, a pipe each way; closed when both ends are done."""

    def __init__(self, relay: DelayRelay, client: socket.socket, upstream: socket.socket, n: int):
        self.relay = relay
        self.n = n
        self.sockets = (client, upstream)
        self.pipes = (
            _Pipe(self, client, upstream, True, f"{n}-up"),
            _Pipe(self, upstream, client, False, f"{n}-down"),
        )
        self._done = 0
        self._dropped = False
        self._lock = threading.Lock()

    def start(self) -> None:
        for pipe in self.pipes:
            pipe.start()

    def finished(self) -> None:
        with self._lock:
            self._done += 1
            last = self._done == 2
        if last:
            self.drop()

    def drop(self, counted: bool = True) -> None:
        """Close both ends; what the pipes still hold is dropped (counted, unless the relay
        itself is closing: a byte may be on its way out as the count is read)."""
        with self._lock:
            if self._dropped:
                return
            self._dropped = True
        held = sum(pipe.stop() for pipe in self.pipes)
        if counted:
            self.relay._dropped(held)
        for sock in self.sockets:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                sock.close()
        self.relay._forget(self)

    def join(self, timeout: float) -> None:
        for pipe in self.pipes:
            pipe.join(timeout)


class DelayRelay:
    """Forward connections from `listen` to `target`, `delay` s later in each direction (or
    with every fault of `faults`, which then gives the delay too).

    >>> with DelayRelay(("127.0.0.1", 7447), delay=0.02) as relay:
    ...     relay.endpoint("tcp")   # connect clients here instead of to the router
    """

    def __init__(
        self,
        target: tuple[str, int],
        delay: float = 0.0,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        max_buffer: int = MAX_BUFFER,
        faults: LinkFaults | None = None,
        hold: bool = False,
    ) -> None:
        if not delay >= 0:
            raise ValueError(f"delay must be >= 0 s, got {delay}")
        self.faults = faults if faults is not None else LinkFaults(delay=float(delay))
        self.target = target
        self.delay = self.faults.delay
        self.max_buffer = max_buffer
        self.hold = hold  # how the flap's cuts go down (see `cut`)
        family = socket.AF_INET6 if ":" in listen[0] else socket.AF_INET
        self._server = socket.socket(family, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(listen)
        self._server.listen(64)
        self.address: tuple[str, int] = self._server.getsockname()[:2]
        self._lock = threading.Lock()
        self._links: list[_Link] = []
        self._closed = threading.Event()
        self._down = False
        self.holding = False  # a silent cut: the pipes neither read nor pass on
        self.connections = 0
        self.refused = 0  # connections refused while the link was down
        self.bytes_up = 0  # client -> target
        self.bytes_down = 0  # target -> client
        self.dropped_bytes = 0  # held by the relay when a cut dropped their connection
        self.outages: list[Outage] = []
        self.on_change: Callable[[Outage], None] | None = None  # told at each cut and restore
        self._retransmits = 0  # of the connections already gone
        self._acceptor = threading.Thread(target=self._accept, name="relay-accept", daemon=True)
        self._flapper = threading.Thread(target=self._flap, name="relay-flap", daemon=True)

    def endpoint(self, proto: str = "tcp") -> str:
        """The Zenoh endpoint of the relay (`tcp/host:port` or `tls/host:port`)."""
        host, port = self.address
        return f"{proto}/{f'[{host}]' if ':' in host else host}:{port}"

    @property
    def open_links(self) -> int:
        with self._lock:
            return len(self._links)

    @property
    def down(self) -> bool:
        return self._down

    @property
    def retransmits(self) -> int:
        """Chunks held for a lost segment's retransmission, over every connection."""
        with self._lock:
            links = list(self._links)
            gone = self._retransmits
        return gone + sum(pipe.shaper.retransmits for link in links for pipe in link.pipes)

    def held(self) -> int:
        """Bytes waiting in the relay now (both directions of every connection)."""
        with self._lock:
            links = list(self._links)
        return sum(pipe.buffered for link in links for pipe in link.pipes)

    def start(self) -> DelayRelay:
        self._acceptor.start()
        if self.faults.flap_every is not None:
            self._flapper.start()
        return self

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._server.accept()
            except OSError:
                if self._closed.is_set():
                    return
                continue
            if self._down:
                client.close()
                with self._lock:
                    self.refused += 1
                continue
            try:
                upstream = socket.create_connection(self.target, timeout=5.0)
                upstream.settimeout(None)
            except OSError:
                client.close()  # the target is down: refuse, as the target itself would
                continue
            _nodelay(client)
            _nodelay(upstream)
            with self._lock:
                self.connections += 1
                link = _Link(self, client, upstream, self.connections)
                self._links.append(link)
            link.start()

    def _flap(self) -> None:
        """Cut and restore on the flap's schedule, until it ends or the relay closes."""
        t0 = time.monotonic()
        while True:
            down, until = self.faults.flap_at(time.monotonic() - t0)
            if down and not self._down:
                self.cut(hold=self.hold)
            elif not down and self._down:
                self.restore()
            if until is None or self._closed.wait(max(0.0, t0 + until - time.monotonic())):
                return

    def _count(self, up: bool, n: int) -> None:
        with self._lock:
            if up:
                self.bytes_up += n
            else:
                self.bytes_down += n

    def _dropped(self, n: int) -> None:
        if n <= 0:
            return
        with self._lock:
            self.dropped_bytes += n
            if self.outages and self.outages[-1].end is None:
                self.outages[-1].dropped_bytes += n

    def _forget(self, link: _Link) -> None:
        with self._lock:
            if link in self._links:
                self._links.remove(link)
                self._retransmits += sum(pipe.shaper.retransmits for pipe in link.pipes)

    def cut(self, hold: bool = False) -> None:
        """Take the link down until `restore()`: drop every connection (what is held with them,
        counted in `dropped_bytes`), or with `hold` keep them, silent; refuse new ones."""
        with self._lock:
            if self._down or self._closed.is_set():
                return
            self._down = True
            self.holding = hold
            self.outages.append(Outage(time.time()))
            links = list(self._links)
        if not hold:
            for link in links:
                link.drop()
        self._told()

    def restore(self) -> None:
        """The link is back: held connections pass on what waits, new ones are taken."""
        with self._lock:
            if not self._down:
                return
            self._down = False
            self.holding = False
            self.outages[-1].end = time.time()
            links = list(self._links)
        for link in links:
            for pipe in link.pipes:
                pipe.wake()
        self._told()

    def _told(self) -> None:
        if self.on_change is not None:
            self.on_change(replace(self.outages[-1]))

    def close(self, timeout: float = 2.0) -> None:
        """Stop accepting, drop every connection and join every thread (what is dropped here is
        not a fault's: `dropped_bytes` counts what cuts drop)."""
        self._closed.set()
        self.holding = False
        with contextlib.suppress(OSError):
            self._server.shutdown(socket.SHUT_RDWR)
        self._server.close()
        with self._lock:
            links = list(self._links)
        for link in links:
            link.drop(counted=False)
        for thread in (self._acceptor, self._flapper):
            if thread.is_alive():
                thread.join(timeout)
        for link in links:
            link.join(timeout)

    def __enter__(self) -> DelayRelay:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
