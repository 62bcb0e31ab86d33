"""`hilmesh similarity PROTOTYPE HARDWARE`: the HIL error the pi-groups predict, and its causes.

Any component kind. Simulates the vehicle on its cycle with the prototype in the loop and the
hardware's model on the scaled inputs (held inside the hardware's window), rescales the hardware's
outputs, and reports each output's error in prototype units (bias, bias-removed RMS, max, drift),
then what each cause produces alone: each characteristic group, and the window's clipping on its
own line. Defaults follow the thesis: a battery on the Insight on US06, a motor on the Prius on
US06, an engine on the series hybrid on UDDS (see `hilmesh validate` for its cases).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError

if TYPE_CHECKING:
    from hilmesh.characterize.predict import Prediction

# The loops a run may trace (hilmesh.characterize.simulate.LOOPS; spelled here so that
# `hilmesh --help` does not import the simulation and pint).
LOOPS: tuple[str, ...] = ("prototype", "hardware")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "similarity",
        help="predict the HIL error of a hardware unit from its pi-groups, and which cause "
        "(a group, or the hardware's window) is to blame",
        description="Simulate the prototype and the scaled hardware model on a vehicle's cycle; "
        "report each output's error (prototype units) and each cause's part.",
    )
    p.add_argument("prototype", metavar="PROTOTYPE", help="rating name or TOML path")
    p.add_argument("hardware", metavar="HARDWARE", help="rating name or TOML path (same kind)")
    p.add_argument("--cycle", help="drive cycle (default: the kind's thesis cycle)")
    p.add_argument("--vehicle", help="vehicle preset or TOML (default: the kind's thesis vehicle)")
    p.add_argument("--dt", type=float, default=0.05, metavar="S", help="step (default 0.05 s)")
    p.add_argument("--duration", type=float, metavar="S", help="simulate only the first S s")
    p.add_argument("--repeat", type=int, default=1, metavar="N", help="drive the cycle N times")
    p.add_argument(
        "--target",
        type=float,
        default=0.1,
        metavar="PCT",
        help="error budget per group, %% of the reference (a storage unit's initial voltage, "
        "else the output's scale), for the allowed H/P (0.1)",
    )
    start = p.add_mutually_exclusive_group()
    start.add_argument("--ocv", type=float, metavar="V", help="battery: initial pack OCV")
    start.add_argument("--soc", type=float, metavar="X", help="battery: initial state of charge")
    p.add_argument(
        "--initial",
        action="append",
        default=[],
        metavar="STATE=X",
        help="an initial state of the prototype (SI), e.g. V_OC=2.2 or T=0.5 (repeatable)",
    )
    p.add_argument(
        "--time-scaling", action="store_true", help="map time by tau_H/tau_P (default real time)"
    )
    p.add_argument(
        "--loop",
        choices=LOOPS,
        default="prototype",
        help="close the vehicle's loop on the prototype (default) or on the hardware (as the mesh)",
    )
    p.add_argument(
        "--no-window",
        action="store_true",
        help="ignore the hardware's limits (the thesis's simulations had none)",
    )
    p.add_argument(
        "--limit",
        action="append",
        default=[],
        metavar="SIG=LO,HI",
        help="the hardware's window of one signal, with units (as a rig's limits), e.g. "
        "'Omega=-5000 rpm,5000 rpm' (repeatable)",
    )
    p.add_argument("--no-sensitivity", action="store_true", help="the total error only")
    p.add_argument("--no-pairs", action="store_true", help="no pairwise runs")
    p.add_argument("--csv", metavar="FILE", help="write the trace (t, inputs, X_P, X_H, error)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _pairs(items: list[str], option: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or not name.strip() or not value.strip():
            raise ConfigError(option, f"give NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def _initial(items: list[str]) -> dict[str, float]:
    out = {}
    for name, text in _pairs(items, "--initial").items():
        try:
            out[name] = float(text)
        except ValueError:
            raise ConfigError(f"--initial {name}", f"must be a number (SI), got {text!r}") from None
        if not math.isfinite(out[name]):
            raise ConfigError(f"--initial {name}", f"must be finite, got {text!r}")
    return out


def run(args: argparse.Namespace) -> int:
    from hilmesh.characterize.predict import predict
    from hilmesh.characterize.report import text_report
    from hilmesh.characterize.runs import Request, check_followed, prepare

    if not (math.isfinite(args.target) and args.target > 0):
        raise ConfigError("--target", f"must be a positive percentage, got {args.target}")
    prep = prepare(
        Request(
            args.prototype,
            args.hardware,
            vehicle=args.vehicle,
            cycle=args.cycle,
            dt=args.dt,
            duration=args.duration,
            repeat=args.repeat,
            soc=args.soc,
            ocv=args.ocv,
            initial=_initial(args.initial),
            time_scaling=args.time_scaling,
            loop=args.loop,
            window=not args.no_window,
            limits=_pairs(args.limit, "--limit"),
        )
    )
    pred = predict(
        prep.setup,
        prep.prototype,
        prep.hardware,
        sensitivity=not args.no_sensitivity,
        pairs=not (args.no_pairs or args.no_sensitivity),
        target_pct=args.target,
    )
    check_followed(pred.trip, pred.component)
    if args.csv:
        _write_trace(args.csv, pred)
    out = pred.to_dict()
    if prep.initial_ocv is not None:
        out["initial_ocv_v"] = prep.initial_ocv
    if args.json:
        print(json.dumps(out))
    else:
        print(text_report(out, abs(pred.error.initial) if pred.storage else None))
    return 0


def _write_trace(path: str, pred: Prediction) -> None:
    tr = pred.trace
    columns: list[tuple[str, Any]] = [("t", tr.t)]
    columns += [(f"{s}_P", tr.inputs[s]) for s in tr.inputs]
    for s in tr.prototype:
        columns += [(f"{s}_P", tr.prototype[s]), (f"{s}_H_rescaled", tr.hardware[s])]
        columns.append((f"{s}_error", tr.errors(s)))
    try:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow([name for name, _ in columns])
            for row in zip(*(col for _, col in columns), strict=True):
                w.writerow([f"{x:.9g}" for x in row])
    except OSError as exc:
        raise ConfigError(path, f"cannot write: {exc.strerror or exc}") from None
