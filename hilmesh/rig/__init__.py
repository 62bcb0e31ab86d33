"""The rig file: what a run is made of, read and checked before anything starts.

`file` holds the `Rig` and its loading, `entries` the checks of each station and binding entry,
`sites` the placement of nodes at labs. Everything else imports from here.
"""

from hilmesh.rig.entries import BindingConfig, StationConfig
from hilmesh.rig.file import DEFAULT_CONNECT, Rig, SyncMode, check, load_rig, rig_from_dict

__all__ = [
    "DEFAULT_CONNECT",
    "BindingConfig",
    "Rig",
    "StationConfig",
    "SyncMode",
    "check",
    "load_rig",
    "rig_from_dict",
]
