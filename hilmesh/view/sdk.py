"""The view's side of foxglove-sdk: its server on a private loopback port, its log, its listener.

The SDK server is reached only through the view's front (`front.Front`), so it binds to an
ephemeral port of 127.0.0.1; its log lines reach the view's log, its listener tells which
channels a client watches.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from foxglove.websocket import ServerListener

from hilmesh.errors import HilmeshError


class ViewError(HilmeshError):
    """The view cannot start (port taken, server refused)."""


class SdkLog(logging.Handler):
    """The SDK's warnings (refused messages) as one line each on the view's log; clients
    come and go through the front, which names them by their own address."""

    def __init__(self, note: Callable[[str], None], counters: dict[str, int]) -> None:
        super().__init__(logging.INFO)
        self.note = note
        self.counters = counters

    def emit(self, record: logging.LogRecord) -> None:
        try:
            if record.levelno >= logging.WARNING:
                self.counters["refused"] += 1
                self.note(f"refused: {record.getMessage()}")
        except Exception:  # logging must never raise into the SDK
            pass

    def attach(self) -> SdkLog:
        logger = logging.getLogger("foxglove")
        logger.addHandler(self)
        logger.setLevel(logging.INFO)
        logger.propagate = False
        return self

    def detach(self) -> None:
        logger = logging.getLogger("foxglove")
        logger.removeHandler(self)
        logger.propagate = True


class _Watchers(ServerListener):
    """The SDK's listener: a Foxglove client (un)subscribing a channel."""

    def __init__(self, watch: Callable[[str, int], None]) -> None:
        self.watch = watch

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.watch(channel.topic, 1)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.watch(channel.topic, -1)


def start_private_server(
    name: str, ctx: Any, services: list[Any], watch: Callable[[str, int], None]
) -> Any:
    """The SDK's WebSocket server on 127.0.0.1, any free port (`.port` tells which)."""
    import foxglove
    from foxglove.websocket import Capability

    try:
        return foxglove.start_server(
            name=name,
            host="127.0.0.1",
            port=0,
            capabilities=[Capability.Services],
            supported_encodings=["json"],
            services=services,
            server_listener=_Watchers(watch),
            context=ctx,
        )
    except (RuntimeError, OSError, ValueError) as exc:
        raise ViewError(f"cannot start the view's Foxglove server: {exc}") from None
