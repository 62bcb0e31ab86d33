"""Zenoh settings of a locked-down deployment's router: TLS, passwords and the rig's ACL.

Each client's credentials are `client`'s: a session opens with them and no rig."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilmesh.errors import ConfigError
from hilmesh.mesh.security.acl import access_control

if TYPE_CHECKING:
    from hilmesh.rig import Rig

USERS_FILE = "users.txt"
"""The router's usrpwd dictionary in a secure folder: one `user:password` a line."""


def secure_router_settings(secure_dir: str | Path, rig: Rig | None = None) -> dict[str, Any]:
    """Zenoh settings (`{path: value}`, for session_config's `extra`) of a locked-down router.

    From a folder made by `hilmesh certs`: ca.pem, router.pem, router-key.pem (mutual TLS: every
    client shows a certificate of this CA), users.txt if present (user/password as well), and
    with a rig its access control, subjects by certificate CN (and user name with users.txt).
    """
    folder = Path(secure_dir)
    need = {
        "root_ca_certificate": folder / "ca.pem",
        "listen_certificate": folder / "router.pem",
        "listen_private_key": folder / "router-key.pem",
    }
    for what, file in need.items():
        if not file.is_file():
            make = (
                f"hilmesh certs init {folder}"
                if what == "root_ca_certificate"
                else f"hilmesh certs issue router --ca {folder}"
            )
            raise ConfigError(str(file), f"missing ({what}); make it with `{make}`")
    tls = {k: str(v.resolve()) for k, v in need.items()}
    settings: dict[str, Any] = {
        "transport/link/tls": {**tls, "enable_mtls": True, "close_link_on_expiration": True}
    }
    users = folder / USERS_FILE
    if users.is_file():
        settings["transport/auth/usrpwd/dictionary_file"] = str(users.resolve())
    if rig is not None:
        settings["access_control"] = access_control(rig, by="both" if users.is_file() else "cert")
    return settings
