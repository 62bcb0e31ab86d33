"""`hilmesh node --rig FILE NODE...`: run one or more nodes of a rig in this process.

The nodes share one Zenoh session; a sim host composed with its coordinator calls it directly.
`hilmesh up` starts one of these per process of the rig's `[processes]` layout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from hilmesh.cli.common import add_rig_options, rig_from_args, rig_from_words
from hilmesh.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "node",
        help="run nodes of a rig in one process (station:NAME, coordinator, recorder, simhost)",
        description="Run the named nodes of a rig in this process, on one shared session, until "
        "the run ends or SIGTERM/SIGINT (twice: at once, instruments still safe).",
        epilog="example: hilmesh node deploy/rigs/battery.toml simhost coordinator recorder",
    )
    p.add_argument(
        "nodes",
        nargs="+",
        metavar="[RIG] NODE",
        help="the rig file (or --rig), then station:NAME, ...",
    )
    add_rig_options(p)
    p.add_argument("--out", metavar="DIR", help="the recorder's output directory")
    p.add_argument(
        "--driver",
        action="append",
        default=[],
        metavar="STATION=URL",
        help="a station's driver URL instead of the rig's (repeatable)",
    )
    p.add_argument("--steps", type=int, metavar="N", help="sim host: stop after N steps")
    p.add_argument(
        "--site",
        metavar="NAME",
        help="the rig's site these nodes run at (a recorder there is recorder-NAME)",
    )
    p.add_argument("--wait", type=float, default=20.0, metavar="S", help="start-up wait (s)")
    p.add_argument("--view-port", type=int, metavar="N", help="the view's WebSocket port (8765)")
    p.add_argument("--json", action="store_true", help="print every node's summary as JSON last")
    on = p.add_mutually_exclusive_group()
    on.add_argument(
        "--rt", dest="rt", action="store_true", default=None, help="real time on ([realtime])"
    )
    on.add_argument("--no-rt", dest="rt", action="store_false", help="real time off")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.serve import serve
    from hilmesh.compose.nodes import NodeOptions, make_node
    from hilmesh.compose.process import label

    rig_from_words(args, "nodes")  # `hilmesh node RIG NODE...` as well as `--rig RIG`
    rig = rig_from_args(args)
    if args.rt is not None:
        rig = dataclasses.replace(rig, realtime=rig.realtime.with_enabled(args.rt))
    drivers = {}
    for item in args.driver:
        name, sep, url = item.partition("=")
        if not sep or not name or not url:
            raise ConfigError("--driver", f"must be STATION=URL, got {item!r}")
        drivers[name] = url
    options = NodeOptions(out_dir=args.out, drivers=drivers, steps=args.steps, wait=args.wait)
    options.site = args.site
    if args.view_port is not None:
        options.view["port"] = args.view_port
    nodes = [make_node(rig, spec, options) for spec in args.nodes]
    process, code = serve(rig, nodes)
    for node in process.nodes:
        if node.exit_status == 0:
            print(f"hilmesh {label(node)}: stopped cleanly", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps({"nodes": process.summaries()}, default=str), flush=True)
    return code
