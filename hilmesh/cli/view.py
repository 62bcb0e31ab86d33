"""`hilmesh view RIG`: a Foxglove WebSocket server showing a running rig live."""

from __future__ import annotations

import argparse

EPILOG = """\
example:
  hilmesh view deploy/rigs/demo.toml --port 8765 --rate 30
  then in Foxglove: Open connection -> Foxglove WebSocket -> ws://localhost:8765
  (layout for the demo rig: deploy/foxglove/demo-layout.json; any rig: --layout FILE)

channels: /hil/<rig>/sim/<binding>/{in,out,model,state} (state: the shadow model's SOC, ...),
/hil/<rig>/station/<name>/{cmd,meas}, /hil/<rig>/events
(foxglove.Log), /hil/<rig>/view/status; services /hil/<rig>/ctl/{switch,online,offline,arm,reset}

as a node of a rig: [processes] host = ["simhost", "coordinator", "view"] and `hilmesh up RIG`
(port from $HILMESH_VIEW_PORT, else 8765)
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "view",
        help="show a running rig live in Foxglove (WebSocket server)",
        description="Serve a rig's keys to Foxglove over its WebSocket protocol: one channel per "
        "key with a JSON schema from the component spec, events as foxglove.Log, a status "
        "channel, and the ctl verbs as services. Decimates for display only; never slows the rig.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("rig", metavar="RIG", help="rig TOML file")
    p.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="router endpoint (repeatable)"
    )
    p.add_argument(
        "--port",
        type=int,
        help="WebSocket port (default $HILMESH_VIEW_PORT, else 8765; 0: any free port)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument(
        "--rate",
        type=float,
        default=30.0,
        metavar="HZ",
        help="at most HZ frames a second per channel (display only; default 30; 0: all)",
    )
    p.add_argument(
        "--status-period", type=float, default=1.0, metavar="S", help="status every S s (1)"
    )
    p.add_argument(
        "--layout",
        metavar="FILE",
        help="write a Foxglove layout for this rig to FILE and exit (no network)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.serve import serve
    from hilmesh.errors import ConfigError
    from hilmesh.rig import check, load_rig
    from hilmesh.view.node import ViewNode

    if args.port is not None and not 0 <= args.port <= 65535:
        raise ConfigError("--port", f"must be 0..65535, got {args.port}")
    rig = load_rig(args.rig, connect=tuple(args.connect) if args.connect else None)
    check(rig)
    if args.layout:
        from pathlib import Path

        from hilmesh.errors import HilmeshError
        from hilmesh.view.layout import layout_json

        try:
            Path(args.layout).write_text(layout_json(rig), encoding="utf-8")
        except OSError as exc:
            raise HilmeshError(f"cannot write {args.layout}: {exc.strerror or exc}") from None
        print(f"hilmesh view: layout for rig {rig.name} written to {args.layout}")
        return 0
    view = ViewNode(
        rig, port=args.port, host=args.host, rate=args.rate, status_period=args.status_period
    )
    _, code = serve(rig, [view])
    if code != 2:
        counts = ", ".join(f"{k} {v}" for k, v in view.summary().items())
        print(f"hilmesh view: stopped ({counts})", flush=True)
    return code
