"""A client's credentials for its session: the TLS and password sections of its own file.

Below the rig: a session opens with these and nothing of the rig's access control.
"""

from __future__ import annotations

import json
import os

import zenoh

from hilmesh.mesh.security.refusal import config_value

CLIENT_CONFIG_ENV = "HILMESH_ZENOH_CONFIG"
_CLIENT_SECTIONS = ("transport/link/tls", "transport/auth/usrpwd")


def with_client_file(conf: zenoh.Config, path: str | None = None) -> zenoh.Config:
    """Add the TLS and user/password settings of a client JSON5 file to `conf`.

    The file is `path`, else `$HILMESH_ZENOH_CONFIG`; without either, or for a router, `conf`
    is returned as it is. Only credentials are taken: mode and endpoints stay the rig's (every
    daemon of a rig shares one rig file, while each host holds its own certificate and password).
    """
    from hilmesh.mesh.config import load_file  # config imports nothing of ours: no cycle

    path = path or os.environ.get(CLIENT_CONFIG_ENV) or None
    if path is None or config_value(conf, "mode") == "router":
        return conf
    source = load_file(path)
    for section in _CLIENT_SECTIONS:
        for key, value in (config_value(source, section) or {}).items():
            if value is not None:
                conf.insert_json5(f"{section}/{key}", json.dumps(value))
    return conf
