"""The station: one instrument on the mesh through a Driver (see hilmesh.stations.node).

node = StationNode(rig, "cycler")          # or StationNode(rig, plan(rig, "cycler", url))
with node.active(session): node.run(stop)  # `hilmesh station` runs it through serve()
"""

from __future__ import annotations

from hilmesh.stations.node import StationNode
from hilmesh.stations.plan import Plan, plan

__all__ = ["Plan", "StationNode", "plan"]
