"""`hilmesh coordinator RIG` (or `--rig FILE`): the bindings between the sim host and the
stations."""

from __future__ import annotations

import argparse
import sys

from hilmesh.cli.common import add_rig_options, rig_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "coordinator",
        help="run the coordinator of a rig",
        description="Scale, synchronise and guard every binding of a rig.",
        epilog="example: hilmesh coordinator deploy/rigs/battery.toml   (or --rig FILE)",
    )
    add_rig_options(p, positional=True)
    p.add_argument(
        "--wait",
        type=float,
        default=20.0,
        metavar="S",
        help="how long to wait for the bound stations at start (default 20 s)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.serve import serve
    from hilmesh.coordinator.node import CoordinatorNode

    rig = rig_from_args(args)
    _, code = serve(rig, [CoordinatorNode(rig, wait=args.wait)])
    print("hilmesh coordinator: stopped", file=sys.stderr, flush=True)
    return code
