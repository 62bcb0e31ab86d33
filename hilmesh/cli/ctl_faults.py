"""`hilmesh ctl RIG inject|clear|set|get`: faults inserted at a station, live tunables.

Every verb asks the coordinator (the operator's one control point: `coordinator/ctl`), which
passes `inject` and `clear` on to the station, and `set` and `get` of a station's own tunables
(its limits, rate limits, command timeout: `set cycler.limits.V "[7.5 V, 14 V]"`). Values are
strings with units, as in the rig ("2 V", "[-50 A, 80 A]"), checked by pint where they are
used: the station for a fault's parameters and its own tunables, the coordinator for a
binding's; a refusal is one line (exit 2).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

from hilmesh.errors import HilmeshError

VERBS = ("inject", "clear", "set", "get")


def add_verbs(sub: argparse._SubParsersAction, verb: Callable[..., Any]) -> None:
    """The four verbs, on `ctl`'s sub-parsers (`verb` makes one as ctl's own do)."""
    inj = verb(
        sub,
        "inject",
        "insert a fault at a station: offset, drift, noise, stuck, drop, delay, link, or a "
        "physical fault its driver declares",
        'inject cycler offset value="2 V" --for 5',
    )
    inj.add_argument("station", metavar="STATION")
    inj.add_argument("fault", metavar="FAULT")
    inj.add_argument("params", nargs="*", metavar="PARAM=VALUE", help='e.g. signal=V value="2 V"')
    inj.add_argument("--for", dest="for_s", metavar="S", help='clear it after S (e.g. 5, "2 s")')
    clr = verb(
        sub, "clear", "clear a station's inserted fault (every one without FAULT)", "clear cycler"
    )
    clr.add_argument("station", metavar="STATION")
    clr.add_argument("fault", nargs="?", metavar="FAULT")
    st = verb(
        sub,
        "set",
        "change a tunable the rig declares (a binding's, or a station's own limits)",
        'set cycler.limits.V "[7.5 V, 14 V]"',
    )
    st.add_argument("name", metavar="BINDING.NAME|STATION.NAME")
    st.add_argument("value", metavar="VALUE", help='with units: "1 s", "[-50 A, 80 A]"')
    gt = verb(sub, "get", "the tunables the rig declares, with their values", "get battery.T_b")
    gt.add_argument("name", nargs="?", metavar="BINDING.NAME|STATION.NAME")
    gt.add_argument("--json", action="store_true")


def _faults_text(faults: list[dict[str, Any]]) -> str:
    if not faults:
        return "none"
    parts = []
    for f in faults:
        params = ", ".join(f"{k}={v:g}" for k, v in f.get("params", {}).items())
        on = f" on {f['signal']}" if f.get("signal") else ""
        until = f" for {f['for_s']:g} s" if "for_s" in f else ""
        parts.append(f"{f['fault']}{on}" + (f" ({params})" if params else "") + until)
    return "; ".join(parts)


def run_verb(args: argparse.Namespace, rig: Any) -> int:
    from hilmesh.cli.common import operator_session
    from hilmesh.cli.ctl import ask

    if args.op in ("inject", "clear"):
        if args.station not in rig.stations:
            raise HilmeshError(
                f"rig {rig.name} has no station {args.station!r} "
                f"(stations: {', '.join(rig.stations) or 'none'})"
            )
        words = getattr(args, "params", ())
        from hilmesh.stations.daemon.faults import fault_request

        req = fault_request(args.op, args.fault, words, getattr(args, "for_s", None))
        req["station"] = args.station
        with operator_session(rig.connect) as session:
            reply = ask(session, rig, req, args.timeout)
        now = _faults_text(reply.get("faults", []))
        print(f"{args.op} {args.station}: done; faults now: {now}")
        return 0
    req = {"op": args.op, "name": args.name}
    if args.op == "set":
        req["value"] = args.value
    with operator_session(rig.connect) as session:
        reply = ask(session, rig, req, args.timeout)
    if args.op == "set":
        unit = f" {reply['unit']}" if reply.get("unit") else ""
        print(f"set {reply['name']}: {_value(reply['old'])} -> {_value(reply['new'])}{unit}")
        return 0
    if args.json:
        print(json.dumps(reply["tunables"], indent=2))
        return 0
    for name, v in reply["tunables"].items():
        unit = f" {v['unit']}" if v.get("unit") else ""
        print(f"{name} = {_value(v['value'])}{unit}")
    if not reply["tunables"]:
        print("no tunables (a binding or a station declares them: tunable = [...])")
    return 0


def _value(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v).lower() if isinstance(v, bool) else str(v)
