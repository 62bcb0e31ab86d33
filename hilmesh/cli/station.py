"""`hilmesh station RIG NAME`: run one station daemon until SIGTERM/SIGINT;
`hilmesh station info RIG NAME`: ask a running one about itself."""

from __future__ import annotations

import argparse

from hilmesh.cli.common import DefaultVerb, add_rig_options, rig_from_args
from hilmesh.errors import HilmeshError

USAGE = """\
hilmesh station [RIG] NAME [--rig FILE] [--connect ENDPOINT] [--driver URL] [--arm]
       hilmesh station info [RIG] NAME [--rig FILE] [--json]"""
EPILOG = """\
examples:
  hilmesh station deploy/rigs/battery.toml cycler
  hilmesh station cycler --rig deploy/rigs/battery.toml --driver scpi+serial:///dev/ttyUSB0
  hilmesh station info deploy/rigs/battery.toml cycler      # a running station's rating, state
"""


def _daemon_options(p: argparse.ArgumentParser, suppress: bool) -> None:
    default = argparse.SUPPRESS if suppress else None
    p.add_argument(
        "--driver",
        metavar="URL",
        default=default,
        help="driver URL instead of the rig's (e.g. sim://battery?rating=odyssey-pc680)",
    )
    p.add_argument(
        "--arm",
        action="store_true",
        default=argparse.SUPPRESS if suppress else False,
        help="start armed instead of in standby (the command timeout starts at the first command)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    from hilmesh.cli import station_info

    raw = argparse.RawDescriptionHelpFormatter
    p = subparsers.add_parser(
        "station",
        help="run one station daemon (one instrument through a driver); `station info`: ask a "
        "running one",
        description="Own one instrument through its driver: limits on every command, safe state "
        "on every exit, faults latched until reset.",
        usage=USAGE,
        epilog=EPILOG,
        formatter_class=raw,
    )
    add_rig_options(p)
    _daemon_options(p, suppress=False)
    # The daemon's positionals (and its options once more, for after them) when no verb is named.
    run = argparse.ArgumentParser(prog="hilmesh station", usage=USAGE, add_help=False)
    add_rig_options(run, positional=True, suppress=True)
    run.add_argument("name", metavar="NAME", help="station name in the rig's [stations] table")
    _daemon_options(run, suppress=True)
    run.set_defaults(func=_run)
    sub = p.add_subparsers(
        dest="station_verb",
        prog="hilmesh station",
        metavar="[RIG] NAME | info [RIG] NAME",
        action=DefaultVerb,
        default_parser=run,
    )
    info = sub.add_parser(
        "info",
        help="rating, envelope, driver, state and counters of a running station",
        description=station_info.DESCRIPTION,
        epilog=station_info.EPILOG.replace("station-info", "station info"),
        formatter_class=raw,
    )
    station_info.add_arguments(info)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hilmesh.cli.serve import serve
    from hilmesh.stations.daemon.node import StationNode

    if getattr(args, "name", None) is None:
        raise HilmeshError("no station given: hilmesh station RIG NAME (or NAME --rig FILE)")
    rig = rig_from_args(args)
    node = StationNode(rig, args.name, driver_url=args.driver, arm=args.arm)
    _, code = serve(rig, [node])
    return code
