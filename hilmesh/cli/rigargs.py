"""A rig file where a command otherwise takes ratings: `hilmesh similarity RIG [BINDING]`,
`hilmesh scale RIG [BINDING]`. The rig says what a user would re-type (prototype, hardware,
step, vehicle, cycle, start, duration, limits, initial state), so the prediction is of the run
`hilmesh up RIG` makes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hilmesh.errors import ConfigError

if TYPE_CHECKING:
    from hilmesh.rig import Rig
    from hilmesh.rig.entries import BindingConfig, StationConfig


def is_rig_file(text: str) -> bool:
    """An existing .toml file with a [rig] table (a rating or spec TOML has none)."""
    p = Path(text)
    if p.suffix.lower() != ".toml" or not p.is_file():
        return False
    from hilmesh.configfile.read import read_toml

    try:
        return isinstance(read_toml(p).get("rig"), dict)
    except ConfigError:
        return False


@dataclass(frozen=True)
class RigBinding:
    """One binding of a rig with the station and hardware rating it is bound to."""

    rig: Rig
    binding: BindingConfig
    station: StationConfig
    hardware: str

    def words(self) -> str:
        """`rig motor (deploy/rigs/motor.toml), binding motor on station motordyno`."""
        return (
            f"rig {self.rig.name} ({self.rig.path}), binding {self.binding.name} on station "
            f"{self.station.name}"
        )


def rig_binding(path: str, name: str | None) -> RigBinding:
    """The binding `name` of the rig at `path` (the only one with a station when None)."""
    from hilmesh.rig import load_rig
    from hilmesh.view.services import did_you_mean

    rig = load_rig(path)
    with_station = [b for b in rig.bindings.values() if b.station]
    if name is None:
        if len(with_station) != 1:
            names = ", ".join(b.name for b in with_station) or "none"
            raise ConfigError(
                path, f"name the binding: RIG BINDING (bindings with a station: {names})"
            )
        b = with_station[0]
    else:
        if name not in rig.bindings:
            known = list(rig.bindings)
            raise ConfigError(
                path,
                f"no binding {name!r} (bindings: {', '.join(known) or 'none'})"
                + did_you_mean(name, known),
            )
        b = rig.bindings[name]
    if not b.station:
        raise ConfigError(path, "has no station: no hardware to compare", f"bindings.{b.name}")
    st = rig.stations[b.station]
    if not st.rating:
        raise ConfigError(
            path,
            "names no rating: the hardware is not known (give rating = NAME, or use "
            "PROTOTYPE HARDWARE)",
            f"stations.{st.name}",
        )
    return RigBinding(rig, b, st, st.rating)
