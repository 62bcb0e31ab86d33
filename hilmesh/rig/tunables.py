"""What a rig may declare tunable: each station's and each binding's catalogue of names.

The rig file is checked against these before anything starts; the station and the coordinator
apply the same names live (`hilmesh.stations.daemon.tunables`, `hilmesh.coordinator.tunables`).
Pure functions of the component's spec and the prototype's rating.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

from hilmesh.errors import ConfigError

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Rating, Spec

BINDING_PLAIN = {"T_b": "s", "method": "", "compensate": "", "staleness": "s"}
"""The tunables every binding has, with their units ("": not a quantity)."""


def station_catalogue(units: Mapping[str, str], inputs: Sequence[str]) -> dict[str, str]:
    """Every tunable a station of these signals (signal -> unit) may declare -> its unit."""
    out = {f"limits.{s}": u for s, u in units.items()}
    out.update({f"rate_limits.{s}": f"({units.get(s, '1')})/s" for s in inputs})
    out["cmd_timeout"] = "s"
    return out


def binding_catalogue(spec: Spec, prototype: Rating) -> dict[str, str]:
    """Every tunable name a binding of this kind and prototype may declare -> its unit."""
    out = {f"limits.{n}": spec.variable(n).unit for n in spec.inputs}
    out.update(BINDING_PLAIN)
    for name in spec.parameters:
        if name in prototype.values and name not in prototype.tables and name != "n_cells":
            out[f"model.{name}"] = spec.variable(name).unit
    return out


def check_declared(names: Sequence[str], known: Mapping[str, str], where: str, at: str) -> None:
    """A rig's `tunable` list: every name one the station or binding has (ConfigError)."""
    for name in names:
        if name not in known:
            raise ConfigError(where, f"unknown tunable {name!r} (tunables: {', '.join(known)})", at)
