"""The station daemon: one instrument on the mesh through a Driver.

plan (the rig resolved before anything opens) -> core (the state machine and the step path,
without the mesh: stream checks k and t, limits clamps and checks; its reports go through the
node's rate-limited hilmesh.mesh.events stream) -> node (the lifecycle on a Zenoh session).
It talks to its instrument only through the Driver contract (hilmesh.stations.drivers.base).

node = StationNode(rig, "cycler")          # or StationNode(rig, plan(rig, "cycler", url))
with node.active(session): node.run(stop)  # `hilmesh station` runs it through serve()
"""

from hilmesh.stations.daemon.node import StationNode
from hilmesh.stations.daemon.plan import Plan, plan

__all__ = ["Plan", "StationNode", "plan"]
