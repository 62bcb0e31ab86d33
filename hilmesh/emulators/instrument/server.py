"""Line servers for the simulated instrument: a pty (serial) and a TCP port (SCPI raw socket).

One select loop serves every endpoint and the instrument's timers, so the instrument state has
one owner and no locks. A pty ignores the baud rate, so wire time is emulated by sleeping ten
bit times per byte. The simulator keeps the pty's slave side open
itself so a client may close and reopen the port; when the simulator dies the kernel hangs the
slave up and the client's pyserial raises at once, as with an unplugged USB adapter.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import time
import tty
from typing import Any, Protocol, TextIO


class Device(Protocol):
    """What a server serves: the SCPI Instrument or the AK dyno."""

    def handle(self, line: str) -> str | None: ...

    def poll(self) -> float | None: ...

    def push_error(self, code: int, message: str) -> None: ...

    @property
    def events(self) -> list[str]:
        """Things that happened without a command (trips), for the trace; the server clears it."""
        ...


MAX_LINE = 4096  # bytes; a longer line without terminator is an input buffer overrun


class _Endpoint:
    """One byte stream: buffers input into lines, writes replies."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buffer = bytearray()

    def fileno(self) -> int:
        return self.fd

    def recv(self) -> bytes:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _PtyEndpoint(_Endpoint):
    def __init__(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: bytes pass as on a serial line
        os.set_blocking(master, False)
        super().__init__(master)
        self.slave = slave
        self.path = os.ttyname(slave)
        self.dropped = 0

    def recv(self) -> bytes:
        try:
            return os.read(self.fd, 4096) or b"\0"  # never end-of-stream while we hold the slave
        except OSError:
            return b""

    def send(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
        except BlockingIOError:
            self.dropped += 1  # nobody reads the port: replies are lost, as on a real line

    def close(self) -> None:
        for fd in (self.fd, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class _TcpEndpoint(_Endpoint):
    def __init__(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        super().__init__(sock.fileno())
        self.sock = sock

    def recv(self) -> bytes:
        try:
            return self.sock.recv(4096)
        except OSError:
            return b""

    def send(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendall(data)

    def close(self) -> None:
        self.sock.close()


class Server:
    """Serves one Device on any number of ptys and TCP ports until stop()."""

    def __init__(
        self,
        instrument: Device,
        *,
        baud: float = 0.0,
        terminator: str = "\n",
        start: str = "",
        trace: TextIO | None = None,
    ) -> None:
        self.instrument = instrument
        self.trace = trace  # every line in (`> `) and out (`< `), for dialogue tests
        self.baud = baud
        self.terminator = terminator.encode()
        self.start = start.encode()  # frame start byte (STX) of framed protocols such as AK
        self._split = self.terminator[-1:]
        self._endpoints: list[_Endpoint] = []
        self._listeners: list[socket.socket] = []
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.lines = 0

    def open_pty(self) -> str:
        """A new pty; returns the path a client opens (e.g. /dev/pts/5)."""
        endpoint = _PtyEndpoint()
        self._endpoints.append(endpoint)
        return endpoint.path

    def listen_tcp(self, port: int = 0, host: str = "127.0.0.1") -> int:
        """Listen for SCPI raw-socket clients; returns the port (useful with port 0)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(4)
        self._listeners.append(sock)
        return int(sock.getsockname()[1])

    def stop(self) -> None:
        """Make run() return; safe from another thread or a signal handler."""
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"s")

    def run(self) -> None:
        while True:
            timeout = self.instrument.poll()
            self._events()
            readers: list[Any] = [self._wake_r, *self._listeners, *self._endpoints]
            ready, _, _ = select.select(readers, [], [], timeout)
            if self._wake_r in ready:
                return
            for item in ready:
                if isinstance(item, socket.socket):
                    conn, _ = item.accept()
                    self._endpoints.append(_TcpEndpoint(conn))
                elif isinstance(item, _Endpoint):
                    self._serve(item)

    def close(self) -> None:
        for endpoint in self._endpoints:
            endpoint.close()
        for sock in self._listeners:
            sock.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._endpoints.clear()
        self._listeners.clear()

    def _serve(self, endpoint: _Endpoint) -> None:
        data = endpoint.recv()
        if not data:
            if isinstance(endpoint, _TcpEndpoint):  # the client went away
                endpoint.close()
                self._endpoints.remove(endpoint)
            return
        endpoint.buffer += data.replace(b"\0", b"")
        while True:
            end = endpoint.buffer.find(self._split)
            if end < 0:
                break
            raw = bytes(endpoint.buffer[:end]).rstrip(b"\r")
            del endpoint.buffer[: end + 1]
            if self.start:  # bytes before the frame start are line noise
                begin = raw.find(self.start)
                raw = raw[begin + len(self.start) :] if begin >= 0 else b"\x00"
            self._wire_time(len(raw) + 1)
            self.lines += 1
            line = raw.decode("ascii", errors="replace")
            reply = self.instrument.handle(line)
            if self.trace is not None:
                self.trace.write(f"> {line}\n" + ("" if reply is None else f"< {reply}\n"))
                self.trace.flush()
            self._events()
            if reply is not None:
                out = self.start + reply.encode("ascii", errors="replace") + self.terminator
                self._wire_time(len(out))
                endpoint.send(out)
        if len(endpoint.buffer) > MAX_LINE:
            endpoint.buffer.clear()
            self.instrument.push_error(-363, "Input buffer overrun")

    def _events(self) -> None:
        events = self.instrument.events
        if events and self.trace is not None:
            self.trace.write("".join(f"! {event}\n" for event in events))
            self.trace.flush()
        events.clear()

    def _wire_time(self, nbytes: int) -> None:
        if self.baud > 0:
            time.sleep(nbytes * 10.0 / self.baud)  # start + 8 data + stop bits per byte
