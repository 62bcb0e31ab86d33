"""The router's access control for one rig: deny by default, each daemon only its own keys.

A router sees two flows per message: `ingress` (from the client that sent it) and `egress` (to
the client that receives it). A rule allows one principal a set of message kinds on key
expressions in one flow, so "a station may put only its own meas" is an ingress `put` rule on
`station/<s>/meas`, and "only the station receives its commands" is an egress `put` rule on
`station/<s>/cmd` for that station alone (plus its ingress `declare_subscriber`). A key
expression in a rule must include the whole declared expression: the coordinator's subscriber
on `station/*/meas` needs the rule `station/*/meas`, not `station/cycler/meas`.

Principals are the daemons: every station by its name, `coordinator`, `simhost`, `recorder`
and `operator` (the `hilmesh ctl` user). Subjects match them by usrpwd user name and/or TLS
certificate common name (both must match when both are used).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError
from hilmesh.mesh.keys import Keys

if TYPE_CHECKING:
    from hilmesh.rig import Rig

ROLES = ("coordinator", "simhost", "recorder", "operator")
BY = ("user", "cert", "both")
IN, OUT = "ingress", "egress"


@dataclass(frozen=True)
class Grant:
    """One allow rule: message kinds on key expressions, in one flow."""

    flow: str
    messages: tuple[str, ...]
    keys: tuple[str, ...]


def _grants_station(k: Keys, s: str) -> list[Grant]:
    own_queryables = (k.info(s), k.station_ctl(s))
    return [
        Grant(IN, ("put",), (k.meas(s), k.event(s))),
        Grant(IN, ("declare_subscriber",), (k.cmd(s),)),
        Grant(OUT, ("put",), (k.cmd(s),)),
        Grant(IN, ("declare_queryable",), own_queryables),
        Grant(OUT, ("query",), own_queryables),
        Grant(IN, ("reply",), own_queryables),
        Grant(IN, ("liveliness_token",), (k.alive(s),)),
        # One owner per name: it asks whether its token is held before declaring it, and
        # hears an intruder's report on its own event key.
        Grant(IN, ("liveliness_query",), (k.alive(s),)),
        Grant(OUT, ("liveliness_token",), (k.alive(s),)),
        Grant(IN, ("declare_subscriber",), (k.event(s),)),
        Grant(OUT, ("put",), (k.event(s),)),
    ]


def _grants_batches(k: Keys) -> list[Grant]:
    """The coordinator of a rig whose layout runs several stations in one process."""
    return [
        Grant(IN, ("put",), (k.group_cmd_all(),)),
        Grant(IN, ("declare_subscriber",), (k.group_meas_all(),)),
        Grant(OUT, ("put",), (k.group_meas_all(),)),
        Grant(IN, ("declare_liveliness_subscriber", "liveliness_query"), (k.group_alive_all(),)),
        Grant(OUT, ("liveliness_token",), (k.group_alive_all(),)),
    ]


def _grants_group(k: Keys, process: str) -> list[Grant]:
    """A process of several stations: its batches of commands in, of measurements out."""
    return [
        Grant(IN, ("put",), (k.group_meas(process),)),
        Grant(IN, ("declare_subscriber",), (k.group_cmd(process),)),
        Grant(OUT, ("put",), (k.group_cmd(process),)),
        Grant(IN, ("liveliness_token",), (k.group_alive(process),)),
        Grant(OUT, ("liveliness_token",), (k.group_alive(process),)),
    ]


def _grants_coordinator(k: Keys) -> list[Grant]:
    p = k.prefix
    asks = (k.info_all(), f"{p}/station/*/ctl")
    return [
        Grant(
            IN,
            ("put",),
            (
                k.cmd_all(),
                k.sim_out_all(),
                f"{p}/sim/*/model",
                f"{p}/sim/*/state",
                k.event("coordinator"),
            ),
        ),
        Grant(IN, ("declare_subscriber",), (k.sim_in_all(), k.meas_all(), k.events())),
        Grant(OUT, ("put",), (k.sim_in_all(), k.meas_all(), k.events())),
        Grant(IN, ("declare_liveliness_subscriber", "liveliness_query"), (k.alive_all(),)),
        Grant(OUT, ("liveliness_token",), (k.alive_all(),)),
        Grant(IN, ("query",), asks),
        Grant(OUT, ("reply",), asks),
        Grant(IN, ("declare_queryable",), (k.ctl(),)),
        Grant(OUT, ("query",), (k.ctl(),)),
        Grant(IN, ("reply",), (k.ctl(),)),
        Grant(IN, ("liveliness_token",), (k.alive("coordinator"),)),
    ]


def _grants_simhost(k: Keys) -> list[Grant]:
    return [
        Grant(IN, ("put",), (k.sim_in_all(), k.event("simhost"), k.stats("simhost"))),
        Grant(IN, ("declare_subscriber",), (k.sim_out_all(),)),
        Grant(OUT, ("put",), (k.sim_out_all(),)),
        Grant(
            IN,
            ("declare_liveliness_subscriber", "liveliness_query"),
            (k.alive("coordinator"), k.alive_all()),
        ),
        Grant(OUT, ("liveliness_token",), (k.alive_all(),)),
        Grant(IN, ("liveliness_token",), (k.alive("simhost"),)),
    ]


def _grants_recorder(k: Keys) -> list[Grant]:
    # It asks the stations for their info and the coordinator for its status (gains, laws) to
    # describe the recording. coordinator/ctl also takes commands: access control cannot tell
    # a status request from a stop, so the recorder's credentials are as sensitive as ctl's.
    asks = (k.info_all(), k.ctl())
    return [
        Grant(IN, ("declare_subscriber",), (k.everything(),)),
        Grant(OUT, ("put",), (k.everything(),)),
        Grant(IN, ("declare_liveliness_subscriber", "liveliness_query"), (k.alive_all(),)),
        Grant(OUT, ("liveliness_token",), (k.alive_all(),)),
        Grant(IN, ("query",), asks),
        Grant(OUT, ("reply",), asks),
        Grant(IN, ("put",), (k.event("recorder"),)),
        Grant(IN, ("liveliness_token",), (k.alive("recorder"),)),
    ]


def _grants_operator(k: Keys) -> list[Grant]:
    asks = (k.ctl(), k.info_all())
    return [
        Grant(IN, ("query",), asks),
        Grant(OUT, ("reply",), asks),
        Grant(IN, ("declare_subscriber",), (k.events(),)),
        Grant(OUT, ("put",), (k.events(),)),
        Grant(IN, ("declare_liveliness_subscriber", "liveliness_query"), (k.alive_all(),)),
        Grant(OUT, ("liveliness_token",), (k.alive_all(),)),
    ]


def principals(rig: Rig) -> dict[str, list[Grant]]:
    """Every principal of the rig and what it may do (stations first, then the roles)."""
    k = Keys(rig.name)
    clash = sorted(set(rig.stations) & set(ROLES))
    if clash:
        raise ConfigError(
            rig.path,
            f"station name(s) {', '.join(clash)} collide with a daemon role "
            f"({', '.join(ROLES)}): access control could not tell them apart",
            "stations",
        )
    out: dict[str, list[Grant]] = {s: _grants_station(k, s) for s in rig.stations}
    for process, stations in rig.station_groups().items():
        for s in stations:  # the process runs as any of its stations: each may carry the batch
            out[s] += _grants_group(k, process)
    out["coordinator"] = _grants_coordinator(k)
    if rig.station_groups():
        out["coordinator"] += _grants_batches(k)
    out["simhost"] = _grants_simhost(k)
    out["recorder"] = _grants_recorder(k)
    out["operator"] = _grants_operator(k)
    # A declared publisher sends only while it knows of a matching subscriber: the router must
    # tell it about subscriptions (their key expressions, e.g. the recorder's `**`), or it goes
    # silent once the router's answer comes. No data flows through this grant.
    for grants in out.values():
        grants.append(Grant(OUT, ("declare_subscriber",), (k.everything(),)))
    return out


def access_control(
    rig: Rig, by: str = "cert", names: dict[str, str] | None = None
) -> dict[str, Any]:
    """The router's `access_control` section for `rig`.

    `by`: match subjects by "user" (usrpwd user name), "cert" (certificate CN) or "both".
    `names` maps a principal to the user/CN it uses when that differs from its own name.
    """
    if by not in BY:
        raise ConfigError("access control", f"by must be one of {', '.join(BY)}, got {by!r}")
    names = dict(names or {})

    def subject(who: str) -> dict[str, Any]:
        ident = names.get(who, who)
        out: dict[str, Any] = {"id": who}
        if by in ("user", "both"):
            out["usernames"] = [ident]
        if by in ("cert", "both"):
            out["cert_common_names"] = [ident]
        return out

    return section(principals(rig), subject)


def section(
    grants_by_who: Mapping[str, list[Grant]], subject: Callable[[str], dict[str, Any]]
) -> dict[str, Any]:
    """An `access_control` section: deny by default, each principal's grants as allow rules,
    `subject(who)` saying how the router knows it (user name, certificate CN, Zenoh id)."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for who, grants in grants_by_who.items():
        subjects.append(subject(who))
        ids = []
        for n, g in enumerate(grants):
            rid = f"{who}-{n}-{g.flow}-{'+'.join(g.messages)}"
            ids.append(rid)
            rules.append(
                {
                    "id": rid,
                    "permission": "allow",
                    "flows": [g.flow],
                    "messages": list(g.messages),
                    "key_exprs": list(g.keys),
                }
            )
        policies.append({"id": who, "rules": ids, "subjects": [who]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def allowed(acl: dict[str, Any], who: str, flow: str, message: str) -> list[str]:
    """Key expressions principal `who` may use for `message` in `flow` (for tests and docs)."""
    rules = {r["id"]: r for r in acl["rules"]}
    keys: list[str] = []
    for policy in acl["policies"]:
        if who not in policy["subjects"]:
            continue
        for rid in policy["rules"]:
            r = rules[rid]
            if flow in r["flows"] and message in r["messages"]:
                keys.extend(r["key_exprs"])
    return keys


def render(acl: dict[str, Any], header: Sequence[str] = ()) -> str:
    """The section as JSON5 text, one rule a line, ready to paste into a router config."""
    lines = [f"// {h}" for h in header]
    lines.append("access_control: {")
    lines.append(f"  enabled: {json.dumps(acl['enabled'])},")
    lines.append(f"  default_permission: {json.dumps(acl['default_permission'])},")
    for section in ("rules", "subjects", "policies"):
        lines.append(f"  {section}: [")
        lines.extend(f"    {json.dumps(item)}," for item in acl[section])
        lines.append("  ],")
    lines.append("},")
    return "\n".join(lines) + "\n"
