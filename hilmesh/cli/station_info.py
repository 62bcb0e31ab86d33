"""`hilmesh station info RIG NAME` (or `hilmesh station-info`): what a running station says
about itself.

Its `station/<name>/info` answer (rating, envelope, driver, state, fault, counters) with units
from the component spec, and the link latency the coordinator measures to it. `add_arguments`
and `run` serve both spellings.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

EPILOG = """\
example:
  hilmesh station-info deploy/rigs/battery.toml cycler
  hilmesh station-info deploy/rigs/battery.toml cycler --json
  hilmesh station-info cycler --rig deploy/rigs/battery.toml
"""
DESCRIPTION = (
    "Ask a running station for its info: rating, limits, driver, state, fault and counters, "
    "with the link latency the coordinator measures."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from hilmesh.cli.common import add_rig_options

    add_rig_options(p, positional=True)
    p.add_argument("name", metavar="NAME", help="station name in the rig's [stations]")
    p.add_argument("--timeout", type=float, default=3.0, metavar="S", help="wait S s (3)")
    p.add_argument("--json", action="store_true", help="print the info reply as JSON")
    p.set_defaults(func=run)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "station-info",
        help="rating, envelope, driver, state and counters of a running station",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)


def _unit(spec: Any, name: str) -> str:
    try:
        unit = spec.variable(name).unit
    except KeyError:
        return ""
    return "" if unit in ("1", "") else f" {unit}"


def render(info: dict[str, Any], link: dict[str, Any] | None) -> list[str]:
    """The info reply as lines, with units from the component's spec."""
    from hilmesh.components import registry
    from hilmesh.errors import HilmeshError

    component = str(info.get("component", "?"))
    try:
        spec: Any = registry.spec(component)
    except HilmeshError:
        spec = None

    def u(name: str) -> str:
        return _unit(spec, name) if spec is not None else ""

    rating = info.get("rating", {}) or {}
    values = rating.get("values", {}) or {}
    lines = [
        f"station {info.get('name', '?')} ({component}): state {info.get('state', '?')}, "
        f"fault {info.get('fault') or '-'}",
        f"  driver {info.get('driver', '?')}",
        f"  rating {rating.get('name', '?')}"
        + (f" ({rating['source']})" if rating.get("source") else ""),
    ]
    for name, value in values.items():
        lines.append(f"    {name} = {value:.6g}{u(name)}")
    limits = info.get("limits", {}) or {}
    if limits:
        text = ", ".join(f"{s} [{lo:g}, {hi:g}]{u(s)}" for s, (lo, hi) in limits.items())
        lines.append(f"  limits {text}")
    rates = info.get("rate_limits", {}) or {}
    if rates:
        lines.append("  rate limits " + ", ".join(f"{s} {r:g}{u(s)}/s" for s, r in rates.items()))
    if "cmd_timeout" in info:
        lines.append(f"  command timeout {info['cmd_timeout']:g} s")
    ins, outs = info.get("inputs", []), info.get("outputs", [])
    lines.append(f"  inputs {', '.join(ins) or '-'}; outputs {', '.join(outs) or '-'}")
    counters = info.get("counters", {}) or {}
    if counters:
        lines.append("  counters " + ", ".join(f"{k} {v}" for k, v in counters.items()))
    if link:
        p50, p99 = link.get("p50_us"), link.get("p99_us")
        lat = "no samples yet" if p50 is None else f"p50 {p50} us, p99 {p99} us one way"
        lines.append(f"  link to the coordinator: {lat} ({link.get('count', 0)} samples)")
    driver = info.get("driver_info", {}) or {}
    if driver:
        lines.append("  driver info " + json.dumps(driver, default=str, sort_keys=True))
    return lines


def run(args: argparse.Namespace) -> int:
    from hilmesh.cli.common import connect_of, operator_session, peek_rig, rig_path
    from hilmesh.errors import HilmeshError
    from hilmesh.mesh.keys import Keys
    from hilmesh.view.ask import NoAnswer, ask

    path = rig_path(args)
    assert path is not None
    rig = peek_rig(path, connect_of(args))
    if args.name not in rig.stations:
        from hilmesh.view.services import did_you_mean

        known = list(rig.stations)
        raise HilmeshError(
            f"rig {rig.name} has no station {args.name!r} (stations: "
            f"{', '.join(known) or 'none'}){did_you_mean(args.name, known)}"
        )
    keys = Keys(rig.name)
    with operator_session(rig.connect) as session:
        try:
            info = ask(session, keys.info(args.name), {}, args.timeout)
        except NoAnswer:
            raise HilmeshError(
                f"station {args.name} did not answer on {keys.info(args.name)} within "
                f"{args.timeout:g} s (is `hilmesh station {rig.path} {args.name}` running?)"
            ) from None
        try:
            status = ask(session, keys.ctl(), {"op": "status"}, min(1.0, args.timeout))
        except NoAnswer:
            status = {}
    link = (status.get("links") or {}).get(args.name)
    if args.json:
        print(json.dumps({**info, "link": link}, indent=2, default=str))
    else:
        print("\n".join(render(info, link)))
    return 0
