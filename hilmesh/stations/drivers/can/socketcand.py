"""The client side of socketcand for the CAN driver: a server's address as python-can Bus
arguments, and a quick probe whether anything serves it.

python-can ships a client for socketcand (a daemon that serves a CAN interface over TCP), so a
device behind one is reached by the driver's usual python-can code:
`can+socketcand://127.0.0.1:PORT?channel=can0&map=...`. The server the simulated devices use is
hilmesh.emulators.can.socketcand.
"""

from __future__ import annotations

import socket
from collections.abc import Mapping
from typing import Any

from hilmesh.errors import ConfigError

DEFAULT_CHANNEL = "can0"


def client_args(url: str, address: str, query: Mapping[str, str]) -> dict[str, Any]:
    """python-can Bus arguments of `can+socketcand://HOST:PORT?channel=NAME`: channel, host,
    port, and TCP_NODELAY on (`bus_tcp_tune=false` turns it off): a 10 ms command cycle must
    not wait for Nagle's algorithm and a delayed ACK."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(url, f"needs HOST:PORT of a socketcand server, not {address!r}")
    return {
        "channel": query.get("channel") or DEFAULT_CHANNEL,
        "host": host.strip("[]"),
        "port": int(port),
        "tcp_tune": True,
    }


def reachable(host: str, port: int, timeout: float = 2.0) -> str | None:
    """Why nothing serves `host:port`, or None. python-can's client retries a refused connect
    for 10 s in a busy loop, logging each try: a driver asks this first."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except OSError as exc:
        return f"nothing serves socketcand on {host}:{port} ({exc.strerror or exc})"
