"""The view's public WebSocket port: takes either Foxglove subprotocol, relays to the SDK server.

foxglove-sdk's server speaks the Foxglove WebSocket protocol under the subprotocol name
`foxglove.sdk.v1` only and answers HTTP 400 to a client offering the older name
`foxglove.websocket.v1` (Foxglove Studio, Lichtblick and many existing clients), although both
names denote the same protocol and the SDK has no option to accept the other. So the SDK server
listens on a private loopback port and this front, on the view's port, accepts either name and
relays every frame unchanged both ways, one SDK connection per client. Serving the protocol
ourselves would mean re-writing what the SDK does well (advertising, subscriptions, services,
a bounded backlog per client); the relay keeps all of it, and a slow client still backs up into
the SDK's own per-client queue, which drops, never into the rig. A refused handshake is one
line on the view's log saying what the client offered and what is accepted.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Callable, Sequence
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

SDK_SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
LEGACY_SUBPROTOCOL = Subprotocol("foxglove.websocket.v1")
ACCEPTED: tuple[Subprotocol, ...] = (SDK_SUBPROTOCOL, LEGACY_SUBPROTOCOL)
MAX_CLIENT_FRAME = 16 * 1024 * 1024
"""Largest frame taken from a client (service calls, subscriptions are a few hundred bytes)."""


def offered(values: Sequence[str]) -> list[str]:
    """The subprotocols of `Sec-WebSocket-Protocol` header values (comma separated, any case of
    spacing), in the client's order."""
    return [p.strip() for value in values for p in value.split(",") if p.strip()]


def choose(protocols: Sequence[str]) -> Subprotocol | None:
    """The subprotocol to answer with: the first of ours the client offers, else None."""
    return next((p for p in ACCEPTED if p in protocols), None)


def refusal(protocols: Sequence[str]) -> str | None:
    """Why a client offering `protocols` is refused (one sentence), or None if it is not."""
    if choose(protocols) is not None:
        return None
    accepted = " or ".join(ACCEPTED)
    if not protocols:
        return f"it offered no subprotocol; a Foxglove client offers {accepted}"
    return f"it offered subprotocol(s) {', '.join(protocols)}; this view accepts {accepted}"


def _peer(conn: Any) -> str:
    addr = getattr(conn, "remote_address", None)
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) and len(addr) >= 2 else "?"


class Front:
    """The public listener on its own thread and event loop; `start()` binds (or raises the
    OSError of the bind), `stop()` closes every client and joins."""

    def __init__(
        self,
        host: str,
        port: int,
        backend_port: int,
        note: Callable[[str], None],
        counters: dict[str, int],
    ) -> None:
        self.host, self.port = host, port
        self.backend = f"ws://127.0.0.1:{backend_port}"
        self.note = note
        self.counters = counters
        counters.setdefault("handshakes_refused", 0)
        counters.setdefault("clients", 0)
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, name="hilmesh-view-front", daemon=True)
        self.bound_port = port

    def start(self, timeout: float = 10.0) -> None:
        self._thread.start()
        if not self._ready.wait(timeout):
            raise OSError(f"the WebSocket front did not bind within {timeout:g} s")
        if self._error is not None:
            raise self._error

    def stop(self, timeout: float = 5.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            with contextlib.suppress(RuntimeError):  # the loop ended already
                loop.call_soon_threadsafe(stop.set)
        if self._thread.is_alive():
            self._thread.join(timeout)

    # -- the loop's thread ---------------------------------------------------------------------
    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # a bind error before ready: handed to start()
            self._error = self._error or exc
        finally:
            self._ready.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            server: Server = await serve(
                self._relay,
                self.host,
                self.port,
                subprotocols=list(ACCEPTED),
                select_subprotocol=lambda _conn, protocols: choose(protocols),
                process_request=self._check,
                compression=None,  # as the SDK server: frames are small and often
                max_size=MAX_CLIENT_FRAME,
            )
        except OSError as exc:
            self._error = exc
            return
        self.bound_port = int(server.sockets[0].getsockname()[1])
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            server.close(close_connections=True)
            await server.wait_closed()

    def _check(self, conn: ServerConnection, request: Request) -> Response | None:
        """Before the handshake: refuse, with a reason on the log and in the reply, a request
        that is no WebSocket upgrade or offers none of the Foxglove subprotocols."""
        if "websocket" not in request.headers.get("Upgrade", "").lower():
            why = "not a WebSocket request (open this address in Foxglove: Open connection)"
        else:
            why = refusal(offered(request.headers.get_all("Sec-WebSocket-Protocol"))) or ""
        if not why:
            return None
        self.counters["handshakes_refused"] += 1
        self.note(f"refused client {_peer(conn)}: {why}")
        return conn.respond(400, f"hilmesh view: {why}\n")

    async def _relay(self, client: ServerConnection) -> None:
        peer, chosen = _peer(client), client.subprotocol
        try:
            async with connect(
                self.backend,
                subprotocols=[SDK_SUBPROTOCOL],
                compression=None,
                max_size=None,
                open_timeout=10,
                proxy=None,
            ) as sdk:
                self.counters["clients"] += 1
                self.note(f"client connected: {peer} (subprotocol {chosen})")
                try:
                    await _pump_both(client, sdk)
                finally:
                    self.counters["clients"] -= 1
                    self.note(f"client gone: {peer}")
        except (OSError, InvalidHandshake, TimeoutError) as exc:
            self.note(f"client {peer}: the view's Foxglove server did not take it: {exc}")
            await client.close(1011, "the view's Foxglove server is not available")


async def _pump(src: ServerConnection | ClientConnection, dst: Any) -> None:
    with contextlib.suppress(ConnectionClosed):
        async for frame in src:
            await dst.send(frame)  # waits while dst's buffer is full: back-pressure, no queue


async def _pump_both(client: ServerConnection, sdk: ClientConnection) -> None:
    """Relay until either side closes, then close the other with the same code."""
    up = asyncio.ensure_future(_pump(client, sdk))
    down = asyncio.ensure_future(_pump(sdk, client))
    done, pending = await asyncio.wait({up, down}, return_when=asyncio.FIRST_COMPLETED)
    for task in pending:
        task.cancel()
    first = client if up in done else sdk
    other: Any = sdk if up in done else client
    code = first.close_code if first.close_code not in (None, 1005, 1006) else 1000
    with contextlib.suppress(Exception):
        await other.close(code, first.close_reason or "")
