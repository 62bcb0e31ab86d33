"""Every name a scenario uses, checked against its rig before anything starts.

An unknown binding, station, key, signal or verb is one line with the known ones; a condition whose
units do not fit its signals (`SOC < "2 V"`) is refused the same way.
"""

from __future__ import annotations

from hilmesh.mesh.vocab import Source
from hilmesh.rig import Rig
from hilmesh.scenario import actions
from hilmesh.scenario.checks import Check, CheckError, parse_check
from hilmesh.scenario.expr import ExprError, Node, Ref, check_units
from hilmesh.scenario.file import VERBS, Scenario, ScenarioError, Step

_ROLES = {"in": "input", "out": "output", "model": "output", "error": "output", "state": "state"}


def _signals(rig: Rig) -> dict[str, dict[str, str]]:
    """Key below hil/RIG/ -> signal -> unit, for every binding and station of the rig."""
    from hilmesh.components.registry import spec

    out: dict[str, dict[str, str]] = {}
    for name, b in rig.bindings.items():
        variables = spec(b.component).variables
        by_role = {r: {v.name: v.unit for v in variables if v.role == r} for r in _ROLES.values()}
        for part, role in _ROLES.items():
            out[f"sim/{name}/{part}"] = by_role[role]
        if b.station:
            out[f"station/{b.station}/cmd"] = by_role["input"]
            out[f"station/{b.station}/meas"] = {**by_role["output"], **by_role["input"]}
    return out


def _unit_of(known: dict[str, dict[str, str]]) -> object:
    def unit_of(ref: Ref) -> str:
        key, name = ref
        if key not in known:
            raise ExprError(f"unknown key {key!r} (keys: {', '.join(sorted(known))})")
        if name not in known[key]:
            names = ", ".join(sorted(known[key])) or "none"
            raise ExprError(f"unknown signal {name!r} of {key} (signals: {names})")
        return known[key][name]

    return unit_of


def _binding(rig: Rig, name: str, what: str) -> None:
    if name and name not in rig.bindings:
        raise ScenarioError(
            f"{what}: unknown binding {name!r} (bindings: {', '.join(rig.bindings) or 'none'})"
        )


def _verb(rig: Rig, step: Step, where: str) -> None:
    if not step.do:
        return
    verb, *rest = step.do
    if verb not in VERBS:
        raise ScenarioError(f"{where}: unknown verb {verb!r} (verbs: {', '.join(VERBS)})")
    if verb in ("inject", "clear", "set"):
        why = actions.check(rig, step.do)
        if why is not None:
            raise ScenarioError(f"{where}: {why}")
        return
    if verb in ("kill", "start"):
        if len(rest) != 1 or rest[0] not in rig.stations:
            known = ", ".join(rig.stations) or "none"
            raise ScenarioError(f"{where}: {verb} needs one station of the rig (stations: {known})")
        return
    if not rest:
        raise ScenarioError(f"{where}: {verb} needs a binding")
    _binding(rig, rest[0], where)
    if verb == "switch" and (len(rest) != 2 or rest[1] not in (Source.HARDWARE, Source.MODEL)):
        raise ScenarioError(f"{where}: switch needs a binding and 'hardware' or 'model'")
    if verb != "switch" and len(rest) != 1:
        raise ScenarioError(f"{where}: {verb} takes one binding")


def _expr(node: Node, known: dict[str, dict[str, str]], where: str) -> None:
    try:
        check_units(node, _unit_of(known))  # type: ignore[arg-type]
    except ExprError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def checked(scenario: Scenario, rig: Rig) -> dict[str, list[Check]]:
    """The scenario's checks parsed and checked against the rig: "" (run-wide) and each step's
    label -> its checks. ScenarioError (one line) on the first name the rig does not know."""
    known = _signals(rig)
    out: dict[str, list[Check]] = {}
    groups = [("", str(scenario.path), scenario.checks)]
    for s in scenario.steps:
        where = f"{scenario.path}: step {s.index}"
        _verb(rig, s, where)
        if s.when is not None:
            _expr(s.when, known, f"{where}: when")
        groups.append((s.label, where, s.checks))
    for label, where, texts in groups:
        out[label] = []
        for text in texts:
            try:
                c = parse_check(text)
            except (CheckError, ExprError) as exc:
                raise ScenarioError(f"{where}: {exc}") from None
            _binding(rig, c.binding, f"{where}: check {text!r}")
            if c.expr is not None:
                _expr(c.expr, known, f"{where}: check {text!r}")
            out[label].append(c)
    return out
