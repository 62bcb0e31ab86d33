"""A site's router: listening where its nodes connect, linked to the other sites' routers.

Its Zenoh id is derived from the rig and the site (`site_zid`), so every other site's access
control can name the link. With a `hilmesh certs` folder it speaks mutual TLS on both sides of
every link (its certificate `router-<site>.pem`, else the folder's `router.pem`; a password
from `users.txt` when the folder keeps one for `router-<site>`) and enforces the site's access
control; without one it routes openly, like a plain single router.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError
from hilmesh.sites import links_of, site_zid

if TYPE_CHECKING:
    import zenoh

    from hilmesh.rig import Rig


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
    extra: dict[str, Any] = {"id": site_zid(rig.name, site)}
    if secure is not None:
        extra.update(secure_settings(rig, site, secure))
    return session_config(
        "router",
        listen=[endpoint],
        connect=links_of(rig.sites, site),
        lease_ms=lease_ms if lease_ms is not None else rig.lease_ms,
        extra=extra,
    )
