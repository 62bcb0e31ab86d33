"""Building a rig's nodes by name: `station:<name>`, `coordinator`, `recorder`, `simhost`, `view`.

Only the chosen node's module is imported, so a station process does not pay for the vehicle
model nor a coordinator for matplotlib.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError
from hilmesh.mesh.node import Node
from hilmesh.rig import Rig


@dataclass
class NodeOptions:
    """What the command line may set per node kind (everything else comes from the rig)."""

    out_dir: str | Path | None = None  # recorder
    drivers: dict[str, str] = field(default_factory=dict)  # station name -> driver URL
    arm: bool = False  # stations start armed
    wait: float = 20.0  # coordinator: stations; sim host: coordinator
    steps: int | None = None  # sim host
    trace: list[Any] | None = None  # sim host: per-step feedback
    recorder: dict[str, Any] = field(default_factory=dict)  # flush_s, rotate_bytes, ...
    view: dict[str, Any] = field(default_factory=dict)  # port, rate
    site: str | None = None  # the rig's site: the recorder there claims recorder-<site>


def make_node(rig: Rig, spec: str, options: NodeOptions | None = None) -> Node:
    """The node `spec` names, configured from the rig (no I/O)."""
    o = options or NodeOptions()
    if spec.startswith("station:"):
        name = spec.split(":", 1)[1]
        if name not in rig.stations:
            raise HilmeshError(
                f"{rig.path}: no station {name!r} (stations: {', '.join(rig.stations) or 'none'})"
            )
        from hilmesh.stations.daemon.node import StationNode

        return StationNode(rig, name, driver_url=o.drivers.get(name), arm=o.arm)
    if spec == "coordinator":
        from hilmesh.coordinator.node import CoordinatorNode

        return CoordinatorNode(rig, wait=o.wait)
    if spec == "recorder":
        from hilmesh.record.node import RecorderNode

        return RecorderNode(rig, o.out_dir, site=o.site, **o.recorder)
    if spec == "simhost":
        from hilmesh.simhost.node import SimHostNode

        return SimHostNode(rig, steps=o.steps, wait=max(o.wait, 30.0), trace=o.trace)
    if spec == "view":
        try:
            from hilmesh.view.node import ViewNode
        except ImportError as exc:
            raise HilmeshError(f"the live view is not available here ({exc})") from None
        return ViewNode(rig, **o.view)
    nodes = ", ".join(rig.nodes())
    raise HilmeshError(f"unknown node {spec!r} (nodes of rig {rig.name}: {nodes})")
