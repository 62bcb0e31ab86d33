"""A site router's access control: its own daemons as on one router, plus one principal per
linked site, named by that site's router id.

Across a link the remote router is the client: messages it forwards in are `ingress`, what
this router forwards to it is `egress`. A site takes in only what the remote site's nodes own
(their measurements, events, outputs, tokens), and of commands only those for its own stations;
it sends out only what its own nodes own. Declarations (subscribers, queryables, liveliness
subscribers) pass both ways on the rig's keys, so that routing works; no data flows through
them. Every key is built by `hilmesh.mesh.keys`, as for the single router.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hilmesh.mesh.keys import Keys
from hilmesh.mesh.security.acl import BY, IN, OUT, Grant, principals, section
from hilmesh.rig.sites import links_of, node_name, site_zid

if TYPE_CHECKING:
    from hilmesh.rig import Rig

DECLARES = ("declare_subscriber", "declare_queryable")
LIVELINESS_ASKS = ("declare_liveliness_subscriber", "liveliness_query")


def stations_at(rig: Rig, site: str) -> list[str]:
    return [n[8:] for n in rig.sites[site].nodes if n.startswith("station:")]


def owned(rig: Rig, site: str, toward: str) -> dict[str, list[str]]:
    """What site `site`'s nodes put, declare as tokens and answer, as sent toward site `toward`:
    commands only for `toward`'s stations. {"put": keys, "token": keys, "reply": keys}."""
    k = Keys(rig.name)
    p = k.prefix
    put: list[str] = []
    token: list[str] = []
    reply: list[str] = []
    for node in rig.sites[site].nodes:
        name = node_name(node, site)
        token.append(k.alive(name.split(":", 1)[-1]))
        if node.startswith("station:"):
            s = node[8:]
            put += [k.meas(s), k.event(s)]
            reply += [k.info(s), k.station_ctl(s)]
        elif node == "coordinator":
            put += [k.cmd(s) for s in stations_at(rig, toward)]
            put += [k.sim_out_all(), f"{p}/sim/*/model", f"{p}/sim/*/state"]
            put.append(k.event("coordinator"))
            reply.append(k.ctl())
        elif node == "simhost":
            put += [k.sim_in_all(), k.event("simhost"), k.stats("simhost")]
        else:
            put.append(k.event(name))
    return {"put": put, "token": token, "reply": reply}


def link_grants(rig: Rig, site: str, remote: str) -> list[Grant]:
    """What site `site`'s router lets through its link with site `remote`."""
    k = Keys(rig.name)
    theirs = owned(rig, remote, toward=site)
    mine = owned(rig, site, toward=remote)
    asks_in = [k.ctl(), k.info_all(), *(k.station_ctl(s) for s in stations_at(rig, site))]
    asks_out = [k.ctl(), k.info_all(), *(k.station_ctl(s) for s in stations_at(rig, remote))]
    out = [
        Grant(IN, ("put",), tuple(theirs["put"])),
        Grant(OUT, ("put",), tuple(mine["put"])),
        Grant(IN, ("liveliness_token",), tuple(theirs["token"])),
        Grant(OUT, ("liveliness_token",), tuple(mine["token"])),
        Grant(IN, ("query",), tuple(asks_in)),
        Grant(OUT, ("query",), tuple(asks_out)),
        Grant(IN, ("reply",), tuple(theirs["reply"])),
        Grant(OUT, ("reply",), tuple(mine["reply"])),
        Grant(IN, DECLARES, (k.everything(),)),
        Grant(OUT, DECLARES, (k.everything(),)),
        Grant(IN, LIVELINESS_ASKS, (k.alive_all(),)),
        Grant(OUT, LIVELINESS_ASKS, (k.alive_all(),)),
    ]
    return [g for g in out if g.keys]


def _renamed(grants: list[Grant], old: str, new: str) -> list[Grant]:
    """A principal's grants with its own name chunk replaced (recorder -> recorder-lab)."""

    def one(key: str) -> str:
        head, _, tail = key.rpartition("/")
        return f"{head}/{new}" if tail == old and head.endswith(("/event", "/alive")) else key

    return [Grant(g.flow, g.messages, tuple(one(key) for key in g.keys)) for g in grants]


def site_principals(rig: Rig, site: str) -> dict[str, list[Grant]]:
    """The daemons that connect to `site`'s router (its nodes and the operator), and one
    principal `site-<name>` per site this router exchanges with."""
    local = principals(rig)
    here = rig.sites[site].nodes
    out: dict[str, list[Grant]] = {}
    for who, grants in local.items():
        node = who if who in ("coordinator", "simhost", "recorder") else f"station:{who}"
        if who == "operator" or node in here:
            name = node_name(who, site)
            out[name] = _renamed(grants, who, name) if name != who else grants
    linked = {
        s for s in rig.sites if s != site and rig.sites[s].router in links_of(rig.sites, site)
    }
    linked |= {
        s for s in rig.sites if s != site and rig.sites[site].router in links_of(rig.sites, s)
    }
    for remote in sorted(linked):
        out[f"site-{remote}"] = link_grants(rig, site, remote)
    return out


def site_access_control(rig: Rig, site: str, by: str = "cert") -> dict[str, Any]:
    """The `access_control` section of site `site`'s router: daemons by certificate CN (and/or
    user name, `by`), linked sites' routers by their Zenoh id (`site_zid`)."""
    assert by in BY

    def subject(who: str) -> dict[str, Any]:
        out: dict[str, Any] = {"id": who}
        if who.startswith("site-"):
            out["zids"] = [site_zid(rig.name, who[5:])]
            return out
        if by in ("user", "both"):
            out["usernames"] = [who]
        if by in ("cert", "both"):
            out["cert_common_names"] = [who]
        return out

    return section(site_principals(rig, site), subject)
