"""A CAN bus across processes on loopback TCP: a socketcand server for the simulated devices.

python-can's `virtual` bus reaches only its own process and `udp_multicast` needs a network
namespace of its own; python-can ships a client for socketcand (a daemon that serves a CAN
interface over TCP), so a simulated device that speaks socketcand's raw mode is reached by the
driver's usual python-can code: `can+socketcand://127.0.0.1:PORT?channel=can0&map=...`.

The exchange, as python-can's client speaks it (each message is `< ... >`, no newline):
server `< hi >`; client `< open CHANNEL >`, server `< ok >`; client `< rawmode >`, server
`< ok >`; then the server sends `< frame ID SECS.USECS DATA >` for every frame on the bus (ID:
3 hex digits standard, 8 extended; DATA: the bytes as hex without spaces) and the client sends
`< send ID LEN B0 B1 ... >` (LEN and each byte in hex). The bus is a hub: a client's frame
reaches the device and every other client, never itself.

The client reads each handshake reply with one `recv` and wants it alone, so a frame must not
follow `< ok >` before the client has read it: frames go to a client once it sends its first
frame (the driver does at once), or `hold` seconds after its raw mode began (a listener).
A bad line from a client is counted and logged once per client, never answered in raw mode
(python-can reads `< error ... >` there as an error frame), and never reaches the device.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import socket
import threading
import time
from enum import StrEnum
from typing import Any

import can

from hilmesh.stations.drivers.can.socketcand import DEFAULT_CHANNEL as DEFAULT_CHANNEL

log = logging.getLogger(__name__)

MAX_LINE = 200  # characters of one message; the longest frame line is about 60
SEND_TIMEOUT_S = 1.0  # a client that reads nothing this long is dropped, not waited for


# -- the protocol ---------------------------------------------------------------------------------
def frame_line(msg: can.Message, stamp: float) -> bytes:
    """`< frame ID SECS.USECS DATA >` for one frame, as socketcand sends it in raw mode."""
    if msg.is_extended_id:
        ident = f"{msg.arbitration_id & 0x1FFFFFFF:08X}"
    else:
        ident = f"{msg.arbitration_id & 0x7FF:03X}"
    return f"< frame {ident} {stamp:.6f} {bytes(msg.data).hex().upper()} >".encode("ascii")


def parse_send(text: str) -> can.Message:
    """The frame of a client's `< send ID LEN B0 B1 ... >`; ValueError for anything else."""
    parts = text.removeprefix("<").removesuffix(">").split()
    if len(parts) < 3 or parts[0] != "send":
        raise ValueError(f"not a send: {text[:40]!r}")
    ident, length = parts[1], int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3:] if len(b) <= 2)
    if len(data) != len(parts) - 3 or len(data) != length or length > 8:
        raise ValueError(f"{length} bytes announced, {len(parts) - 3} given (at most 8)")
    extended = len(ident) == 8
    arbitration_id = int(ident, 16)
    if len(ident) not in (1, 2, 3, 8) or arbitration_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"bad CAN id {ident!r}")
    return can.Message(
        arbitration_id=arbitration_id, is_extended_id=extended, data=data, is_rx=True
    )


def split_messages(buffer: str) -> tuple[list[str], str, int]:
    """The complete `< ... >` messages in `buffer`, what is left for later, and how many pieces
    of junk (text outside any message, or a message too long) were thrown away."""
    messages: list[str] = []
    junk = 0
    while True:
        start = buffer.find("<")
        if start == -1:
            return messages, "", junk + bool(buffer.strip())
        junk += bool(buffer[:start].strip())
        end = buffer.find(">", start)
        if end == -1:
            if len(buffer) - start > MAX_LINE:
                return messages, "", junk + 1
            return messages, buffer[start:], junk
        message = buffer[start : end + 1]
        if len(message) > MAX_LINE:
            junk += 1
        else:
            messages.append(message)
        buffer = buffer[end + 1 :]


# -- the server -----------------------------------------------------------------------------------
class Mode(StrEnum):
    """A socketcand client's place in the handshake: greeted, a bus opened, raw frames flowing
    (the words socketcand's own messages use)."""

    HELLO = "hello"
    OPEN = "open"
    RAW = "raw"


class _Client:
    """One connected client: its socket, where it is in the exchange, its bad lines."""

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.state = Mode.HELLO
        self.raw_since = 0.0
        self.live = False  # frames flow to it
        self.bad = 0
        self.lock = threading.Lock()

    def write(self, data: bytes) -> bool:
        """Send `data` whole; False once the client is gone or stopped reading."""
        try:
            with self.lock:
                self.sock.sendall(data)
            return True
        except OSError:
            return False


