"""`hilmesh rt check`: the machine's floor for a real-time rig, under the rig's own settings."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "rt",
        help="real time: the machine's floor at a step rate (`rt check`)",
        description="Measure what this machine gives a real-time rig: the wake-up latency of a "
        "loop paced on an absolute clock (and cyclictest's, where installed), and a raw paced "
        "Zenoh round trip between two processes; p50/p99/p99.9/max and the share over the "
        "step's budget, under the rig's [realtime] settings; then a verdict with what to change.",
        epilog="examples:\n  hilmesh rt check --rate 1000 --seconds 10\n"
        "  hilmesh rt check --rig deploy/rigs/battery.toml --rt\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    c = verbs.add_parser("check", help="measure the floor and give a verdict")
    c.add_argument("--rig", metavar="RIG", help="take the rate and [realtime] from this rig")
    c.add_argument(
        "--rate", type=float, metavar="HZ", help="step rate (default: the rig's, or 1000)"
    )
    c.add_argument("--seconds", type=float, default=10.0, metavar="S", help="per measure (10)")
    on = c.add_mutually_exclusive_group()
    on.add_argument("--rt", dest="rt", action="store_true", default=None, help="real time on")
    on.add_argument("--no-rt", dest="rt", action="store_false", help="real time off")
    c.add_argument("--no-zenoh", action="store_true", help="skip the Zenoh round trip")
    c.add_argument("--json", action="store_true", help="print the figures as JSON")
    c.set_defaults(func=check)


def check(args: argparse.Namespace) -> int:
    from hilmesh.errors import HilmeshError
    from hilmesh.mesh import roundtrip
    from hilmesh.realtime import floor, grant
    from hilmesh.realtime.config import RealtimeConfig

    rt = RealtimeConfig(enabled=True)
    rate = 1000.0
    if args.rig:
        from hilmesh.rig import load_rig

        rig = load_rig(args.rig)
        rt, rate = rig.realtime, 1.0 / rig.step
    rt = rt.with_enabled(args.rt)
    rate = args.rate or rate
    if not 0.1 <= rate <= 20000:
        raise HilmeshError(f"--rate must be between 0.1 and 20000 Hz, got {rate:g}")
    if not 0.1 <= args.seconds <= 3600:
        raise HilmeshError(f"--seconds must be between 0.1 and 3600, got {args.seconds:g}")
    g = grant.apply(rt, "rt-check")
    if args.json:
        for line in g.lines:
            print(line, file=sys.stderr, flush=True)
    info = floor.machine()
    floors = [floor.wakeups(rate, args.seconds, rt.spin_s if rt.enabled else 0.0)]
    ct = floor.cyclictest(rate, args.seconds, rt.priority if g.fifo else None)
    if ct is not None:
        floors.append(ct)
    if not args.no_zenoh:
        floors.append(roundtrip.round_trips(rate, args.seconds))
    ok, advice = floor.verdict(floors, info, g.fifo)
    report: dict[str, Any] = {
        "rate_hz": rate,
        "budget_us": round(1e6 / rate, 1),
        "seconds": args.seconds,
        "realtime": g.summary() if rt.enabled else None,
        "machine": info,
        "floors": [f.stats() for f in floors],
        "ok": ok,
        "advice": advice,
    }
    if args.json:
        print(json.dumps(report), flush=True)
        return 0 if ok else 1
    print(_text(report, g.lines), flush=True)
    return 0 if ok else 1


def _us(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v / 1000:.2f} ms" if v >= 1000 else f"{v:.0f} us"


def _text(r: dict[str, Any], granted: list[str]) -> str:
    m = r["machine"]
    steal = "?" if m["steal"] is None else f"{100 * m['steal']:.1f} %"
    lines = [
        f"hilmesh rt check: {r['rate_hz']:g} Hz (budget {_us(r['budget_us'])}), "
        f"{r['seconds']:g} s per measure",
        f"  machine: {m['cpus']} CPUs, kernel {m['kernel']} (preemption {m['preemption']}), "
        f"governor {m['governor'] or '-'}, isolated {m['isolated'] or 'none'}, load "
        f"{m['load']:.1f}, steal {steal}",
        *(f"  {line.split(': ', 1)[-1]}" for line in granted),
    ]
    for f in r["floors"]:
        over = "-" if f["over_budget"] is None else f"{100 * f['over_budget']:.3f} %"
        lines.append(
            f"  {f['what']:<56} p50 {_us(f['p50_us']):>8}  p99 {_us(f['p99_us']):>8}  "
            f"p99.9 {_us(f['p999_us']):>8}  max {_us(f['max_us']):>8}  over budget {over}"
            + (f"  ({f['note']})" if f["note"] else "")
        )
    if r["ok"]:
        lines.append("  verdict: the floor leaves a step room (every measure <= 0.1 % over budget)")
    else:
        lines.append("  verdict: too little room for this rate; change:")
        lines += [f"    - {a}" for a in r["advice"]]
    return "\n".join(lines)
