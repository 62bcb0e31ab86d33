"""A site's router: listening where its nodes connect, linked to the other sites' routers.

Its Zenoh id is derived from the rig and the site (`site_zid`), so every other site's access
control can name the link. With a `hilmesh certs` folder it speaks mutual TLS on both sides of
every link (its certificate `router-<site>.pem`, else the folder's `router.pem`; a password
from `users.txt` when the folder keeps one for `router-<site>`) and enforces the site's access
control; without one it routes openly, like a plain single router.
"""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError
from hilmesh.rig.sites import links_of, site_zid

if TYPE_CHECKING:
    import zenoh

    from hilmesh.rig import Rig


RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
"""How a site's router retries its links to the other sites' routers."""


def _certificate(folder: Path, site: str) -> tuple[Path, Path]:
    for stem in (f"router-{site}", "router"):
        cert, key = folder / f"{stem}.pem", folder / f"{stem}-key.pem"
        if cert.is_file() and key.is_file():
            return cert, key
    raise ConfigError(
        str(folder),
        f"no certificate for site {site!r}'s router; make it with "
        f"`hilmesh certs issue router-{site} --ca {folder} --san HOST`",
    )


def _password(folder: Path, user: str) -> str | None:
    try:
        lines = (folder / "users.txt").read_text("utf-8").splitlines()
    except OSError:
        return None
    for line in lines:
        name, sep, secret = line.partition(":")
        if sep and name == user:
            return secret
    return None


def secure_settings(rig: Rig, site: str, folder: str | Path) -> dict[str, Any]:
    """Mutual TLS on listen and connect, user/password if kept, the site's access control."""
    from hilmesh.mesh.security.site_acl import site_access_control

    root = Path(folder)
    ca = root / "ca.pem"
    if not ca.is_file():
        raise ConfigError(str(ca), f"missing; make it with `hilmesh certs init {root}`")
    cert, key = _certificate(root, site)
    tls = {
        "root_ca_certificate": str(ca.resolve()),
        "listen_certificate": str(cert.resolve()),
        "listen_private_key": str(key.resolve()),
        "connect_certificate": str(cert.resolve()),
        "connect_private_key": str(key.resolve()),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
    }
    out: dict[str, Any] = {"transport/link/tls": tls}
    users = root / "users.txt"
    if users.is_file():
        out["transport/auth/usrpwd/dictionary_file"] = str(users.resolve())
        secret = _password(root, f"router-{site}")
        if secret is not None:  # what the other sites' routers ask of this one
            out["transport/auth/usrpwd/user"] = f"router-{site}"
            out["transport/auth/usrpwd/password"] = secret
    by = "both" if users.is_file() else "cert"
    out["access_control"] = site_access_control(rig, site, by=by)
    return out


