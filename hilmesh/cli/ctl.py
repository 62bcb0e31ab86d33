"""`hilmesh ctl RIG ...`: ask the coordinator of a rig for its status or to act on a binding;
follow its events; watch a refreshing status table.

A verb answers once its outcome is in, like `ros2 lifecycle set` or `systemctl start`: `switch
RIG b hardware` returns when the binding is on the hardware (or has failed to get there), with
its new source and state; `--no-wait` returns as soon as the coordinator has taken the verb.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

from hilmesh.cli.common import RigRef, RigThenVerb, add_rig_options
from hilmesh.errors import HilmeshError
from hilmesh.mesh.vocab import Source

if TYPE_CHECKING:
    import zenoh

USAGE = "hilmesh ctl [RIG] VERB ... [--rig FILE] [--connect ENDPOINT] [--timeout S]"
EPILOG = """\
examples:
  hilmesh ctl deploy/rigs/battery.toml status
  hilmesh ctl deploy/rigs/battery.toml switch battery model      # or hardware
  hilmesh ctl deploy/rigs/battery.toml offline battery           # online, arm, reset
  hilmesh ctl deploy/rigs/battery.toml events --follow           # recorded, then live
  hilmesh ctl deploy/rigs/battery.toml watch                     # refreshing table
  hilmesh ctl deploy/rigs/battery.toml mark "contactor opened"   # a marker event
  hilmesh ctl deploy/rigs/battery.toml inject cycler offset value="2 V" --for 5
  hilmesh ctl deploy/rigs/battery.toml clear cycler              # every inserted fault
  hilmesh ctl deploy/rigs/battery.toml set battery.T_b "1 s"     # a tunable the rig declares
  hilmesh ctl deploy/rigs/battery.toml get                       # every tunable, its value
  hilmesh ctl status --rig deploy/rigs/battery.toml              # --rig before or after VERB

switch, online, offline, arm and reset print the binding once the verb is done (on line: after
the rest step and the join); exit 0 done, 1 not done (a fault, or not within --timeout), 2
refused or a usage error.
"""
ACTS = {
    "arm": "arm the binding's station",
    "online": "bring the binding's hardware on line (arm, one step at rest, align, join)",
    "offline": "take the binding's hardware off line (the model answers, the station goes safe)",
    "reset": "clear a binding's latched fault",
}
POLL_S = 0.01
"""How often the on-line sequence's progress is asked for (s)."""


def _shared(p: argparse.ArgumentParser, suppress: bool) -> None:
    """The options of `ctl` itself, accepted after the verb too."""
    add_rig_options(p, suppress=suppress)
    p.add_argument(
        "--timeout",
        type=float,
        default=argparse.SUPPRESS if suppress else 3.0,
        metavar="S",
        help="wait S s for the reply, and again for the outcome (3)",
    )


def _verb(sub: argparse._SubParsersAction, name: str, text: str, example: str) -> Any:
    q = sub.add_parser(name, help=text, description=text[:1].upper() + text[1:] + ".")
    q.epilog = f"example: hilmesh ctl RIG {example}"
    _shared(q, suppress=True)
    return q


