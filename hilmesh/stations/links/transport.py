"""The pyserial link shared by the SCPI and AK drivers, for every byte stream (message-based
instruments through PyVISA are hilmesh.stations.links.visa).

Every port is opened with `serial.serial_for_url`, so a driver's transport is a pyserial URL:
`scpi+serial:///dev/ttyUSB0` opens the device (exclusive), `scpi+tcp://host:5025` is
`socket://host:5025` (TCP_NODELAY), and pyserial's own handlers work too: `scpi+loop://`
(an echo, for tests), `scpi+spy:///dev/ttyUSB0` (a hex trace of both directions, on stderr or
`?trace=FILE`), `scpi+rfc2217://host:port`. Failure behaviour, as pyserial shows it:
a dead port raises at once on read and write (SerialException, plain OSError from in_waiting,
termios.error from a hung-up pty), each of which is LinkDown; a silent one times out per read and
`max_timeouts` consecutive timeouts make the instrument frozen.
"""

from __future__ import annotations

import logging
import socket
import time
from typing import Any
from urllib.parse import urlsplit

import serial

from hilmesh.errors import ConfigError
from hilmesh.stations.errors import DriverError, LinkDown
from hilmesh.stations.links.line import LineLink

log = logging.getLogger(__name__)

try:  # pyserial lets termios.error (not an OSError) escape from a hung-up pty
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - not POSIX

    class _TermiosError(Exception):  # type: ignore[no-redef]
        pass


PORT_ERRORS = (serial.SerialException, OSError, _TermiosError)
# Byte-stream transports: `serial` and `tcp` are ours, the rest are pyserial URL handlers.
STREAMS = ("serial", "tcp", "socket", "loop", "spy", "rfc2217")


class Link(LineLink):
    """Lines over a pyserial port: one write per line, strict reply reading (the query loop is
    LineLink's). A dead port raises at once; input is flushed before each query."""

    MAX_REPLY = 4096

    def __init__(
        self,
        port: serial.SerialBase,
        terminator: str,
        timeout: float,
        spacing: float,
        max_timeouts: int,
        where: str,
        start: str = "",
    ) -> None:
        super().__init__(terminator, timeout, spacing, max_timeouts, where)
        self.port = port
        self.start = start.encode()  # a frame's first byte (STX), when the protocol has one
        self._split = self.end[-1:]
        self._buffer = bytearray()

    def _write(self, line: bytes) -> None:
        try:
            self.port.write(self.start + line + self.end)
        except PORT_ERRORS as exc:
            raise LinkDown(f"{self.where}: instrument unreachable on write: {exc}") from None

    def _unframe(self, reply: bytes) -> bytes:
        if not self.start:
            return reply
        begin = reply.find(self.start)
        return reply[begin + len(self.start) :] if begin >= 0 else b"\x00" + reply

    def close(self) -> None:
        try:
            self.port.close()
        except PORT_ERRORS as exc:
            log.debug("%s: close: %s", self.where, exc)

    def _flush(self) -> None:
        self._buffer.clear()
        try:
            self.port.reset_input_buffer()
        except PORT_ERRORS as exc:
            raise LinkDown(f"{self.where}: instrument unreachable: {exc}") from None

    def _read(self) -> bytes | None:
        """One reply line without its terminator, or None when none came within the timeout."""
        deadline = time.monotonic() + self.timeout
        buffer = self._buffer
        while True:
            end = buffer.find(self._split)
            if end >= 0:
                line = bytes(buffer[:end]).rstrip(b"\r")
                del buffer[: end + 1]
                return line
            if len(buffer) > self.MAX_REPLY:
                self.garbage += 1
                buffer.clear()
                raise DriverError(f"{self.where}: reply longer than {self.MAX_REPLY} bytes")
            if time.monotonic() >= deadline:
                return None
            try:
                waiting = self.port.in_waiting
                buffer += self.port.read(waiting or 1)
            except PORT_ERRORS as exc:
                raise LinkDown(f"{self.where}: instrument unreachable on read: {exc}") from None


def port_url(url: str, transport: str, trace: str | None = None) -> str:
    """The pyserial URL of a driver URL's transport (`serial` -> the device path, `tcp` ->
    `socket://host:port`, pyserial handlers as they are); ConfigError when it names none."""
    if transport not in STREAMS:
        raise ConfigError(url, f"unknown transport {transport!r} (known: {', '.join(STREAMS)})")
    _, _, rest = url.partition("://")
    parts = urlsplit("x://" + rest)
    if trace is not None and transport not in ("serial", "spy"):
        raise ConfigError(url, "a trace (pyserial spy) wraps a serial device only", "trace")
    if transport in ("serial", "spy"):
        device = parts.path or parts.netloc
        if not device:
            raise ConfigError(url, "no serial device path")
        if transport == "serial" and trace is None:
            return device
        return f"spy://{device}" + (f"?file={trace}" if trace else "")
    if transport == "loop":
        return "loop://"
    if not parts.hostname or not parts.port:
        raise ConfigError(url, f"a {transport} instrument needs host:port")
    scheme = "socket" if transport == "tcp" else transport
    return f"{scheme}://{parts.hostname}:{parts.port}"


def address_of(url: str, transport: str) -> str:
    """What messages call the instrument: the device path, host:port or VISA resource."""
    if transport == "visa":
        _, _, rest = url.partition("://")
        resource = rest.split("?", 1)[0]
        if not resource:
            raise ConfigError(url, "no VISA resource (e.g. TCPIP::10.0.0.5::5025::SOCKET)")
        return resource
    target = port_url(url, transport)
    return target.removeprefix("socket://") if transport == "tcp" else target


def open_port(url: str, target: str, baud: int, timeout: float) -> serial.SerialBase:
    """A pyserial port for a pyserial URL (`port_url`); never without timeouts, devices
    exclusive, sockets without Nagle's delay; DriverError when it cannot be opened."""
    wait = max(timeout / 4, 1e-3)  # one read's wait; Link reads loop to the full timeout
    kwargs: dict[str, Any] = {"timeout": wait, "write_timeout": timeout}
    if "://" not in target or target.startswith("spy://"):
        kwargs.update(baudrate=baud, exclusive=True)
    try:
        port = serial.serial_for_url(target, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DriverError(f"{url}: cannot open instrument: {exc}") from None
    sock = getattr(port, "_socket", None)
    if isinstance(sock, socket.socket):  # small request/reply lines: Nagle would add 40 ms
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            log.debug("%s: TCP_NODELAY: %s", url, exc)
    return port


def wire_time(nbytes: int, baud: int, transport: str) -> float:
    """Seconds a serial line needs for nbytes (10 bits per byte); 0 off a serial line."""
    if transport not in ("serial", "spy") or baud <= 0:
        return 0.0
    return nbytes * 10.0 / baud