def site_router_config(
    rig: Rig,
    site: str,
    listen: str | None = None,
    secure: str | Path | None = None,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """The Zenoh config of `site`'s router (`listen` overrides the rig's `router`)."""
    from hilmesh.mesh.config import session_config

    here = rig.sites[site]
    endpoint = listen or here.router
    if endpoint is None:
        raise ConfigError(rig.path, "the site has no router", f"sites.{site}.router")
    tls = [e for e in (endpoint, *links_of(rig.sites, site)) if e.startswith("tls/")]
    if tls and secure is None:
        raise ConfigError(
            rig.path,
            f"{tls[0]} is TLS: give the site's certificates with --secure DIR (`hilmesh certs`)",
            f"sites.{site}",
        )
    # A link back is taken within a tenth of a second, not Zenoh's 1 s doubling to 4 s: a site
    # rejoins as soon as the WAN is back, and a flapping link's short ups are not missed.
    extra: dict[str, Any] = {"id": site_zid(rig.name, site), "connect/retry": RETRY}
    if secure is not None:
        extra.update(secure_settings(rig, site, secure))
    return session_config(
        "router",
        listen=[endpoint],
        connect=links_of(rig.sites, site),
        lease_ms=lease_ms if lease_ms is not None else rig.lease_ms,
        extra=extra,
    )


class SiteWatch:
    """The other sites as this site's router sees them: a site is lost when the last token of
    its nodes goes (the link cut, or every node stopped), back when one returns. Each change
    is one line and an event on `event/site-<here>` (`site_lost`, `site_back` with the gap),
    which this site's recorder records: the outage in the site's own recording, whoever else
    could not hear it."""

    def __init__(self, rig: Rig, site: str, put: Any, log: Any) -> None:
        from hilmesh.rig.sites import node_name

        self.rig, self.site, self._put, self._log = rig.name, site, put, log
        self.nodes: dict[str, str] = {}  # token name -> its site
        for other in rig.sites.values():
            if other.name != site:
                for node in other.nodes:
                    self.nodes[node_name(node, other.name).split(":", 1)[-1]] = other.name
        self.alive: dict[str, set[str]] = {s: set() for s in self.nodes.values()}
        self.lost_at: dict[str, float] = {}  # site -> wall time its last token went
        self.outages: list[dict[str, Any]] = []
        self._lock = threading.Lock()

    def on_alive(self, sample: Any) -> None:
        """A liveliness sample of `alive/*` (a Zenoh callback: short, never raises)."""
        from hilmesh.mesh.keys import InvalidKey, parse_key

        try:
            name = parse_key(sample.key_expr).name
        except InvalidKey:
            return
        other = self.nodes.get(name)
        if other is None:
            return
        put = str(sample.kind).endswith("PUT")
        with self._lock:
            here = self.alive[other]
            was = bool(here)
            (here.add if put else here.discard)(name)
            now = time.time()
            if was and not here:
                self.lost_at[other] = now
                event = {"kind": "site_lost", "site": other, "from": now}
                line = f"site {other} lost (its nodes' tokens gone): running on our own"
            elif not was and here and other in self.lost_at:
                start = self.lost_at.pop(other)
                gap = {"site": other, "from": start, "to": now, "gap_s": round(now - start, 3)}
                self.outages.append(gap)
                event = {"kind": "site_back", **gap}
                line = f"site {other} back after {now - start:.2f} s ({name} first)"
            else:
                return
        self._log(f"hilmesh up: site {self.site}: {line}")
        with contextlib.suppress(Exception):  # an event is for the record, never fatal
            self._put(event)


class IdentityWatch:
    """Who is connected to this site's router, by the certificate each link showed: a name
    that is none of the site's own daemons (nor a site router) is refused by the site's access
    control, which denies by default; this says so, once per connection, and counts it (a
    node started at the wrong site, with another site's node's certificate, is the usual
    case). `look` reads the router's admin space."""

    def __init__(self, rig: Rig, site: str, log: Any) -> None:
        from hilmesh.mesh.security.site_acl import site_principals
        from hilmesh.rig.sites import node_name

        self.site, self._log = site, log
        self.known = {w for w in site_principals(rig, site) if not w.startswith("site-")}
        self.known |= {"router", *(f"router-{s}" for s in rig.sites)}
        self.elsewhere = {
            node_name(n, s.name).split(":", 1)[-1]: s.name
            for s in rig.sites.values()
            if s.name != site
            for n in s.nodes
        }
        self.seen: set[str] = set()
        self.refused = 0

    def look(self, session: Any) -> list[str]:
        """The newly refused names, each said in one line (never raises)."""
        import json

        found: list[str] = []
        try:
            zid = str(session.info.zid())
            replies = list(session.get(f"@/{zid}/session/transport/unicast/*/link/*", timeout=2))
        except Exception:
            return found
        for reply in replies:
            try:
                key, link = str(reply.ok.key_expr), json.loads(reply.ok.payload.to_string())
            except Exception:
                continue
            who = link.get("auth_identifier")
            peer = key.split("/unicast/", 1)[-1].split("/", 1)[0]
            if not isinstance(who, str) or who in self.known or peer in self.seen:
                continue
            self.seen.add(peer)
            self.refused += 1
            other = self.elsewhere.get(who)
            why = f"site {other}'s node" if other else "no node of the rig"
            self._log(
                f"hilmesh up: site {self.site}: refused {who} (from {link.get('dst')}): its "
                f"certificate is {why}, not one of {self.site}'s; the site's access control lets "
                f"nothing of it through ({self.refused} refused)"
            )
            found.append(who)
        return found
