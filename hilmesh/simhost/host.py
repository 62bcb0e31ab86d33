"""What the simulation host's run is made of, without the mesh: run statistics and sizing.

The node that steps the vehicle over the mesh is hilmesh.simhost.node.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hilmesh.components import registry
from hilmesh.rig import Rig
from hilmesh.vehicle.params import VehicleParams
from hilmesh.vehicle.sizing import sized_for

NAME = "simhost"


@dataclass
class RunStats:
    """What a run did, reported at its end and in the `done` event."""

    steps: int = 0
    wall: float = 0.0
    malformed: int = 0
    local_steps: int = 0  # steps answered by the host's own model (mesh unreachable)
    outages: int = 0
    round_trips: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        rt = sorted(self.round_trips)
        n = len(rt)

        def pct(p: float) -> float | None:
            return round(rt[min(n - 1, int(n * p))] * 1e6, 1) if n else None

        return {
            "steps": self.steps,
            "wall_s": round(self.wall, 3),
            "steps_per_s": round(self.steps / self.wall, 1) if self.wall > 0 else None,
            "malformed": self.malformed,
            "local_steps": self.local_steps,
            "outages": self.outages,
            "rt_p50_us": pct(0.5),
            "rt_p99_us": pct(0.99),
        }


def sized_by_bindings(params: VehicleParams, rig: Rig) -> VehicleParams:
    """The vehicle with every bound part sized from its binding's prototype rating."""
    for b in rig.bindings.values():
        params = sized_for(params, registry.rating(b.prototype, b.component), b.initial)
    return params
