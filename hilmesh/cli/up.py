"""`hilmesh up RIG`: bring a whole rig up on this machine, run it, bring it down in order."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilmesh.errors import HilmeshError
from hilmesh.launch.lines import Lines, Watch

if TYPE_CHECKING:
    from hilmesh.rig import Rig


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "up",
        help="bring a whole rig up on this machine (router, stations, coordinator, recorder, "
        "sim host) and run it",
        description="Start every node of a rig in the processes its [processes] table names "
        "(one each otherwise), the sim host last once all are ready; print each node's "
        "readiness and the run's progress; stop them in order at the end of the run or on "
        "Ctrl-C, SIGTERM or SIGHUP (twice: at once, instruments still safe). A station lost "
        "mid-run is reported and the run goes on with its binding on the model. At the end, "
        "one line per binding and one for the run. Exit 0 only if every node ended cleanly "
        "and the run met the rig's [rig] max_late and require_hardware.",
        epilog="examples:\n  hilmesh up deploy/rigs/battery.toml\n"
        "  hilmesh up deploy/rigs/battery.toml --router tcp/127.0.0.1:0 --json\n"
        "  hilmesh up deploy/rigs/battery.toml --only station:cycler\n",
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
        "--out",
        metavar="DIR",
        help="recordings and the processes' logs (default: the rig's [record] out_dir, "
        "hilmesh-out unless it names one)",
    )
    p.add_argument(
        "--only",
        action="append",
        metavar="NODE",
        help="start only NODE (repeatable: station:NAME, recorder, ...) and join the rig's "
        "running router, e.g. to bring back a station lost mid-run; refuses if the rig is not up",
    )
    p.add_argument(
        "--site",
        metavar="NAME",
        help="bring up one site of a rig with [sites]: its router (at the site's router "
        "endpoint, or --router), linked to the other sites', and the nodes placed there",
    )
    p.add_argument(
        "--secure",
        metavar="DIR",
        help="with --site: mutual TLS on the site's router and its links, and the site's "
        "access control, from a `hilmesh certs` folder",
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
    on = p.add_mutually_exclusive_group()
    on.add_argument(
        "--rt",
        dest="rt",
        action="store_true",
        default=None,
        help="real time on: the rig's [realtime] settings (SCHED_FIFO, ...), enabled",
    )
    on.add_argument("--no-rt", dest="rt", action="store_false", help="real time off")
    p.set_defaults(func=run)


_say = Lines(sys.stderr)


_QUIET = threading.Event()


def _alive_log(rig_name: str) -> Callable[[Any], None]:
    """The router's line per node that joins or leaves; quiet while the rig stops, and
    silent on the rig's sim host leaving (the end of the run, which `up` says itself)."""
    from hilmesh.mesh.keys import InvalidKey, parse_key

    def on_alive(sample: Any) -> None:
        try:
            info = parse_key(getattr(sample, "key_expr", ""))
        except InvalidKey:
            return
        what = "joined" if str(getattr(sample, "kind", "")).endswith("PUT") else "left"
        if _QUIET.is_set() or (info.rig, info.name, what) == (rig_name, "simhost", "left"):
            return
        _say(f"hilmesh router: rig {info.rig}: {info.name} {what}")

    return on_alive


