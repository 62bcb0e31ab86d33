"""`hilmesh validate`: the thesis's simulation cases (chapters 2-4) beside the thesis's numbers.

Each case (Sec. 2.3 motor, Sec. 3.2 NiMH packs and NiMH against Li-ion, Sec. 4.3 engine,
Sec. 4.4 fuel cell) runs with the packaged ratings and vehicles, without a hardware window as the
thesis ran it and with the hardware rating's window as a mesh run would, and prints its figures
beside the thesis's with a sentence on why they differ.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from hilmesh.errors import ConfigError

CASE_KEYS = ("motor", "nimh", "nimh-30s", "li-ion", "engine", "fuelcell", "fuelcell-ts")
"""hilmesh.characterize.thesis.case_keys(), spelled here so `hilmesh --help` stays fast (the
cases import the simulation and pint); a test keeps the two equal."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "validate",
        help="rerun the thesis's simulation cases (motor, batteries, engine, fuel cell) and "
        "print each result beside the thesis's number",
        description="The thesis's chapter 2-4 simulation cases with the packaged ratings and "
        "vehicles: each figure as the thesis printed it, ours without a hardware window (as the "
        "thesis ran it) and with the hardware rating's window, and why they differ.",
    )
    p.add_argument(
        "--case",
        action="append",
        choices=CASE_KEYS,
        metavar="CASE",
        help=f"run only this case (repeatable; {', '.join(CASE_KEYS)})",
    )
    p.add_argument("--dt", type=float, default=0.05, metavar="S", help="step (default 0.05 s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilmesh.characterize.thesis import cases, run_case

    if not args.dt > 0:
        raise ConfigError("--dt", f"must be a positive number of seconds, got {args.dt}")
    results = []
    for case in cases(args.case):
        outcome = run_case(case, dt=args.dt)
        results.append(outcome.to_dict())
        if not args.json:
            print(_text(results[-1]), flush=True)
    if args.json:
        print(json.dumps({"dt": args.dt, "cases": results}))
    return 0


def _value(x: float | None, unit: str, scale: float = 1.0) -> str:
    from hilmesh.characterize.report import display

    if x is None:
        return "-"
    shown, f = display(unit)
    if abs(x) < 1e-9 * max(abs(scale), 1.0):
        return f"0 {shown} (rounding)"
    return f"{x * f:.4g} {shown}"


def _text(d: dict[str, Any]) -> str:
    from hilmesh.characterize.thesis import STAT_LABEL

    window = d["window"]
    lines = [
        f"{d['section']} {d['case']}: {d['title']}",
        f"  {d['prototype']} by {d['hardware']}, {d['vehicle']} on {d['cycle']}, "
        f"{d['duration']:g} s at dt {d['dt']:g} s"
        + (", time scaled" if d["time_scaling"] else ", real time"),
        f"  {'figure':<26} {'thesis':>14} {'ours, no window':>22} {'ours, hardware window':>24}",
    ]
    for f in d["figures"]:
        u = f["unit"]
        with_window = _value(f["ours_with_window"], u)
        if f["ours_with_window"] is None and window["trip"] is not None:
            with_window = f"stops at {window['trip']['t']:.1f} s"
        label = f"{f['signal']} {STAT_LABEL[f['stat']]}"
        thesis = "none printed" if f["thesis"] is None else _value(f["thesis"], u)
        lines.append(f"  {label:<26} {thesis:>14} {_value(f['ours'], u):>22} {with_window:>24}")
    if d["groups"]:
        groups = "; ".join(
            f"{g['group']} {g['formula'].split(':')[0]} H/P {_ratio(g)}"
            + ("" if g["share"] is None else f" ({100 * g['share']:.0f} %)")
            for g in d["groups"]
        )
        lines.append(f"  groups: {groups}")
    else:
        lines.append("  groups: none (the scaling forces every group of this kind)")
    g = d["gains"]
    scaling = [
        "inputs " + ", ".join(f"{n}_H = {n}_P x {v:.4g}" for n, v in g["inputs"].items()),
        "outputs " + ", ".join(f"{n}_P = {n}_H x {v:.4g}" for n, v in g["outputs"].items()),
    ]
    scaling += [f"time t_H = t_P x {v:.4g}" for v in g["time"].values()]
    lines.append(f"  scaling ({d['table']}): {'; '.join(scaling)}")
    lines.append(f"  why: {d['why']}")
    return "\n".join(lines) + "\n"


def _ratio(g: dict[str, Any]) -> str:
    lo, hi = g["ratio_range"]
    if hi - lo > 1e-6 * max(abs(hi), 1.0):
        return f"{lo:.3f}-{hi:.3f}"
    return f"{lo:.4f}"
