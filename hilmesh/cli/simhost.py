"""`hilmesh simhost RIG` (or `--rig FILE`): step the vehicle on its cycle with components on
the mesh."""

from __future__ import annotations

import argparse
import json

from hilmesh.cli.common import add_rig_options, rig_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simhost",
        help="run the simulation host of a rig",
        description="Run the rig's vehicle on its drive cycle; bound "
        "components answer over the mesh. The last line of stdout is the run's summary (JSON).",
        epilog="example: hilmesh simhost deploy/rigs/battery.toml --steps 1000   (or --rig FILE)",
    )
    add_rig_options(p, positional=True)
    p.add_argument("--steps", type=int, metavar="N", help="stop after N steps")
    p.add_argument(
        "--wait",
        type=float,
        default=30.0,
        metavar="S",
        help="how long to wait for the coordinator (default 30 s)",
    )
    p.add_argument(
        "--trace",
        metavar="CSV",
        help="write, per step, the component outputs the vehicle used (k, t, ...)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.serve import serve
    from hilmesh.simhost.node import SimHostNode

    rig = rig_from_args(args)
    trace: list[tuple[int, dict[str, dict[str, float]]]] | None = [] if args.trace else None
    host = SimHostNode(rig, steps=args.steps, wait=args.wait, trace=trace)
    _, code = serve(rig, [host])
    if trace is not None:
        _write_trace(args.trace, trace, rig.step)
    print(json.dumps(host.summary()), flush=True)
    if code:
        return code
    return 0 if host.completed or host.stopped_by_signal else 1


def _write_trace(
    path: str, trace: list[tuple[int, dict[str, dict[str, float]]]], dt: float
) -> None:
    import csv

    if not trace:
        return
    columns = [(c, n) for c, sig in sorted(trace[0][1].items()) for n in sorted(sig)]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["k", "t", *(f"{c}.{n}" for c, n in columns)])
        for k, fb in trace:
            w.writerow([k, f"{k * dt:.6f}", *(repr(fb[c][n]) for c, n in columns)])
