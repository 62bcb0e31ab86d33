"""Zenoh session configs for the three roles: router, client (stations, daemons) and peer.

Zenoh accepts malformed endpoints at config time and only fails (or silently never connects)
when the session opens, so endpoints are checked here and reported as ConfigError naming the
endpoint. Multicast scouting is off unless asked for: on a lab network it makes daemons of two rigs
find each other, and in tests it connects parallel test runs.
"""

from __future__ import annotations

import ipaddress
import json
import math
import re
import socket
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import zenoh

from hilmesh.errors import ConfigError
from hilmesh.mesh.vocab import MeshMode

MODES = tuple(MeshMode)
# Protocols whose address is host:port.
_HOST_PORT = frozenset(("tcp", "udp", "tls", "quic", "ws"))
_HOSTNAME = re.compile(
    r"(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*"
)
_WHERE = "zenoh config"


def check_endpoint(endpoint: object, *, listen: bool = False) -> str:
    """Return `endpoint` if it is a usable Zenoh endpoint (`tcp/127.0.0.1:7447`, `tls/host:port`).

    Port 0 (any free port) is accepted only for listening. Metadata after `?` or `#` is kept.
    """
    if not isinstance(endpoint, str) or not endpoint:
        raise ConfigError(_WHERE, f"endpoint must be a non-empty string, got {endpoint!r}")
    proto, sep, rest = endpoint.partition("/")
    hint = "expected e.g. tcp/127.0.0.1:7447 or tls/router.lab:7447"
    if not sep or not proto or not rest:
        raise ConfigError(_WHERE, f"endpoint {endpoint!r} is not <protocol>/<address>; {hint}")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if proto == "unixsock-stream":
        if not address:
            raise ConfigError(_WHERE, f"endpoint {endpoint!r} has no socket path")
        return endpoint
    if proto not in _HOST_PORT:
        known = ", ".join(sorted(_HOST_PORT | {"unixsock-stream"}))
        raise ConfigError(_WHERE, f"endpoint {endpoint!r}: unknown protocol {proto!r} ({known})")
    host, colon, port_text = address.rpartition(":")
    if not colon or not host:
        raise ConfigError(_WHERE, f"endpoint {endpoint!r} has no host:port; {hint}")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ConfigError(_WHERE, f"endpoint {endpoint!r}: port {port_text!r} is not 0..65535")
    if int(port_text) == 0 and not listen:
        raise ConfigError(_WHERE, f"endpoint {endpoint!r}: cannot connect to port 0")
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ConfigError(_WHERE, f"endpoint {endpoint!r}: bad IPv6 address {host}") from None
    elif re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ConfigError(_WHERE, f"endpoint {endpoint!r}: bad IPv4 address {host}") from None
    elif _HOSTNAME.fullmatch(host) is None:
        raise ConfigError(_WHERE, f"endpoint {endpoint!r}: bad host name {host!r}")
    return endpoint


def _endpoints(values: Iterable[str] | str, *, listen: bool) -> list[str]:
    if isinstance(values, str):  # a lone string would otherwise be split into characters
        values = [values]
    return [check_endpoint(value, listen=listen) for value in values]


def _insert(conf: zenoh.Config, path: str, value: Any, where: str = _WHERE) -> None:
    try:
        text = json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ConfigError(where, f"value {value!r:.60} is not JSON: {exc}", path) from None
    try:
        conf.insert_json5(path, text)
    except zenoh.ZError as exc:
        raise ConfigError(where, f"zenoh refused {text[:60]}: {_zmsg(exc)}", path) from None


def _zmsg(exc: BaseException) -> str:
    """A ZError's text on one line, without the Rust source location."""
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()
    text = re.sub(r'^Str\("(.*)"\)$', r"\1", text)
    parse = re.search(r"-->\s*(\d+:\d+).*=\s*(.+)$", text, re.S)
    if parse:  # JSON5 parser report spread over several lines
        return f"at line:column {parse.group(1)}: {' '.join(parse.group(2).split())}"
    return " ".join(text.split())


def load_file(path: str | Path) -> zenoh.Config:
    """Read a Zenoh JSON5 config file, raising ConfigError naming the file."""
    file = Path(path)
    if not file.is_file():
        raise ConfigError(str(file), "Zenoh config file not found")
    try:
        return zenoh.Config.from_json5(file.read_text(encoding="utf-8"))
    except (zenoh.ZError, ValueError) as exc:
        raise ConfigError(str(file), f"not a valid Zenoh JSON5 config: {_zmsg(exc)}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(file), f"cannot read: {exc}") from None


def _free_port(host: str) -> int:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.bind((host.strip("[]"), 0))
        return int(sock.getsockname()[1])


def resolve_port_zero(endpoint: str) -> str:
    """Replace port 0 with a free port: Zenoh does not tell which port it picked, and a peer
    must advertise a real one to be reached directly."""
    proto, _, rest = endpoint.partition("/")
    address, sep, tail = rest.partition("?") if "?" in rest else rest.partition("#")
    host, _, port = address.rpartition(":")
    if port != "0" or proto not in ("tcp", "tls", "ws"):
        return endpoint
    return f"{proto}/{host}:{_free_port(host)}{sep}{tail}"


def session_config(
    mode: str,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    lease_ms: int | None = None,
    timestamping: bool = True,
    multicast: bool = False,
    extra: Mapping[str, Any] | None = None,
    config_file: str | Path | None = None,
) -> zenoh.Config:
    """Build a Zenoh config.

    Layers, later wins: the JSON5 `config_file` (TLS, auth, access control), then the arguments
    (mode, endpoints when given, scouting, timestamping, lease), then `extra` (`{"path/in/config":
    value}`, values as JSON). `lease_ms` bounds how long a frozen peer goes unnoticed (default
    about 10 s; 1000 gives about 1 s).
    """
    if mode not in MODES:
        raise ConfigError(_WHERE, f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    connect_list = _endpoints(connect, listen=False)
    listen_list = [resolve_port_zero(e) for e in _endpoints(listen, listen=True)]
    conf = load_file(config_file) if config_file is not None else zenoh.Config()
    _insert(conf, "mode", mode)
    if connect_list:
        _insert(conf, "connect/endpoints", connect_list)
    if listen_list:
        _insert(conf, "listen/endpoints", listen_list)
    _insert(conf, "scouting/multicast/enabled", bool(multicast))
    _insert(conf, "timestamping/enabled", bool(timestamping))
    if lease_ms is not None:
        if isinstance(lease_ms, bool) or not isinstance(lease_ms, int) or lease_ms <= 0:
            raise ConfigError(_WHERE, f"lease must be a positive integer of ms, got {lease_ms!r}")
        _insert(conf, "transport/link/tx/lease", lease_ms)
    for path, value in (extra or {}).items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(_WHERE, f"value {value!r} is not finite", path)
        _insert(conf, path, value)
    if mode == MeshMode.CLIENT and not configured_endpoints(conf, "connect"):
        raise ConfigError(
            _WHERE,
            "client mode needs at least one connect endpoint (the router), e.g. tcp/127.0.0.1:7447",
            "connect/endpoints",
        )
    return conf


def configured_endpoints(conf: zenoh.Config, which: str) -> list[str]:
    """The `connect` or `listen` endpoints a config holds (for the config's own mode)."""
    raw = json.loads(conf.get_json(f"{which}/endpoints"))
    if isinstance(raw, dict):  # per-mode form {"router": [...], "peer": [...]}
        mode = json.loads(conf.get_json("mode")) or "peer"
        raw = raw.get(mode, [])
    return [str(e) for e in raw or []]
