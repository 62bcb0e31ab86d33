"""`hilmesh rig check RIG`: every check of a rig that needs no network, all problems at once.

Loading a rig stops at its first problem, which is right for a daemon starting but slow for
someone fixing a file. Here each problem found is set aside (the entry that caused it left
out, or its value replaced by a harmless one) and loading goes on, then each station, binding,
vehicle and cycle is checked on its own, each station's driver is built from its URL (not
opened), and each binding's scaling law is derived: one line per problem, exit 0 or 2.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import re
import sys
from collections.abc import Callable, MutableMapping
from functools import partial
from pathlib import Path
from typing import Any

from hilmesh.errors import ConfigError, HilmeshError

EPILOG = """\
examples:
  hilmesh rig check deploy/rigs/battery.toml
  hilmesh rig check deploy/rigs/*.toml --json
"""

# Harmless stand-ins for required values, so that loading can go on past a bad one.
_STAND_INS: dict[str, Any] = {"rig.name": "rig"}
_MAX_ROUNDS = 200


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "rig",
        help="static checks of rig files (no network)",
        description="Work with rig files without a network.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    c = sub.add_parser(
        "check",
        help="every static check: entries, units, signals, ratings, drivers, laws",
        description="Check rig files as far as possible without a network: entries and their "
        "units, signal and state names, ratings, limits, the vehicle and the cycle, each "
        "station's driver URL (built, not opened) and each binding's scaling law. Prints one "
        "line per problem; exit 0 when there is none, 2 otherwise.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("rigs", nargs="+", metavar="RIG", help="rig TOML file(s)")
    c.add_argument("--json", action="store_true", help="print {file: [problems]} as JSON")
    c.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    report = {path: check_file(path) for path in args.rigs}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for path, problems in report.items():
            for line in problems:
                print(line, file=sys.stderr)
            if not problems:
                print(f"{path}: ok")
    return 2 if any(report.values()) else 0


# -- the checks ------------------------------------------------------------------------------------
def check_file(path: str | Path) -> list[str]:
    """Every problem of one rig file, as lines `FILE: ENTRY: problem`."""
    where = str(path)
    from hilmesh.configfile.read import parse_toml

    try:
        text = Path(path).read_text(encoding="utf-8")
        data = parse_toml(text, where)
    except OSError as exc:
        return [f"{where}: cannot read rig file ({exc.strerror or exc})"]
    except UnicodeDecodeError:
        return [f"{where}: not valid TOML (not UTF-8 text)"]
    except ConfigError as exc:
        return [str(exc)]
    problems: list[str] = []
    rig = _load_collecting(data, where, text, problems)
    if rig is None:
        return problems
    from hilmesh.rig.sites import site_problems

    checks = (_check_entries(rig), _check_units(rig, data), _check_mesh(rig), site_problems(rig))
    for lines in checks:
        for line in lines:
            if line not in problems:
                problems.append(line)
    problems += _check_plans(rig, problems)
    problems += _check_laws(rig, problems)
    return problems


def _load_collecting(data: dict[str, Any], where: str, text: str, problems: list[str]) -> Any:
    """rig_from_dict, again and again: each ConfigError noted and its entry set aside."""
    from hilmesh.rig import rig_from_dict

    data = copy.deepcopy(data)
    broken_stations: set[str] = set()
    for _ in range(_MAX_ROUNDS):
        try:
            return rig_from_dict(data, where, text)
        except ConfigError as exc:
            at = exc.variable or ""
            if not _is_cascade(exc, broken_stations):
                problems.append(str(exc))
            if not _set_aside(data, at, broken_stations):
                return None
    return None


def _is_cascade(exc: ConfigError, broken: set[str]) -> bool:
    """A binding's "unknown station" for a station already reported as broken."""
    return any(f"unknown station {name!r}" in exc.problem for name in broken)


def _set_aside(data: dict[str, Any], at: str, broken: set[str]) -> bool:
    """Remove (or replace) the entry `at` names; False when nothing could be done."""
    if at in _STAND_INS:
        table = data.get("rig")
        if isinstance(table, dict) and table.get("name") != _STAND_INS[at]:
            table["name"] = _STAND_INS[at]
            return True
        return False
    if at.startswith("[") or not at:
        return False  # a missing section, or the file as a whole
    if at == "bindings":  # a station bound twice: keep the first binding of each station
        seen: set[str] = set()
        for name, b in list(data.get("bindings", {}).items()):
            st = b.get("station") if isinstance(b, dict) else None
            if st in seen:
                del data["bindings"][name]
                return True
            if st:
                seen.add(st)
        return False
    parts = at.split(".")
    if parts[0] == "stations" and len(parts) >= 2 and parts[-1] in ("component", "driver"):
        broken.add(parts[1])
        parts = parts[:2]  # a station without a kind or a driver cannot stay
    node: Any = data
    for part in parts[:-1]:
        if not isinstance(node, MutableMapping) or part not in node:
            return False
        node = node[part]
    if not isinstance(node, MutableMapping) or parts[-1] not in node:
        return False
    del node[parts[-1]]
    return True


def _catch(step: Callable[[], Any], out: list[str]) -> Any:
    try:
        return step()
    except HilmeshError as exc:
        out.append(str(exc))
    except Exception as exc:  # a library bug must still be one line here
        out.append(f"{type(exc).__name__}: {exc}")
    return None


def _check_entries(rig: Any) -> list[str]:
    """rig.check on each part of the rig on its own (every miss, not the first): the vehicle,
    the cycle, each station's kind, signals and rating, each binding's kind, prototype rating
    and states."""
    from hilmesh.components import registry
    from hilmesh.rig import check

    out: list[str] = []
    base = dataclasses.replace(rig, stations={}, bindings={}, vehicle="insight", cycle="us06")
    _catch(partial(check, dataclasses.replace(base, vehicle=rig.vehicle)), out)
    _catch(partial(check, dataclasses.replace(base, cycle=rig.cycle)), out)
    for name, st in rig.stations.items():
        for part in (
            dataclasses.replace(st, rating=None),
            dataclasses.replace(st, limits={}, rate_limits={}),
        ):
            _catch(partial(check, dataclasses.replace(base, stations={name: part})), out)
    for name, b in rig.bindings.items():
        alone = dataclasses.replace(b, station=None)
        parts = [dataclasses.replace(alone, initial={})]
        known = registry.ratings(b.component) if b.component in registry.kinds() else ()
        if b.initial and known:
            parts.append(dataclasses.replace(alone, prototype=known[0]))
        for part in parts:
            _catch(partial(check, dataclasses.replace(base, bindings={name: part})), out)
    return out


def _check_units(rig: Any, data: dict[str, Any]) -> list[str]:
    """Quantities written with units, against the unit of the signal or state they belong to
    (the rig itself only converts them to SI: "150 V" as a current limit would pass)."""
    from hilmesh.components import registry
    from hilmesh.similitude.units import to_si

    out: list[str] = []

    def one(text: Any, unit: str, at: str) -> None:
        if isinstance(text, str):
            try:
                to_si(text, unit)
            except HilmeshError as exc:
                out.append(f"{rig.path}: {at}: {exc}")

    def unit_of(component: str, name: str) -> str | None:
        try:
            return str(registry.spec(component).variable(name).unit)
        except (HilmeshError, KeyError):
            return None

    for name, raw in (data.get("stations") or {}).items():
        st = rig.stations.get(name)
        if st is None or not isinstance(raw, dict):
            continue
        for sig, pair in (raw.get("limits") or {}).items():
            unit = unit_of(st.component, sig)
            if unit is not None and isinstance(pair, list):
                for text in pair:
                    one(text, unit, f"stations.{name}.limits.{sig}")
        for sig, text in (raw.get("rate_limits") or {}).items():
            unit = unit_of(st.component, sig)
            if unit is not None:
                one(text, f"({unit})/s", f"stations.{name}.rate_limits.{sig}")
    for name, raw in (data.get("bindings") or {}).items():
        b = rig.bindings.get(name)
        if b is None or not isinstance(raw, dict):
            continue
        for state, text in (raw.get("initial") or {}).items():
            unit = unit_of(b.component, state)
            if unit is not None:
                one(text, unit, f"bindings.{name}.initial.{state}")
    return out


def _check_mesh(rig: Any) -> list[str]:
    from hilmesh.mesh.config import check_endpoint

    out: list[str] = []
    for endpoint in rig.connect:
        _catch(partial(check_endpoint, endpoint), out)
    for endpoint in rig.listen:
        _catch(partial(check_endpoint, endpoint, listen=True), out)
    return [f"{rig.path}: mesh: {line}" for line in out]


def _check_plans(rig: Any, known: list[str]) -> list[str]:
    """Each station as its daemon would plan it: driver from the URL (not opened), rating,
    envelope (skipped for stations with a problem already)."""
    from hilmesh.stations.daemon import plan

    out: list[str] = []
    for name, st in rig.stations.items():
        if any(f"stations.{name}" in line for line in known):
            continue
        problems: list[str] = []
        url = _filled(rig.path, st, problems)
        if problems:
            out += problems
            continue
        p = _catch(partial(plan, rig, name, url), problems)
        at = f"{rig.path}: stations.{name}: "
        out += [line if line.startswith(rig.path) else at + line for line in problems]
        if p is not None:
            close = getattr(p.driver, "close", None)
            if callable(close):
                _catch(close, [])
    return out


_PLACEHOLDER = re.compile(r"\{(?:(?P<sim>[A-Za-z0-9_-]+)\.)?(?P<what>[a-z]+)\}")
_STAND_IN = {"port": "1", "host": "127.0.0.1", "pty": "/dev/null"}


def _filled(where: str, st: Any, problems: list[str]) -> str | None:
    """The driver URL with the `{port}`, `{pty}`, `{NAME.port}` a simulator fills in under
    `hilmesh up` replaced by stand-ins, after checking that such a simulator is named."""
    if "{" not in st.driver:
        return None
    sims = getattr(st, "simulators", None)
    names = (
        {n for n, *_ in sims}
        if sims is not None
        else ({""} if getattr(st, "simulator", ()) else set())
    )
    at = f"{where}: stations.{st.name}.driver"
    for m in _PLACEHOLDER.finditer(st.driver):
        sim, what = m.group("sim") or "", m.group("what")
        if what not in _STAND_IN:
            problems.append(f"{at}: unknown placeholder {m.group(0)} (port, host, pty)")
        elif sim not in names:
            wanted = f"a simulator named {sim!r}" if sim else "a simulator"
            problems.append(f"{at}: {m.group(0)} needs {wanted} (stations.{st.name}.simulator)")
    return _PLACEHOLDER.sub(lambda m: _STAND_IN.get(m.group("what"), "x"), st.driver)


def _check_laws(rig: Any, known: list[str]) -> list[str]:
    """Each bound station with a known rating: the scaling law from prototype to hardware
    (skipped where the binding or its station has a problem already)."""
    from hilmesh.characterize.window import windows
    from hilmesh.components import registry
    from hilmesh.similitude.coverage import check_coverage
    from hilmesh.similitude.law import ScalingLaw

    out: list[str] = []
    for name, b in rig.bindings.items():
        st = rig.stations.get(b.station) if b.station else None
        if st is None or any(
            f"bindings.{name}." in line or f"stations.{st.name}." in line for line in known
        ):
            continue
        hardware = st.rating or _url_rating(st.driver)
        if hardware is None:
            continue

        def law(b: Any = b, hardware: str = hardware, st: Any = st) -> Any:
            spec = registry.spec(b.component)
            hw = registry.rating(hardware)
            out = ScalingLaw(spec, registry.rating(b.prototype, b.component), hw)
            check_coverage(out, windows(hw, spec, dict(st.limits)))  # the map covers the run
            return out

        problems: list[str] = []
        _catch(law, problems)
        out += [f"{rig.path}: bindings.{name}: scaling law: {p}" for p in problems]
    return out


def _url_rating(url: str) -> str | None:
    from urllib.parse import parse_qs, urlsplit

    values = parse_qs(urlsplit(url).query).get("rating")
    return values[0] if values else None