@contextlib.contextmanager
def _router(endpoint: str, start: bool, rig: Rig) -> Iterator[tuple[str, Any]]:
    """A router at `endpoint` (started here if asked, its threads at the rig's real-time
    priority), and a session to watch the rig with."""
    from hilmesh.mesh.config import resolve_port_zero, session_config
    from hilmesh.mesh.session import open_session
    from hilmesh.realtime import grant

    if start:
        endpoint = resolve_port_zero(endpoint)
        conf = session_config("router", listen=[endpoint])
        for line in grant.for_router(rig.realtime).lines:
            _say(line)
    else:
        conf = session_config("client", connect=[endpoint])
    with open_session(conf) as session:
        grant.background()
        if start:
            _say(f"hilmesh up: router listening on {endpoint}")

            log = _alive_log(rig.name)
            session.liveliness().declare_subscriber("hil/*/alive/*", log, history=True)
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
    from hilmesh.rig import check, load_rig

    rig = load_rig(args.rig)
    check(rig)
    if args.rt is not None:
        rig = dataclasses.replace(rig, realtime=rig.realtime.with_enabled(args.rt))
    out = Path(args.out or rig.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if getattr(args, "site", None):
        from hilmesh.cli.up_site import run_site

        return run_site(args, rig, out)
    if getattr(args, "secure", None):
        raise HilmeshError("--secure goes with --site (a single router: `hilmesh router --secure`)")
    if args.only:
        from hilmesh.cli.up_only import run_only

        return run_only(args, rig, out)
    return _run(args, rig, out)


def _run(args: argparse.Namespace, rig: Rig, out: Path) -> int:
    from hilmesh.launch.children import Launcher
    from hilmesh.launch.state import state_path, write_state
    from hilmesh.launch.up import Up, listening
    from hilmesh.mesh.codec import CodecError, decode_obj
    from hilmesh.mesh.keys import Keys
    from hilmesh.mesh.session import stop_on_signals

    endpoint = args.router or rig.connect[0]
    start_router = bool(args.router) or (not args.no_router and not listening(endpoint))
    t0 = time.monotonic()
    watch = Watch(rig.name, _say)
    with stop_on_signals() as stop, _router(endpoint, start_router, rig) as (ep, session):
        if not start_router:
            serving = _serving(session)
            if rig.name in serving:
                raise HilmeshError(
                    f"rig {rig.name!r} is already up on the router at {ep} (alive: "
                    f"{', '.join(sorted(serving[rig.name]))}): stop it first"
                )
            others = ", ".join(sorted(serving)) or "no other rig"
            _say(f"hilmesh up: joining the router at {ep} (serving {others})")

        def on_event(smp: Any) -> None:
            try:
                ev = decode_obj(smp.payload.to_bytes())
            except CodecError:
                return
            if isinstance(ev, dict):
                watch.event(ev, time.monotonic())

        session.declare_subscriber(Keys(rig.name).events(), on_event)
        with Launcher(out / "logs", forward=_say) as launcher:
            up = Up(rig, ep, launcher, out, _say, args.steps, args.view_port, stop)
            try:
                up.start()
            except HilmeshError as exc:
                watch.ending = True
                _QUIET.set()
                _say(f"hilmesh up: error: {exc}")
                up.stop()
                return 2
            write_state(out, rig, ep, up.drivers)
            _say(f"hilmesh up: {rig.name}: every node ready after {time.monotonic() - t0:.1f} s")
            try:
                up.wait(stop)
            finally:
                watch.ending = True
                _QUIET.set()
                state_path(out, rig).unlink(missing_ok=True)
                up.stop(getattr(stop, "urgent", None))
    return _end(args, rig, up.result(), watch, up.clean)


def _end(
    args: argparse.Namespace, rig: Rig, result: dict[str, Any], watch: Watch, clean: bool
) -> int:
    """The end-of-run lines, always in this order: nodes that did not end cleanly, one line per
    binding and one for the run (stdout; stderr with --json), what was not met, the JSON."""
    from hilmesh.launch.summary import summary_lines, unmet

    for node, r in result["nodes"].items():
        if r["status"] not in (0, None):
            _say(f"hilmesh up: {node} ended with status {r['status']}: {r.get('error', '')}")
    lines = summary_lines(rig, result, watch.faults)
    show = _say if args.json else Lines(sys.stdout)
    for line in lines:
        show(line)
    missed = unmet(rig, result, watch.online)
    for line in missed:
        _say(f"hilmesh up: {rig.name}: {line}")
    if args.json:
        result["unmet"] = missed
        print(json.dumps(result, default=str), flush=True)
    return 0 if clean and not missed else 1
