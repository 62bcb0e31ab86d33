"""The station: one instrument on the mesh through a Driver (see hilmesh.stations.node).

    node = StationNode(rig, "cycler")          # or StationNode(rig, plan(rig, "cycler", url))
    with node.active(session): node.run(stop)  # hilmesh.process.Process does this for a rig

`StationDaemon` runs one station alone in its process (its own session, the stop event and
the exit status), as `hilmesh station` does.
"""

from __future__ import annotations

import sys
import threading
from typing import TextIO

from hilmesh.rig import Rig
from hilmesh.stations.node import StationNode
from hilmesh.stations.plan import Plan, plan

__all__ = ["Plan", "StationDaemon", "StationNode", "plan"]


class StationDaemon:
    """`hilmesh station` until the CLI runs every node through one `serve()`: one session,
    the StationNode's lifecycle, the exit status."""

    def __init__(self, rig: Rig, plan: Plan, out: TextIO = sys.stdout) -> None:
        self.rig = rig
        self.plan = plan
        self.out = out

    def run(self, stop: threading.Event, arm: bool = False) -> int:
        from hilmesh.mesh.config import session_config
        from hilmesh.mesh.session import open_session

        node = StationNode(self.rig, self.plan, arm=arm)
        out = self.out
        node.log = lambda line: print(line, file=out, flush=True)
        errors: list[str] = []
        with open_session(session_config(**self.rig.session_args())) as session:
            try:
                node.activate(session)
                node.log(node.ready_line())
                node.run(stop)
            finally:
                errors = node.close()
        if errors:
            print(
                f"hilmesh station {node.name}: stopped; {'; '.join(errors)}",
                file=sys.stderr,
                flush=True,
            )
            return 1
        return node.exit_status
