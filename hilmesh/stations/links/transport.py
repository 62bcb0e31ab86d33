"""Line transports shared by the SCPI and AK drivers: pyserial for every byte stream, PyVISA for
message-based instruments (USB-TMC, GPIB, VXI-11, HiSLIP, raw sockets through VISA).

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
from typing import Any, Protocol
from urllib.parse import urlsplit

import serial

from hilmesh.errors import ConfigError
from hilmesh.stations.errors import DriverError, LinkDown

log = logging.getLogger(__name__)

try:  # pyserial lets termios.error (not an OSError) escape from a hung-up pty
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - not POSIX

    class _TermiosError(Exception):  # type: ignore[no-redef]
        pass


PORT_ERRORS = (serial.SerialException, OSError, _TermiosError)
# Byte-stream transports: `serial` and `tcp` are ours, the rest are pyserial URL handlers.
STREAMS = ("serial", "tcp", "socket", "loop", "spy", "rfc2217")


class Lines(Protocol):
    """What a line protocol driver talks through (a pyserial Link or a VISA link)."""

    timeout: float
    spacing: float
    garbage: int

    def send(self, line: str) -> None: ...

    def query(self, line: str, retry: str | None = None) -> str: ...

    def counters(self) -> dict[str, int]: ...

    def close(self) -> None: ...


class Link:
    """Lines over a pyserial port: one write per line, a minimum spacing, strict reply reading.

    A dead port raises at once; a silent one times out per read, and `max_timeouts` consecutive
    timeouts make the instrument frozen. Input is flushed before each query so a late reply can
    never answer the next question; after a timeout the next success also drains the line once.
    """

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
        self.port = port
        self.end = terminator.encode()
        self.start = start.encode()  # a frame's first byte (STX), when the protocol has one
        self._split = self.end[-1:]
        self.timeout = timeout
        self.spacing = spacing
        self.max_timeouts = max_timeouts
        self.where = where
        self.sent = self.queries = self.timeouts = self.garbage = 0
        self._consecutive = 0
        self._last = 0.0
        self._buffer = bytearray()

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
        try:
            self.port.write(self.start + line.encode("ascii") + self.end)
        except PORT_ERRORS as exc:
            raise LinkDown(f"{self.where}: instrument unreachable on write: {exc}") from None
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
            reply = self._readline()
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
        if self.start:
            begin = reply.find(self.start)
            reply = reply[begin + len(self.start) :] if begin >= 0 else b"\x00" + reply
        try:
            text = reply.decode("ascii")
        except UnicodeDecodeError:
            text = ""
        if not text.isprintable() or not text:
            self.garbage += 1
            raise DriverError(f"{self.where}: garbage reply to {line!r}: {reply[:60]!r}")
        return text

    def close(self) -> None:
        try:
            self.port.close()
        except PORT_ERRORS as exc:
            log.debug("%s: close: %s", self.where, exc)

    def _quiet(self) -> None:
        """Read and drop lines until the instrument stays silent for one timeout."""
        for _ in range(64):
            if self._readline() is None:
                return
        self.garbage += 1
        raise DriverError(f"{self.where}: the instrument does not stop talking")

    def _flush(self) -> None:
        self._buffer.clear()
        try:
            self.port.reset_input_buffer()
        except PORT_ERRORS as exc:
            raise LinkDown(f"{self.where}: instrument unreachable: {exc}") from None

    def _readline(self) -> bytes | None:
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


class VisaLink:
    """Lines through a PyVISA resource (USB-TMC, GPIB, VXI-11, HiSLIP, `::SOCKET`): the same
    contract as Link (spacing, consecutive timeouts make it frozen, late replies drained, a
    dead connection is LinkDown), for instruments pyserial cannot reach. Message-based buses
    end a reply with their own END; on raw sockets the profile's terminator ends it."""

    def __init__(
        self,
        resource: Any,
        terminator: str,
        timeout: float,
        spacing: float,
        max_timeouts: int,
        where: str,
    ) -> None:
        import pyvisa

        self.resource = resource
        self._errors = (pyvisa.errors.VisaIOError, pyvisa.errors.InvalidSession)
        self._timeout_code = pyvisa.constants.StatusCode.error_timeout
        self.end = terminator.encode()
        self.timeout = timeout
        self.spacing = spacing
        self.max_timeouts = max_timeouts
        self.where = where
        self.sent = self.queries = self.timeouts = self.garbage = 0
        self._consecutive = 0
        self._last = 0.0
        resource.timeout = max(1.0, timeout * 1000.0)  # ms
        resource.read_termination = terminator
        resource.write_termination = ""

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
                time.sleep(wait)
        try:
            self.resource.write_raw(line.encode("ascii") + self.end)
        except (*self._errors, OSError) as exc:
            raise LinkDown(f"{self.where}: instrument unreachable on write: {exc}") from None
        self.sent += 1
        self._last = time.monotonic()

    def query(self, line: str, retry: str | None = None) -> str:
        self.queries += 1
        if self._consecutive:
            self._quiet()
        while True:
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
            self._quiet()
        try:
            text = reply.decode("ascii")
        except UnicodeDecodeError:
            text = ""
        if not text.isprintable() or not text:
            self.garbage += 1
            raise DriverError(f"{self.where}: garbage reply to {line!r}: {reply[:60]!r}")
        return text

    def close(self) -> None:
        try:
            self.resource.close()
        except (*self._errors, OSError) as exc:
            log.debug("%s: close: %s", self.where, exc)

    def _read(self) -> bytes | None:
        try:
            raw = bytes(self.resource.read_raw())
        except self._errors as exc:
            if getattr(exc, "error_code", None) == self._timeout_code:
                return None
            raise LinkDown(f"{self.where}: instrument unreachable on read: {exc}") from None
        except OSError as exc:
            raise LinkDown(f"{self.where}: instrument unreachable on read: {exc}") from None
        if raw.endswith(self.end):
            raw = raw[: -len(self.end)]
        return raw.rstrip(b"\r\n")

    def _quiet(self) -> None:
        for _ in range(64):
            if self._read() is None:
                return
        self.garbage += 1
        raise DriverError(f"{self.where}: the instrument does not stop talking")


def open_visa(url: str, resource_name: str, backend: str | None, timeout: float) -> Any:
    """A PyVISA resource (pyvisa-py with `backend=@py`, else PyVISA's default library, which is
    a vendor VISA when one is installed); DriverError names what is missing."""
    try:
        import pyvisa
    except ImportError:
        raise DriverError(f"{url}: VISA needs PyVISA (pip install pyvisa pyvisa-py)") from None
    try:
        manager = pyvisa.ResourceManager(backend) if backend else pyvisa.ResourceManager()
    except (OSError, ValueError, pyvisa.errors.Error) as exc:
        raise DriverError(f"{url}: no VISA library ({backend or 'default'}): {exc}") from None
    try:
        return manager.open_resource(resource_name, timeout=max(1.0, timeout * 1000.0))
    except (OSError, ValueError, pyvisa.errors.Error) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DriverError(f"{url}: cannot open instrument {resource_name}: {first}") from None
