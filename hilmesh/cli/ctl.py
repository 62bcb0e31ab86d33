"""`hilmesh ctl ...`: ask the coordinator of a rig for its status or to act on a binding;
follow its events; watch a refreshing status table."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from hilmesh.cli.common import add_rig_options, client_session, rig_from_args
from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, decode_obj, encode_obj
from hilmesh.mesh.keys import Keys

EPILOG = """\
examples:
  hilmesh ctl --rig deploy/rigs/battery.toml status
  hilmesh ctl --rig deploy/rigs/battery.toml switch battery model      # or hardware
  hilmesh ctl --rig deploy/rigs/battery.toml offline battery           # online, arm, reset
  hilmesh ctl --rig deploy/rigs/battery.toml events --follow           # recorded, then live
  hilmesh ctl --rig deploy/rigs/battery.toml watch                     # refreshing table
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    raw = argparse.RawDescriptionHelpFormatter
    p = subparsers.add_parser(
        "ctl",
        help="status and control of a running coordinator, its events, a live status table",
        description="Status and control of a running rig's coordinator.",
        epilog=EPILOG,
        formatter_class=raw,
    )
    add_rig_options(p)
    p.add_argument("--timeout", type=float, default=3.0, metavar="S")
    sub = p.add_subparsers(dest="op", required=True, metavar="OP")
    st = sub.add_parser(
        "status",
        help="every binding's source, gains, counters and faults",
        epilog="example: hilmesh ctl --rig RIG status --json",
    )
    st.add_argument("--json", action="store_true")
    sw = sub.add_parser(
        "switch",
        help="move a binding to its hardware or its model",
        epilog="example: hilmesh ctl --rig RIG switch battery model",
    )
    sw.add_argument("binding")
    sw.add_argument("to", choices=("hardware", "model"))
    sw.add_argument(
        "--now",
        action="store_true",
        help="to hardware: join at the next step without the rest step and re-alignment (the "
        "mixer absorbs the offset; for a unit that must not be brought to rest under load)",
    )
    sw.add_argument("--json", action="store_true")
    for op, text in (
        ("arm", "arm the binding's station"),
        ("online", "bring the binding's hardware on line"),
        ("offline", "take the binding's hardware off line"),
        ("reset", "clear a binding's latched fault"),
    ):
        q = sub.add_parser(op, help=text, epilog=f"example: hilmesh ctl --rig RIG {op} battery")
        q.add_argument("binding")
        q.add_argument("--json", action="store_true")
    sub.add_parser(
        "stop", help="stop the coordinator", epilog="example: hilmesh ctl --rig RIG stop"
    )
    ev = sub.add_parser(
        "events",
        help="the last events of the rig's recording; with --follow, then live ones",
        description="Print the last events of the newest recording of the rig (in --log, or the "
        "rig's [record] out_dir); with --follow, keep printing live events until Ctrl-C.",
        epilog="examples:\n  hilmesh ctl --rig RIG events -n 50\n"
        "  hilmesh ctl --rig RIG events --follow --kind fault --kind transfer",
        formatter_class=raw,
    )
    ev.add_argument("-f", "--follow", action="store_true", help="then print live events")
    ev.add_argument("-n", "--lines", type=int, default=20, metavar="N", help="recorded (20)")
    ev.add_argument("--log", metavar="FILE|DIR", help="recording to read (default: out_dir)")
    ev.add_argument("--kind", action="append", metavar="KIND", help="only events of KIND")
    ev.add_argument("--for", dest="duration", type=float, metavar="S", help="follow S s only")
    ev.add_argument("--json", action="store_true", help="one JSON object per line")
    w = sub.add_parser(
        "watch",
        help="a status table refreshed every second",
        epilog="example: hilmesh ctl --rig RIG watch --interval 0.5",
    )
    w.add_argument("--interval", type=float, default=1.0, metavar="S", help="refresh (1 s)")
    w.add_argument("--count", type=int, metavar="N", help="stop after N tables")
    p.set_defaults(func=run)


def request(rig_args: argparse.Namespace, req: dict[str, Any], timeout: float) -> dict[str, Any]:
    rig = rig_from_args(rig_args)
    with client_session(rig) as session:
        key = Keys(rig.name).ctl()
        for reply in session.get(key, payload=encode_obj(req), timeout=timeout):
            if reply.ok is None:
                err = reply.err.payload.to_string() if reply.err is not None else "no reply"
                raise HilmeshError(f"coordinator error: {err}")
            try:
                return decode_obj(reply.ok.payload.to_bytes())
            except CodecError as exc:
                raise HilmeshError(f"unreadable reply from the coordinator: {exc}") from None
    raise HilmeshError(
        f"no coordinator answered on {key} within {timeout:g} s "
        f"(is `hilmesh coordinator --rig {rig.path}` running?)"
    )


