"""`hilmesh up RIG --site NAME`: one site's part of a rig: its router, linked to the other
sites' routers, and the nodes placed there.

The site's router listens at the site's `router` endpoint (or `--router`), connects to its
`links` and keeps trying those it cannot reach yet: a site whose link is down runs its own
nodes, and the routers link by themselves when the other site comes. The run ends with the
sim host's, at the sim host's site; a site without the sim host runs until a signal.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path
from typing import Any

from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.rig import Rig
from hilmesh.up_lines import Lines, Watch

_say = Lines()


def _site(rig: Rig, name: str) -> None:
    from hilmesh.sites import site_problems

    if not rig.sites:
        raise ConfigError(rig.path, "--site: the rig has no [sites]")
    if name not in rig.sites:
        raise ConfigError(
            rig.path, f"--site {name}: no such site (sites: {', '.join(rig.sites)})", "sites"
        )
    problems = site_problems(rig)
    if problems:
        raise ConfigError(rig.path, f"{problems[0]} ({len(problems)} problem(s): `rig check`)")


def _links_said(rig: Rig, site: str) -> None:
    """One line per other site's router this one cannot reach yet (the site runs on)."""
    from hilmesh.sites import links_of
    from hilmesh.up import listening

    by_router = {s.router: s.name for s in rig.sites.values()}
    for link in links_of(rig.sites, site):
        if not listening(link):
            other = by_router.get(link, "another site")
            _say(
                f"hilmesh up: site {site}: site {other}'s router {link} is not reachable yet: "
                f"{site} runs on its own and links when it comes"
            )


def _watch_sites(session: Any, rig: Rig, site: str) -> Any:
    """The router's line per node joining or leaving, and the other sites lost and back,
    recorded as events of `site-<site>` (hilmesh.site_router.SiteWatch)."""
    from hilmesh.cli.up import _alive_log
    from hilmesh.mesh.codec import encode_obj, make_event
    from hilmesh.mesh.keys import Keys
    from hilmesh.site_router import SiteWatch

    source = f"site-{site}"
    key = Keys(rig.name).event(source)

    def put(event: dict[str, Any]) -> None:
        kind = event.pop("kind")
        session.put(key, encode_obj(make_event(kind, source, **event)))

    sites = SiteWatch(rig, site, put, _say)
    nodes = _alive_log(rig.name)

    def on_alive(sample: Any) -> None:
        nodes(sample)
        sites.on_alive(sample)

    session.liveliness().declare_subscriber(f"hil/{rig.name}/alive/*", on_alive, history=True)
    return sites


def run_site(args: argparse.Namespace, rig: Rig, out: Path) -> int:
    from hilmesh.cli.up import _QUIET, _end
    from hilmesh.launch import Launcher
    from hilmesh.mesh.config import session_config
    from hilmesh.mesh.session import MeshError, open_session, stop_on_signals
    from hilmesh.site_router import site_router_config
    from hilmesh.sites import site_layout
    from hilmesh.up import Up, listening

    site = args.site
    _site(rig, site)
    endpoint = args.router or rig.sites[site].router
    assert endpoint is not None
    if args.no_router:
        if not listening(endpoint):
            _say(f"hilmesh up: site {site}: its router {endpoint} is unreachable")
            return 2
        conf = session_config("client", connect=[endpoint])
    else:
        conf = site_router_config(rig, site, listen=args.router, secure=args.secure)
    t0 = time.monotonic()
    watch = Watch(rig.name, _say)
    layout = site_layout(rig, site)
    with contextlib.ExitStack() as opened:
        try:
            session = opened.enter_context(open_session(conf))
        except MeshError as exc:
            _say(f"hilmesh up: site {site}: its router {endpoint} is unreachable: {exc}")
            return 2
        if not args.no_router:
            _say(f"hilmesh up: site {site}: router listening on {endpoint}")
        _watch_sites(session, rig, site)
        _links_said(rig, site)
        with stop_on_signals() as stop, Launcher(out / "logs", forward=_say) as launcher:
            up = Up(
                rig, endpoint, launcher, out, _say, args.steps, args.view_port, stop,
                layout=layout, site=site,
            )  # fmt: skip
            try:
                up.start()
            except HilmeshError as exc:
                watch.ending = True
                _QUIET.set()
                _say(f"hilmesh up: site {site}: error: {exc}")
                up.stop()
                return 2
            nodes = ", ".join(n for g in layout.values() for n in g)
            _say(
                f"hilmesh up: {rig.name}: site {site} ready ({nodes}) after "
                f"{time.monotonic() - t0:.1f} s"
            )
            try:
                up.wait(stop)
            finally:
                watch.ending = True
                _QUIET.set()
                up.stop(getattr(stop, "urgent", None))
    result: dict[str, Any] = up.result()
    result["site"] = site
    if not any(g.has_simhost for g in up.groups):  # the run's lines are the sim host's site's
        return 0 if up.clean else 1
    return _end(args, rig, result, watch, up.clean)