class SocketcandBus(can.BusABC):
    """The device's end of a CAN bus served as socketcand on `host:port` (0: a free port)."""

    def __init__(
        self,
        channel: str = DEFAULT_CHANNEL,
        host: str = "127.0.0.1",
        port: int = 0,
        hold: float = 0.5,
        can_filters: Any = None,
    ) -> None:
        self.channel = channel
        self.hold = float(hold)
        self._listener = socket.create_server((host, int(port)))
        self._listener.settimeout(0.2)
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self.channel_info = f"socketcand {channel} on {self.address[0]}:{self.address[1]}"
        self._rx: queue.Queue[can.Message] = queue.Queue(maxsize=4096)
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.counters = {"clients": 0, "bad lines": 0, "frames in": 0, "dropped": 0}
        self._threads = [threading.Thread(target=self._accept, name="socketcand", daemon=True)]
        super().__init__(channel=channel, can_filters=can_filters)
        self._threads[0].start()

    # -- what the device does ---------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._deliver(msg, None)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._rx.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        super().shutdown()
        self._listener.close()
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            with contextlib.suppress(OSError):
                client.sock.shutdown(socket.SHUT_RDWR)
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)

    # -- the hub --------------------------------------------------------------------------------
    def _deliver(self, msg: can.Message, source: _Client | None) -> None:
        """One frame to every live client but its source; a client gone or stuck is dropped."""
        if msg.is_error_frame or msg.is_remote_frame:
            return
        line = frame_line(msg, time.time())
        now = time.monotonic()
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            if client is source or client.state is not Mode.RAW:
                continue
            if not client.live and now - client.raw_since < self.hold:
                continue
            client.live = True
            if not client.write(line):
                self._drop(client)

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                sock, peer = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return  # the listener closed
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(SEND_TIMEOUT_S)
            client = _Client(sock, f"{peer[0]}:{peer[1]}")
            with self._lock:
                self._clients.append(client)
                self.counters["clients"] += 1
            reader = threading.Thread(target=self._serve, args=(client,), daemon=True)
            self._threads.append(reader)
            reader.start()

    def _serve(self, client: _Client) -> None:
        buffer = ""
        try:
            if not client.write(b"< hi >"):
                return
            while not self._closed.is_set():
                try:
                    chunk = client.sock.recv(4096)
                except TimeoutError:
                    continue
                if not chunk:
                    return
                messages, buffer, junk = split_messages(buffer + chunk.decode("ascii", "replace"))
                if junk:
                    self._bad(client, "text outside < ... >", junk)
                for message in messages:
                    self._handle(client, message)
        except OSError:
            return
        finally:
            self._drop(client)

    def _handle(self, client: _Client, message: str) -> None:
        words = message[1:-1].split()
        if words == ["echo"]:
            client.write(b"< echo >")
        elif client.state is Mode.HELLO and len(words) == 2 and words[0] == "open":
            if words[1] == self.channel:
                client.state = Mode.OPEN
                client.write(b"< ok >")
            else:
                client.write(f"< error no bus {words[1]} here (serving {self.channel}) >".encode())
        elif client.state is Mode.OPEN and words == ["rawmode"]:
            client.state, client.raw_since = Mode.RAW, time.monotonic()
            client.write(b"< ok >")
        elif client.state is Mode.RAW and words[:1] == ["send"]:
            try:
                msg = parse_send(message)
            except ValueError as exc:
                self._bad(client, str(exc))
                return
            client.live = True
            msg.timestamp, msg.channel = time.time(), self.channel
            self.counters["frames in"] += 1
            try:
                self._rx.put_nowait(msg)
            except queue.Full:
                self.counters["dropped"] += 1
            self._deliver(msg, client)
        else:
            self._bad(client, f"unexpected {message[:40]!r} in {client.state} state")
            if client.state is not Mode.RAW:
                client.write(b"< error unexpected command >")

    def _bad(self, client: _Client, why: str, n: int = 1) -> None:
        self.counters["bad lines"] += n
        client.bad += n
        if client.bad == n:  # the first from this client: one line, the rest counted
            log.warning("socketcand %s: %s (further bad lines only counted)", client.peer, why)

    def _drop(self, client: _Client) -> None:
        with self._lock:
            if client not in self._clients:
                return
            self._clients.remove(client)
        with contextlib.suppress(OSError):
            client.sock.close()
