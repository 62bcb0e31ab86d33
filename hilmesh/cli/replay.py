"""`hilmesh replay FILE`: put a recorded run back on the mesh in its order and timing."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hilmesh.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "replay",
        help="republish a recorded run into the mesh",
        description="Republish a log's messages in their recorded order (log time, then step k) "
        "and timing. Station commands (station/*/cmd) are replayed only when --topics names "
        "them.",
    )
    p.add_argument("file", metavar="FILE")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, metavar="X", help="time scale (2 = 2x)")
    pace.add_argument(
        "--as-fast-as-possible", action="store_true", help="ignore the recorded timing"
    )
    p.add_argument(
        "--topics",
        nargs="+",
        metavar="KEYEXPR",
        help="replay only the channels these key expressions match",
    )
    p.add_argument(
        "--rig",
        metavar="FILE|NAME",
        help="publish under another rig than the log's: a rig file (its name and router) or a "
        "rig name (hil/NAME/)",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="router endpoint (repeatable; default: the recorded rig's, else tcp/127.0.0.1:7447)",
    )
    p.set_defaults(func=run)


def _recorded_connect(log: object) -> tuple[str, ...]:
    from hilmesh.record.reader import Log
    from hilmesh.rig import DEFAULT_CONNECT

    assert isinstance(log, Log)
    text = log.metadata_dict().get("hilmesh.rig", {}).get("connect", "")
    try:
        endpoints = json.loads(text) if text else []
    except ValueError:
        endpoints = []
    if isinstance(endpoints, list) and endpoints and all(isinstance(e, str) for e in endpoints):
        return tuple(endpoints)
    return DEFAULT_CONNECT


def _rig_option(value: str | None) -> tuple[str | None, tuple[str, ...]]:
    """--rig as (name, router endpoints): a rig file gives both (the same `--rig FILE` as every
    other command), a bare name only itself."""
    if value is None or not (value.endswith(".toml") or Path(value).is_file()):
        return value, ()
    from hilmesh.cli.common import peek_rig

    rig = peek_rig(value)
    return rig.name, rig.connect


def run(args: argparse.Namespace) -> int:
    from hilmesh.mesh.config import session_config
    from hilmesh.mesh.session import open_session, stop_on_signals
    from hilmesh.record.replay import Replay

    if not args.as_fast_as_possible and not args.speed > 0:
        raise ConfigError("--speed", f"must be > 0, got {args.speed}")
    name, rig_connect = _rig_option(args.rig)
    replay = Replay(
        args.file,
        speed=None if args.as_fast_as_possible else args.speed,
        topics=args.topics,
        rig=name,
    )
    connect = tuple(args.connect or rig_connect or _recorded_connect(replay.log))
    stop = stop_on_signals()
    with open_session(session_config("client", connect=connect)) as session:
        print(f"hilmesh replay: {len(replay.topics)} channel(s) from {args.file}", flush=True)
        stats = replay.run(session, stop)
    print(f"hilmesh replay: {stats.line()}", flush=True)
    return 0
