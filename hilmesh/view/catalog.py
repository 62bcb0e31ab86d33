"""The keys a rig uses, known from the rig file alone: what each carries, who puts it, units.

`hilmesh topic list` prints it beside what is live; `topic echo` and `topic hz` resolve short
keys (`sim/battery/out`) against it and suggest the nearest one for a typo.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import zenoh

from hilmesh.errors import HilmeshError
from hilmesh.mesh.keys import Keys
from hilmesh.rig import Rig

DAEMONS = ("coordinator", "simhost", "recorder", "view")


@dataclass(frozen=True)
class KeyEntry:
    key: str
    kind: str  # publication | queryable | liveliness
    who: str
    what: str
    signals: tuple[tuple[str, str], ...] = ()  # (name, unit)

    def signal_text(self) -> str:
        return ", ".join(f"{n} ({u})" if u not in ("1", "") else n for n, u in self.signals)


def _signals(component: str, which: str) -> tuple[tuple[str, str], ...]:
    from hilmesh.components import registry

    try:
        spec = registry.spec(component)
    except HilmeshError:
        return ()
    names = spec.inputs if which == "inputs" else spec.outputs
    return tuple((n, spec.variable(n).unit) for n in names)


def _states(component: str) -> tuple[str, ...]:
    from hilmesh.components import registry

    try:
        return tuple(registry.spec(component).names("state"))
    except HilmeshError:
        return ()


def rig_keys(rig: Rig) -> list[KeyEntry]:
    """Every key of the rig's scheme, with its signals and units where it carries steps."""
    k = Keys(rig.name)
    out: list[KeyEntry] = []
    for name, b in rig.bindings.items():
        ins, outs = _signals(b.component, "inputs"), _signals(b.component, "outputs")
        out += [
            KeyEntry(k.sim_in(name), "publication", "simhost", f"{name} inputs (prototype)", ins),
            KeyEntry(
                k.sim_out(name), "publication", "coordinator", f"{name} outputs (prototype)", outs
            ),
            KeyEntry(
                k.sim_model(name),
                "publication",
                "coordinator",
                f"{name} prototype model outputs",
                outs,
            ),
        ]
        states = _states(b.component)
        if states:
            out.append(
                KeyEntry(
                    k.sim_state(name),
                    "publication",
                    "coordinator",
                    f"{name} shadow model state ({', '.join(states)})",
                )
            )
    for name, s in rig.stations.items():
        ins, outs = _signals(s.component, "inputs"), _signals(s.component, "outputs")
        out += [
            KeyEntry(k.cmd(name), "publication", "coordinator", f"{name} command (hardware)", ins),
            KeyEntry(k.meas(name), "publication", name, f"{name} measurement (hardware)", outs),
            KeyEntry(k.info(name), "queryable", name, f"{name} rating, limits, state"),
            KeyEntry(k.station_ctl(name), "queryable", name, f"{name} arm, safe, reset, status"),
            KeyEntry(k.event(name), "publication", name, f"{name} events"),
            KeyEntry(k.alive(name), "liveliness", name, f"{name} is up"),
        ]
    out.append(KeyEntry(k.ctl(), "queryable", "coordinator", "status, switch, arm, ..., stop"))
    for daemon in DAEMONS:
        out.append(KeyEntry(k.event(daemon), "publication", daemon, f"{daemon} events"))
        out.append(KeyEntry(k.alive(daemon), "liveliness", daemon, f"{daemon} is up"))
    return out


def resolve(rig: Rig, text: str) -> str:
    """A key from the command line: full (`hil/demo/...`), a Foxglove topic (`/hil/...`) or
    short (`sim/battery/out`, prefixed with `hil/<rig>/`). Unknown concrete keys are an error
    naming the nearest known one; key expressions with wildcards are taken as they are."""
    key = text.strip().lstrip("/")
    if not key:
        raise HilmeshError("empty key")
    if not key.startswith("hil/"):
        key = f"hil/{rig.name}/{key}"
    try:
        zenoh.KeyExpr(key)
    except zenoh.ZError as exc:
        raise HilmeshError(f"{text!r} is not a valid key expression ({exc})") from None
    if "*" in key or "$" in key:
        return key
    known = [e.key for e in rig_keys(rig)]
    if key in known or key.startswith(f"hil/{rig.name}/event/"):
        return key
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0].removeprefix(f'hil/{rig.name}/')!r}?" if close else ""
    short = sorted({e.key.removeprefix(f"hil/{rig.name}/") for e in rig_keys(rig)})
    raise HilmeshError(
        f"rig {rig.name} has no key {key!r}{hint} (keys: {', '.join(short[:12])}"
        + (", ..." if len(short) > 12 else "")
        + ")"
    )
