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
import threading
import time
from pathlib import Path
from typing import Any

from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.launch.children import Launcher
from hilmesh.launch.lines import Lines, Watch
from hilmesh.rig import Rig

_say = Lines()


def _site(rig: Rig, name: str) -> None:
    from hilmesh.rig.sites import site_problems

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
    from hilmesh.launch.up import listening
    from hilmesh.rig.sites import links_of

    by_router = {s.router: s.name for s in rig.sites.values()}
    for link in links_of(rig.sites, site):
        if not listening(link):
            other = by_router.get(link, "another site")
            _say(
                f"hilmesh up: site {site}: site {other}'s router {link} is not reachable yet: "
                f"{site} runs on its own and links when it comes"
            )


def identities(rig: Rig, site: str, folder: str | Path) -> dict[str, dict[str, str]]:
    """Each process of the site, its own client identity: `HILMESH_ZENOH_CONFIG` set to the
    `hilmesh certs` file of its node (a process of several nodes: its first station's, else its
    first node's; the access control lets such a process act as any of its stations). A file
    that is missing is one ConfigError naming the command that makes it."""
    from hilmesh.mesh.security.client import CLIENT_CONFIG_ENV
    from hilmesh.rig.sites import node_name, site_layout

    out: dict[str, dict[str, str]] = {}
    for process, nodes in site_layout(rig, site).items():
        node = next((n for n in nodes if n.startswith("station:")), nodes[0])
        who = node_name(node, site).split(":", 1)[-1]
        path = Path(folder) / f"{who}-client.json5"
        if not path.is_file():
            raise ConfigError(
                str(path),
                f"site {site}: no client identity for {who}; make it with "
                f"`hilmesh certs issue {who} --ca {folder}`",
            )
        out[process] = {CLIENT_CONFIG_ENV: str(path.resolve())}
    return out


class _SiteLauncher(Launcher):
    """A launcher that gives each of the site's processes its own environment (by label)."""

    def __init__(self, log_dir: Path, forward: Any, envs: dict[str, dict[str, str]]) -> None:
        super().__init__(log_dir, forward)
        self.envs = envs

    def hilmesh(
        self,
        name: str,
        *args: str,
        label: str | None = None,
        priority: int | None = None,
        env: dict[str, str] | None = None,
    ) -> Any:
        own = env if env is not None else self.envs.get(label or "")
        return super().hilmesh(name, *args, label=label, priority=priority, env=own)


def _watch_identities(session: Any, rig: Rig, site: str, stop: threading.Event) -> Any:
    """A thread that says every connection the site's access control refuses (by the name
    its certificate shows), until `stop`."""
    from hilmesh.launch.site_router import IdentityWatch

    watch = IdentityWatch(rig, site, _say)

    def loop() -> None:
        while not stop.wait(0.5):
            watch.look(session)

    thread = threading.Thread(target=loop, name="site-identities", daemon=True)
    thread.start()
    return thread


def _watch_sites(session: Any, rig: Rig, site: str) -> Any:
    """The router's line per node joining or leaving, and the other sites lost and back,
    recorded as events of `site-<site>` (hilmesh.launch.site_router.SiteWatch)."""
    from hilmesh.cli.up import _alive_log
    from hilmesh.launch.site_router import SiteWatch
    from hilmesh.mesh.codec import encode_obj, make_event
    from hilmesh.mesh.keys import Keys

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
    from hilmesh.launch.site_router import site_router_config
    from hilmesh.launch.up import Up, listening
    from hilmesh.mesh.config import session_config
    from hilmesh.mesh.session import MeshError, open_session, stop_on_signals
    from hilmesh.realtime import grant
    from hilmesh.rig.sites import site_layout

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
        for line in grant.for_router(rig.realtime).lines:
            _say(line)
    envs = identities(rig, site, args.secure) if args.secure else {}
    t0 = time.monotonic()
    watch = Watch(rig.name, _say)
    layout = site_layout(rig, site)
    with contextlib.ExitStack() as opened:
        try:
            session = opened.enter_context(open_session(conf))
            grant.background()  # Zenoh's threads keep the priority; this one needs none
        except MeshError as exc:
            _say(f"hilmesh up: site {site}: its router {endpoint} is unreachable: {exc}")
            return 2
        if not args.no_router:
            _say(f"hilmesh up: site {site}: router listening on {endpoint}")
        _watch_sites(session, rig, site)
        _links_said(rig, site)
        looking = threading.Event()
        opened.callback(looking.set)  # before the session closes (the stack unwinds in reverse)
        if args.secure and not args.no_router:
            _watch_identities(session, rig, site, looking)
        launcher_ = _SiteLauncher(out / "logs", _say, envs)
        with stop_on_signals() as stop, launcher_ as launcher:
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