def _dash(value: Any) -> str:
    return "-" if value in (None, "") else str(value)


def run(args: argparse.Namespace) -> int:
    if args.op == "events":
        from hilmesh.cli.ctl_events import run_events

        return run_events(args)
    if args.op == "watch":
        return _watch(args)
    req: dict[str, Any] = {"op": args.op}
    if hasattr(args, "binding"):
        req["binding"] = args.binding
        _check_binding(args)
    if args.op == "switch":
        req["to"] = args.to
        if args.now:
            req["rest"] = False
    reply = request(args, req, args.timeout)
    if not reply.get("ok", False):
        raise HilmeshError(reply.get("error", "refused"))
    if getattr(args, "json", False):
        print(json.dumps(reply, indent=2))
    elif args.op == "status":
        _print_status(reply)
    elif args.op == "stop":
        print("coordinator: stopping (bindings answer their pending steps, stations go safe)")
    else:
        print(
            f"{args.op} {req['binding']}: source {_dash(reply.get('source'))}, "
            f"state {_dash(reply.get('state'))}, fault {_dash(reply.get('fault'))}"
        )
    return 0


def _check_binding(args: argparse.Namespace) -> None:
    """An unknown binding is a one-line error with a suggestion, before any network."""
    from hilmesh.view.services import did_you_mean

    rig = rig_from_args(args)
    if args.binding not in rig.bindings:
        known = list(rig.bindings)
        raise HilmeshError(
            f"rig {rig.name} has no binding {args.binding!r} (bindings: "
            f"{', '.join(known) or 'none'}){did_you_mean(args.binding, known)}"
        )


def _print_status(st: dict[str, Any]) -> None:
    print(f"rig {st['rig']}  sync {st['sync']}  step {st['step'] * 1000:g} ms")
    for name, b in st["bindings"].items():
        c = b["counters"]
        gains = ", ".join(f"{n} x{g:.4g}" for n, g in {**b["inputs"], **b["outputs"]}.items())
        print(
            f"  {name}: source {b['source']}, state {b['state']}, fault {_dash(b['fault'])}, "
            f"station {_dash(b['station'])} ({b['hardware'] or 'model only'})"
        )
        print(f"    gains {gains or '-'}; time x{b['time_factor']:.4g}")
        print(
            f"    steps {c['steps']}, commands {c['commands']}, measurements "
            f"{c['measurements']}, clamped {c['clamped']}, late {c['late']}, malformed "
            f"{c['malformed']}, transfers {c['transfers']}, faults {c['faults']}"
        )
    for name, link in st.get("links", {}).items():
        p50, p99 = link.get("p50_us"), link.get("p99_us")
        lat = "no samples yet" if p50 is None else f"p50 {p50} us, p99 {p99} us"
        print(f"  link {name}: {lat} ({link['count']} samples)")


def _watch(args: argparse.Namespace) -> int:
    import time

    from hilmesh.mesh.session import stop_on_signals
    from hilmesh.view.ask import ask_many
    from hilmesh.view.status import build_status, status_lines

    if not args.interval > 0:
        raise HilmeshError(f"--interval must be > 0, got {args.interval:g}")
    rig = rig_from_args(args)
    keys = Keys(rig.name)
    tty = sys.stdout.isatty()
    n = 0
    with stop_on_signals() as stop, client_session(rig) as session:
        while not stop.is_set():
            started = time.monotonic()
            requests = {"": (keys.ctl(), {"op": "status"})}
            requests.update({s: (keys.info(s), {}) for s in rig.stations})
            replies = ask_many(session, requests, min(args.timeout, max(0.2, args.interval)))
            ctl = replies.pop("", None)
            status = build_status(rig, ctl if ctl and ctl.get("ok") else None, replies)
            head = f"rig {rig.name}  {time.strftime('%H:%M:%S')}  (every {args.interval:g} s)"
            text = "\n".join([head, *status_lines(status)])
            print(("\x1b[H\x1b[2J" if tty else "") + text + ("" if tty else "\n"), flush=True)
            n += 1
            if args.count and n >= args.count:
                break
            stop.wait(max(0.0, args.interval - (time.monotonic() - started)))
    return 0
