"""`hilmesh record RIG` (or `--rig FILE`): record every key of a rig into MCAP until
SIGTERM/SIGINT."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hilmesh.cli.common import add_rig_options, rig_from_args
from hilmesh.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "record",
        help="record a rig's traffic to MCAP",
        description="Subscribe hil/<rig>/** and write it to MCAP (msgpack messages, one channel "
        "per key, the rig, laws, ratings and versions as metadata) until SIGTERM/SIGINT.",
        epilog="example: hilmesh record deploy/rigs/battery.toml -o runs   (or --rig FILE)",
    )
    add_rig_options(p, positional=True)
    p.add_argument("-o", "--out", metavar="DIR", help="output directory (default: the rig's)")
    p.add_argument(
        "--flush",
        type=float,
        default=0.5,
        metavar="S",
        help="flush and fsync period: the most a crash can lose (default 0.5 s)",
    )
    p.add_argument("--rotate-mb", type=float, metavar="N", help="start a new file past N MB")
    p.add_argument("--rotate-s", type=float, metavar="N", help="start a new file every N s")
    p.add_argument(
        "--info-timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="how long to wait for station info and coordinator status (default 2 s)",
    )
    p.set_defaults(func=run)


def _positive(value: float | None, option: str) -> None:
    if value is not None and not value > 0:
        raise ConfigError(option, f"must be > 0, got {value}")


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.serve import serve
    from hilmesh.record.node import RecorderNode

    _positive(args.flush, "--flush")
    _positive(args.rotate_mb, "--rotate-mb")
    _positive(args.rotate_s, "--rotate-s")
    rig = rig_from_args(args)
    out = Path(args.out) if args.out else Path(rig.out_dir)
    rotate_bytes = int(args.rotate_mb * 1e6) if args.rotate_mb else None
    node = RecorderNode(rig, out, args.flush, rotate_bytes, args.rotate_s, args.info_timeout)
    _, code = serve(rig, [node])
    stats = node.stats
    if stats is None:
        return code or 1
    print(f"hilmesh record: {stats.line()}", flush=True)
    for name in stats.files:
        print(f"hilmesh record: wrote {name}", file=sys.stderr, flush=True)
    if stats.error:
        print(f"hilmesh record: error: {stats.error}", file=sys.stderr, flush=True)
        return 1
    return code
