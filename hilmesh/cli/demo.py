"""`hilmesh demo`: the thesis's battery experiment on this machine, in separate processes."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the thesis's chapter-5 battery experiment end to end",
        description="Router, sim host, coordinator and a battery-cycler station as separate "
        "processes: 30 Deka 6TAGM emulated by an Odyssey PC680 and by a Deka 6TAGM, Insight "
        "(PAR) and EV1 (EV) on US06, in lockstep; the batteries electrochemical (PyBaMM) or "
        "their 1-RC models. Ctrl-C, SIGTERM or SIGHUP stop every rig in order, instruments safe.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="where MCAP logs, plots, rigs and daemon logs go (default hilmesh-out/demo-<time>)",
    )
    p.add_argument(
        "--step",
        type=float,
        default=0.05,
        metavar="S",
        help="step of the vehicle model (default 0.05 s, which keeps the demo near one minute on "
        "2 cores; the errors differ from a 0.01 s run by under 0.5 %%)",
    )
    p.add_argument(
        "--parallel", type=int, default=4, metavar="N", help="runs at once (default 4: all)"
    )
    p.add_argument(
        "--driver",
        choices=("scpi", "sim"),
        default="scpi",
        help="the cycler's driver: scpi (pyserial to a simulated instrument on a pty, "
        "the default) or sim (the model inside the station)",
    )
    p.add_argument(
        "--plant",
        choices=("pybamm", "1rc"),
        default="pybamm",
        help="the battery behind the instrument: pybamm (an electrochemical lead-acid battery, "
        "scaled with the rating characterisation gives for it; the default) or 1rc (the "
        "battery's own Table 5-2 model, the prototype's model family)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.demo.chapter5 import Stopped, format_table, main_json, run_demo
    from hilmesh.mesh.session import stop_on_signals

    out = Path(args.out) if args.out else Path("hilmesh-out") / time.strftime("demo-%Y%m%d-%H%M%S")
    # SIGINT, SIGTERM (systemd, CI, `timeout`) and SIGHUP bring every rig down in order.
    with stop_on_signals() as stop:
        try:
            result = run_demo(
                out,
                step=args.step,
                parallel=max(1, args.parallel),
                driver=args.driver,
                plant=args.plant,
                stop=stop,
            )
        except Stopped as exc:
            print(f"hilmesh demo: {exc}", file=sys.stderr, flush=True)
            return 128 + (stop.signum or 15)
    if args.json:
        print(main_json(result))
    else:
        print(format_table(result))
        print(f"\ntraces and logs in {result['out']} ({result['wall_s']} s)")
    return 0
