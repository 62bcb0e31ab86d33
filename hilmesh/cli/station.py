"""`hilmesh station NAME --rig FILE`: run one station daemon until SIGTERM/SIGINT."""

from __future__ import annotations

import argparse

from hilmesh.cli.common import add_rig_options, rig_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "station",
        help="run one station daemon (one instrument through a driver)",
        description="Own one instrument through its driver: limits on every command, safe state "
        "on every exit, faults latched until reset.",
    )
    p.add_argument("name", help="station name in the rig's [stations] table")
    add_rig_options(p)
    p.add_argument(
        "--driver",
        metavar="URL",
        help="driver URL instead of the rig's (e.g. sim://battery?rating=odyssey-pc680)",
    )
    p.add_argument(
        "--arm",
        action="store_true",
        help="start armed instead of in standby (the command timeout starts at the first command)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.serve import serve
    from hilmesh.stations.node import StationNode

    rig = rig_from_args(args)
    node = StationNode(rig, args.name, driver_url=args.driver, arm=args.arm)
    _, code = serve(rig, [node])
    return code