def _acting(q: argparse.ArgumentParser) -> None:
    q.add_argument("--json", action="store_true", help="print the binding's final state as JSON")
    q.add_argument(
        "--no-wait",
        dest="wait",
        action="store_false",
        help="return once the coordinator has taken the verb (an on-line sequence goes on)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    raw = argparse.RawDescriptionHelpFormatter
    p = subparsers.add_parser(
        "ctl",
        help="status and control of a running coordinator, its events, a live status table",
        description="Status and control of a running rig's coordinator.",
        usage=USAGE,
        epilog=EPILOG,
        formatter_class=raw,
    )
    _shared(p, suppress=False)
    sub = p.add_subparsers(
        dest="op", required=True, metavar="[RIG] VERB", action=RigThenVerb, prog="hilmesh ctl [RIG]"
    )
    st = _verb(sub, "status", "every binding's source, gains, counters and faults", "status")
    st.add_argument("--json", action="store_true")
    sw = _verb(sub, "switch", "move a binding to its hardware or its model", "switch battery model")
    sw.add_argument("binding", metavar="BINDING")
    sw.add_argument("to", choices=(Source.HARDWARE, Source.MODEL))
    sw.add_argument(
        "--now",
        action="store_true",
        help="to hardware: join at the next step without the rest step and re-alignment (the "
        "mixer absorbs the offset; for a unit that must not be brought to rest under load)",
    )
    _acting(sw)
    for op, text in ACTS.items():
        q = _verb(sub, op, text, f"{op} battery")
        q.add_argument("binding", metavar="BINDING")
        _acting(q)
    _verb(sub, "stop", "stop the coordinator", "stop")
    mk = _verb(sub, "mark", "put a marker event with a text in the run's recording", 'mark "x"')
    mk.add_argument("text", metavar="TEXT")
    from hilmesh.cli.ctl_events import add_events
    from hilmesh.cli.ctl_faults import add_verbs

    add_verbs(sub, _verb)

    add_events(_verb(sub, "events", "the last events of the rig's recording", "events -n 50"))
    w = _verb(sub, "watch", "a status table refreshed every second", "watch --interval 0.5")
    w.add_argument("--interval", type=float, default=1.0, metavar="S", help="refresh (1 s)")
    w.add_argument("--count", type=int, metavar="N", help="stop after N tables")
    p.set_defaults(func=run, rig_positional=True)


def rig_ref(args: argparse.Namespace) -> RigRef:
    from hilmesh.cli.common import connect_of, peek_rig, rig_path

    path = rig_path(args)
    assert path is not None
    return peek_rig(path, connect_of(args))


def ask(session: zenoh.Session, rig: RigRef, req: dict[str, Any], timeout: float) -> dict:
    """The coordinator's reply to `req`; an error it answers with (ok false) is raised."""
    from hilmesh.mesh.keys import Keys
    from hilmesh.view.ask import NoAnswer
    from hilmesh.view.ask import ask as query

    key = Keys(rig.name).ctl()
    try:
        reply = query(session, key, req, timeout)
    except NoAnswer as exc:
        if "no answer" not in str(exc):
            raise HilmeshError(f"coordinator error: {exc}") from None
        raise HilmeshError(
            f"no coordinator answered on {key} within {timeout:g} s "
            f"(is `hilmesh coordinator {rig.path}` running?)"
        ) from None
    if not reply.get("ok", False):
        raise HilmeshError(reply.get("error", "refused"))
    return reply


def _dash(value: Any) -> str:
    return "-" if value in (None, "") else str(value)


def run(args: argparse.Namespace) -> int:
    if args.op == "events":
        from hilmesh.cli.ctl_events import run_events

        return run_events(args)
    if args.op == "watch":
        return _watch(args)
    from hilmesh.cli.common import operator_session

    rig = rig_ref(args)
    if args.op in ("inject", "clear", "set", "get"):
        from hilmesh.cli.ctl_faults import run_verb

        return run_verb(args, rig)
    req: dict[str, Any] = {"op": args.op}
    if hasattr(args, "binding"):
        req["binding"] = args.binding
        _check_binding(rig, args.binding)
    if args.op == "mark":
        req["text"] = args.text
    if args.op == "switch":
        req["to"] = args.to
        if args.now:
            req["rest"] = False
    with operator_session(rig.connect) as session:
        reply = ask(session, rig, req, args.timeout)
        if "binding" in req and args.wait:
            reply = settle(session, rig, reply, args.timeout)
    if args.op == "status":
        print(json.dumps(_shown(reply), indent=2) if args.json else "\n".join(status_text(reply)))
        return 0
    if args.op == "mark":
        print(f"marker at step {_dash(reply.get('k'))}: {reply.get('marker')}")
        return 0
    if args.op == "stop":
        print("coordinator: stopping (bindings answer their pending steps, stations go safe)")
        return 0
    done, text = outcome(req, reply, args.wait)
    if args.json:
        print(json.dumps({**_shown(reply), "done": done, "outcome": text}, indent=2))
    else:
        line = (
            f"{args.op} {args.binding}: {text} (source {_dash(reply.get('source'))}, "
            f"state {_dash(reply.get('state'))}, fault {_dash(reply.get('fault'))})"
        )
        print(line if done else f"hilmesh ctl: {line}", file=sys.stdout if done else sys.stderr)
    return 0 if done else 1


def _joining(reply: dict[str, Any]) -> bool:
    """On the way to the hardware in a run that steps (the next step finishes it). A
    coordinator that does not say `joining` (an older one) is read from its state."""
    joining = reply.get(
        "joining", reply.get("want_online") or reply.get("state") == "preconditioning"
    )
    return bool(joining) and bool(reply.get("run", True))


def settle(session: zenoh.Session, rig: RigRef, reply: dict, timeout: float) -> dict:
    """Ask for the binding again until its on-line sequence is over, or `timeout` s pass."""
    import time

    deadline = time.monotonic() + timeout
    req = {"op": "status", "binding": reply["binding"]}
    while _joining(reply) and time.monotonic() < deadline:
        time.sleep(POLL_S)
        reply = ask(session, rig, req, max(0.1, deadline - time.monotonic()))
    return reply


def outcome(req: dict[str, Any], reply: dict[str, Any], waited: bool) -> tuple[bool, str]:
    """(done, what happened) for an acting verb's final reply."""
    op, state, note = req["op"], reply.get("state"), reply.get("note")
    joining = reply.get("joining", reply.get("want_online") or state == "preconditioning")
    if op == "online" or (op == "switch" and req.get("to") == Source.HARDWARE):
        if state == "online":
            return True, note if note == "already on the hardware" else "on the hardware"
        if not waited and joining:
            return True, "on-line sequence started; joins the hardware at the next step"
        if joining and not reply.get("run", True):
            return True, "armed; joins the hardware at the first step of the next run (no run now)"
        if joining:
            return False, "not on the hardware yet: the on-line sequence is still going on"
        if state == "fault":
            return False, f"did not go on line: {reply.get('fault')}"
        return False, "did not go on line: back on the model"
    if op in ("offline", "switch"):
        if state == "fault":
            return True, "on the model (a latched fault; `reset` clears it)"
        if not reply.get("station"):
            return True, "on the model (no station)"
        return True, "on the model, station commanded safe"
    if op == "arm":
        return True, "station armed"
    if op == "reset":
        return True, note or "fault cleared, on the model"
    return True, note or "done"


def _check_binding(rig: RigRef, binding: str) -> None:
    """An unknown binding is a one-line error with a suggestion, before any network."""
    if binding not in rig.bindings:
        from hilmesh.view.services import did_you_mean

        known = list(rig.bindings)
        raise HilmeshError(
            f"rig {rig.name} has no binding {binding!r} (bindings: "
            f"{', '.join(known) or 'none'}){did_you_mean(binding, known)}"
        )


def shown_counters(c: dict[str, Any], late: Any = None) -> dict[str, Any]:
    """A binding's counters as `ctl` shows them, with `late`: its late steps as the sim host
    counts them (the binding's reply carries them beside its counters). A coordinator of an
    older build counted stray measurements as `late`: shown as `unmatched_meas`, never as late
    steps."""
    out = dict(c)
    if "unmatched_meas" not in out and "late" in out:
        out["unmatched_meas"] = out.pop("late")
    if isinstance(late, int):
        out["late"] = late
    return out


def _counters_line(c: dict[str, Any]) -> str:
    names: tuple[str, ...] = ("steps", "late", "commands", "measurements", "unmatched_meas")
    names += ("clamped", "malformed")
    names += ("transfers", "faults")
    return ", ".join(f"{n} {c[n]}" for n in names if n in c)


def _shown(reply: dict[str, Any]) -> dict[str, Any]:
    """A reply with every binding's counters as shown."""
    out = dict(reply)
    if isinstance(out.get("counters"), dict):
        out["counters"] = shown_counters(out["counters"], out.get("late"))
    if isinstance(out.get("bindings"), dict):
        out["bindings"] = {n: _shown(b) for n, b in out["bindings"].items()}
    return out


def status_text(st: dict[str, Any]) -> list[str]:
    from hilmesh.view.status import fault_text

    lines = [f"rig {st['rig']}  sync {st['sync']}  step {st['step'] * 1000:g} ms"]
    for name, b in st["bindings"].items():
        gains = ", ".join(f"{n} x{g:.4g}" for n, g in {**b["inputs"], **b["outputs"]}.items())
        lines += [
            f"  {name}: source {b['source']}, state {b['state']}, fault {fault_text(b)}, "
            f"station {_dash(b['station'])} ({b['hardware'] or 'model only'})",
            f"    gains {gains or '-'}; time x{b['time_factor']:.4g}",
            f"    {_counters_line(shown_counters(b['counters'], b.get('late')))}",
        ]
    for name, link in st.get("links", {}).items():
        p50, p99 = link.get("p50_us"), link.get("p99_us")
        lat = "no samples yet" if p50 is None else f"p50 {p50} us, p99 {p99} us"
        lines.append(f"  link {name}: {lat} ({link['count']} samples)")
    return lines


def _watch(args: argparse.Namespace) -> int:
    import time

    from hilmesh.cli.common import client_session, rig_from_args
    from hilmesh.mesh.keys import Keys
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
