"""Sites of a rig: every node placed at a lab, each lab with a router of its own.

A rig without `[sites]` hangs off one router as always. With it, each `[sites.NAME]` names the
router its nodes connect to (`router`), the nodes it runs (`nodes`) and the routers its router
connects to (`links`, by default every other site's). `hilmesh up RIG --site NAME` brings one
site up. Loading reads the tables' shape only; `site_problems` finds what is wrong with the
placement as a whole (a node without a site, a site without a router, an endpoint twice, a
coordinator away from its hardware), every problem at once, so `hilmesh rig check` can list
them and `up --site` refuse them.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hilmesh.configfile.check import only, strings, tables
from hilmesh.errors import ConfigError

if TYPE_CHECKING:
    from hilmesh.rig import Rig

MULTI_SITE_NODES = frozenset({"recorder", "view"})
"""Nodes that may sit at several sites (each records, or shows, what its site sees)."""


@dataclass(frozen=True)
class Site:
    """One lab: its router's endpoint, its nodes, the routers its router connects to."""

    name: str
    router: str | None
    nodes: tuple[str, ...]
    links: tuple[str, ...] | None = None  # None: every other site's router


def sites_entry(raw: Mapping[str, Any], where: str) -> dict[str, Site]:
    """`[sites.NAME]` tables, their shape checked (what they place is `site_problems`' job)."""
    out: dict[str, Site] = {}
    for name, data, at in tables({"sites": raw}, "sites", where):
        only(data, {"router", "nodes", "links"}, where, at)
        router = data.get("router")
        if router is not None and not isinstance(router, str):
            raise ConfigError(where, "must be an endpoint string", f"{at}.router")
        links = strings(data["links"], where, f"{at}.links", one=True) if "links" in data else None
        nodes = strings(data.get("nodes", []), where, at, one=True)
        out[name] = Site(name, router or None, nodes, links)
    return out


def links_of(sites: Mapping[str, Site], name: str) -> tuple[str, ...]:
    """The routers site `name`'s router connects to: its `links`, else every other site's."""
    site = sites[name]
    if site.links is not None:
        return site.links
    return tuple(s.router for s in sites.values() if s.name != name and s.router)


def sites_of(rig: Rig, node: str) -> list[str]:
    """The sites that place `node` (in the rig's order)."""
    return [s.name for s in rig.sites.values() if node in s.nodes]


def site_of_station(rig: Rig, station: str) -> str | None:
    found = sites_of(rig, f"station:{station}")
    return found[0] if found else None


def site_problems(rig: Rig) -> list[str]:
    """Every problem of the rig's placement, one line each (none for a rig without sites)."""
    if not rig.sites:
        return []
    from hilmesh.mesh.config import check_endpoint

    where = rig.path
    out: list[str] = []
    nodes = set(rig.nodes())
    routers: dict[str, str] = {}
    for site in rig.sites.values():
        at = f"{where}: sites.{site.name}"
        if site.router is None:
            out.append(f'{at}.router: the site has no router (router = "tls/HOST:7447")')
        else:
            try:
                check_endpoint(site.router)
                if site.router in routers:
                    out.append(
                        f"{at}.router: endpoint {site.router} is named twice (also "
                        f"sites.{routers[site.router]}.router)"
                    )
                routers.setdefault(site.router, site.name)
            except ConfigError as exc:
                out.append(f"{at}.router: {exc.problem}")
        for link in site.links or ():
            try:
                check_endpoint(link)
            except ConfigError as exc:
                out.append(f"{at}.links: {exc.problem}")
            if link == site.router:
                out.append(f"{at}.links: {link} is the site's own router")
        if site.links is not None and len(set(site.links)) < len(site.links):
            out.append(f"{at}.links: an endpoint is named twice")
        for node in site.nodes:
            if node not in nodes:
                out.append(f"{at}: unknown node {node!r} (nodes: {', '.join(sorted(nodes))})")
    for node in rig.nodes():
        placed = sites_of(rig, node)
        if not placed:
            out.append(f"{where}: sites: node {node!r} is at no site (add it to a site's nodes)")
        elif len(placed) > 1 and node not in MULTI_SITE_NODES:
            out.append(
                f"{where}: sites: node {node!r} is at {len(placed)} sites ({', '.join(placed)}); "
                f"only {' and '.join(sorted(MULTI_SITE_NODES))} may sit at several"
            )
    return out + _placement_problems(rig)


def _placement_problems(rig: Rig) -> list[str]:
    """A coordinator away from a bound station's site (each step would cross the WAN to reach
    the hardware and back); a process whose nodes sit at different sites."""
    out: list[str] = []
    coordinator = sites_of(rig, "coordinator")
    for b in rig.bindings.values():
        here = site_of_station(rig, b.station) if b.station else None
        if here is not None and coordinator and here not in coordinator:
            out.append(
                f"{rig.path}: bindings.{b.name}: station {b.station!r} is at site {here!r}, "
                f"the coordinator at {coordinator[0]!r}: place the coordinator at the "
                "hardware's site, so that a step crosses the WAN once (sim host <-> coordinator)"
            )
    for name, group in rig.processes.items():
        shared = None
        for node in group:
            at = set(sites_of(rig, node))
            shared = at if shared is None else shared & at
        if shared is not None and not shared:
            out.append(
                f"{rig.path}: processes.{name}: its nodes are at different sites: one "
                "process runs at one site"
            )
    return out


def site_layout(rig: Rig, site: str) -> dict[str, tuple[str, ...]]:
    """The processes of one site: the rig's layout, keeping the nodes placed at `site`."""
    here = set(rig.sites[site].nodes)
    out: dict[str, tuple[str, ...]] = {}
    for name, group in rig.layout().items():
        kept = tuple(n for n in group if n in here)
        if kept:
            out[name] = kept
    return out


def site_zid(rig: str, site: str) -> str:
    """The Zenoh id of a site's router, the same on every host: the other sites' access
    control names the link by it (32 hex digits, never all zero)."""
    digest = hashlib.sha256(f"hilmesh/{rig}/site/{site}".encode()).hexdigest()[:32]
    return "1" + digest[1:] if digest[0] == "0" else digest


def node_name(node: str, site: str | None) -> str:
    """The name a node claims on the mesh: a recorder at a site is `recorder-<site>`."""
    if node in MULTI_SITE_NODES and site:
        return f"{node}-{site}"
    return node
