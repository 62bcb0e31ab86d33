"""`hilmesh router`: a Zenoh router in this process (no zenohd binary is needed).

Stations and daemons connect to it in client mode; it routes, enforces access control and TLS
from its JSON5 config, and carries liveliness. It prints one line once it listens, so scripts and
tests can wait for that line instead of sleeping.
"""

from __future__ import annotations

import argparse
import json
import sys

from hilmesh.errors import ConfigError
from hilmesh.mesh.config import (
    check_endpoint,
    configured_endpoints,
    load_file,
    resolve_port_zero,
    session_config,
)
from hilmesh.mesh.session import open_session, stop_on_signals

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_SECURE_LISTEN = "tls/127.0.0.1:7447"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "router",
        help="run a Zenoh router (the hub stations and daemons connect to)",
        description="Run a Zenoh router in this process until SIGTERM/SIGINT.",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default {DEFAULT_LISTEN}, or the config "
        "file's; use tcp/0.0.0.0:7447 to accept other hosts; port 0 picks a free port)",
    )
    parser.add_argument("--config", metavar="FILE", help="Zenoh JSON5 config (TLS, auth, ACL)")
    parser.add_argument(
        "--lease-ms",
        type=int,
        metavar="N",
        help="lease this router announces: how soon its clients drop it if it freezes (default "
        "Zenoh's, about 10 s). A frozen client is dropped after the lease the client announces",
    )
    parser.add_argument(
        "--secure",
        metavar="DIR",
        help="mutual TLS with the certificates of DIR (`hilmesh certs`: ca.pem, router.pem, "
        "router-key.pem), plus user/password if DIR/users.txt exists (default listen "
        f"{DEFAULT_SECURE_LISTEN})",
    )
    parser.add_argument(
        "--rig",
        metavar="FILE",
        help="with --secure: enforce the rig's access control (each daemon only its own keys)",
    )
    parser.set_defaults(func=run)


def _file_sets_listen(config_file: str) -> bool:
    # Zenoh's built-in default is a per-mode map; a file that names endpoints gives a list.
    return isinstance(json.loads(load_file(config_file).get_json("listen/endpoints")), list)


def _secure_settings(args: argparse.Namespace, listen: list[str]) -> dict[str, object]:
    """TLS, passwords and access control from --secure DIR [--rig FILE] (empty without)."""
    if args.rig and not args.secure:
        raise ConfigError(
            "--rig", "needs --secure DIR: the access control names daemons by their certificates"
        )
    if not args.secure:
        return {}
    from hilmesh.mesh.security import secure_router_settings
    from hilmesh.rig import load_rig

    plain = [e for e in listen if not e.startswith(("tls/", "quic/"))]
    if plain:
        raise ConfigError(
            "--listen", f"{', '.join(plain)} is not TLS; with --secure listen on tls/HOST:PORT"
        )
    return secure_router_settings(args.secure, load_rig(args.rig) if args.rig else None)


def run(args: argparse.Namespace) -> int:
    if args.lease_ms is not None and args.lease_ms <= 0:
        raise ConfigError("--lease-ms", f"must be a positive number of ms, got {args.lease_ms}")
    listen = [resolve_port_zero(check_endpoint(e, listen=True)) for e in args.listen or ()]
    extra = _secure_settings(args, listen)
    if not listen and not (args.config and _file_sets_listen(args.config)):
        listen = [DEFAULT_SECURE_LISTEN if args.secure else DEFAULT_LISTEN]
    conf = session_config(
        "router", listen=listen, lease_ms=args.lease_ms, extra=extra, config_file=args.config
    )
    endpoints = ", ".join(configured_endpoints(conf, "listen"))
    with stop_on_signals() as stop, open_session(conf) as session:
        print(f"hilmesh router: listening on {endpoints}", flush=True)
        print(f"hilmesh router: zid {session.zid()}", file=sys.stderr, flush=True)
        session.liveliness().declare_subscriber("hil/*/alive/*", log_node, history=True)
        stop.wait()
    return 0


def log_node(sample: object) -> None:
    """One line per node that joins or leaves, with its rig: which rigs this router serves."""
    from hilmesh.mesh.keys import InvalidKey, parse_key

    try:
        info = parse_key(getattr(sample, "key_expr", ""))
    except InvalidKey:
        return
    what = "joined" if str(getattr(sample, "kind", "")).endswith("PUT") else "left"
    print(f"hilmesh router: rig {info.rig}: {info.name} {what}", file=sys.stderr, flush=True)
