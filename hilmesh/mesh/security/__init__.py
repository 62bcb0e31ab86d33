"""Security of a deployment across labs: access control, refusal diagnosis, credentials.

- `acl`: the router's access control derived from a rig (deny by default).
- `refusal`: which of Zenoh's identical "Unable to connect" refusals happened, by probing.
- `settings`: a router's mutual TLS / passwords / ACL from a CA folder; a client's credentials
  from `$HILMESH_ZENOH_CONFIG`.
"""

from hilmesh.mesh.security.acl import BY, ROLES, Grant, access_control, allowed, principals, render
from hilmesh.mesh.security.client import CLIENT_CONFIG_ENV, with_client_file
from hilmesh.mesh.security.refusal import (
    PROBE_TIMEOUT,
    Diagnosis,
    diagnose,
    diagnose_endpoint,
    explain_refusal,
    speaks_tls,
)
from hilmesh.mesh.security.settings import USERS_FILE, secure_router_settings

__all__ = [
    "BY",
    "CLIENT_CONFIG_ENV",
    "PROBE_TIMEOUT",
    "ROLES",
    "USERS_FILE",
    "Diagnosis",
    "Grant",
    "access_control",
    "allowed",
    "diagnose",
    "diagnose_endpoint",
    "explain_refusal",
    "principals",
    "render",
    "secure_router_settings",
    "speaks_tls",
    "with_client_file",
]
