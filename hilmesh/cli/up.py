"""`hilmesh up RIG`: bring a whole rig up on this machine, run it, bring it down in order."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "up",
        help="bring a whole rig up on this machine (router, stations, coordinator, recorder, "
        "sim host) and run it",
        description="Start every node of a rig in the processes its [processes] table names "
        "(one each otherwise), the sim host last once all are ready; print each node's "
        "readiness and the run's progress; stop them in order at the end of the run or on "
        "Ctrl-C (twice: at once, instruments still safe). Exit 0 only if every node ended "
        "cleanly.",
        epilog="examples:\n  hilmesh up deploy/rigs/battery.toml\n"
        "  hilmesh up deploy/rigs/battery.toml --router tcp/127.0.0.1:0 --json\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("rig", metavar="RIG", help="rig TOML file")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--router",
        metavar="ENDPOINT",
        help="start a router at ENDPOINT and connect every node to it (port 0: a free port); "
        "default: the rig's [mesh] connect, with a router started there if none listens",
    )
    where.add_argument(
        "--no-router", action="store_true", help="use the router the rig names; start none"
    )
    p.add_argument(
        "--out", metavar="DIR", default="recordings", help="recordings (default ./recordings)"
    )
    p.add_argument("--steps", type=int, metavar="N", help="stop the run after N steps")
    p.add_argument(
        "--view-port",
        type=int,
        metavar="N",
        help='the live view\'s port, when [processes] places "view" (default 8765)',
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the run's summary, each node's status and the recordings as JSON, last",
    )
    p.set_defaults(func=run)


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@contextlib.contextmanager
def _router(endpoint: str, start: bool, rig_name: str) -> Iterator[tuple[str, Any]]:
    """A router at `endpoint` (started here if asked), and a session to watch the rig with."""
    from hilmesh.cli.router import log_node
    from hilmesh.mesh.config import resolve_port_zero, session_config
    from hilmesh.mesh.session import open_session

    if start:
        endpoint = resolve_port_zero(endpoint)
        conf = session_config("router", listen=[endpoint])
    else:
        conf = session_config("client", connect=[endpoint])
    with open_session(conf) as session:
        if start:
            _say(f"hilmesh up: router listening on {endpoint}")

            session.liveliness().declare_subscriber("hil/*/alive/*", log_node, history=True)
        yield endpoint, session


def _serving(session: Any, timeout: float = 1.0) -> dict[str, list[str]]:
    """The rigs a router serves now: rig -> the nodes whose tokens are alive."""
    from hilmesh.mesh.keys import InvalidKey, parse_key

    out: dict[str, list[str]] = {}
    for reply in session.liveliness().get("hil/*/alive/*", timeout=timeout):
        if reply.ok is None:
            continue
        try:
            info = parse_key(reply.ok.key_expr)
        except InvalidKey:
            continue
        out.setdefault(info.rig, []).append(info.name)
    return out


def run(args: argparse.Namespace) -> int:
    from hilmesh.launch import Launcher
    from hilmesh.mesh.codec import CodecError, decode_obj
    from hilmesh.mesh.keys import Keys
    from hilmesh.mesh.session import stop_on_signals
    from hilmesh.rig import check, load_rig
    from hilmesh.up import Up, listening

    rig = load_rig(args.rig)
    check(rig)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    endpoint = args.router or rig.connect[0]
    start_router = bool(args.router) or (not args.no_router and not listening(endpoint))
    t0 = time.monotonic()
    with stop_on_signals() as stop, _router(endpoint, start_router, rig.name) as (ep, session):
        if not start_router:
            serving = _serving(session)
            if rig.name in serving:
                raise HilmeshError(
                    f"rig {rig.name!r} is already up on the router at {ep} (alive: "
                    f"{', '.join(sorted(serving[rig.name]))}): stop it first"
                )
            others = ", ".join(sorted(serving)) or "no other rig"
            _say(f"hilmesh up: joining the router at {ep} (serving {others})")
        shown = [0.0]

        def on_event(smp: Any) -> None:
            try:
                ev = decode_obj(smp.payload.to_bytes())
            except CodecError:
                return
            kind = ev.get("kind")
            if kind == "progress" and time.monotonic() - shown[0] >= 2.0:
                shown[0] = time.monotonic()
                k, n = int(ev.get("k") or 0), max(1, int(ev.get("n") or 1))
                _say(f"hilmesh up: {rig.name}: step {k} of {n} ({100 * k / n:.0f} %)")
            elif kind in ("fault", "mesh_lost", "mesh_back", "shadow_aligned", "online", "run_end"):
                detail = {k: v for k, v in ev.items() if k not in ("kind", "wall", "source")}
                _say(f"hilmesh up: {rig.name}: {ev.get('source')}: {kind} {detail}")

        session.declare_subscriber(Keys(rig.name).events(), on_event)
        with Launcher(out / "logs") as launcher:
            up = Up(rig, ep, launcher, out, log=_say, steps=args.steps, view_port=args.view_port)
            try:
                up.start()
            except HilmeshError as exc:
                _say(f"hilmesh up: error: {exc}")
                up.stop()
                return 2
            _say(f"hilmesh up: {rig.name}: every node ready after {time.monotonic() - t0:.1f} s")
            up.wait(stop)
            up.stop(getattr(stop, "urgent", None))
    result = up.result()
    for node, r in result["nodes"].items():
        if r["status"] not in (0, None):
            _say(f"hilmesh up: {node} ended with status {r['status']}: {r.get('error', '')}")
    for name, counts in (result.get("bindings") or {}).items():
        if counts.get("local") or counts.get("model", 0) > 1:
            _say(
                f"hilmesh up: binding {name}: {counts.get('hardware', 0)} steps answered by the "
                f"hardware, {counts.get('model', 0)} by the model, {counts.get('local', 0)} by "
                "the sim host's local model"
            )
    for path in result["recordings"]:
        _say(f"hilmesh up: recorded {path}")
    if args.json:
        print(json.dumps(result, default=str), flush=True)
    return 0 if up.clean else 1
