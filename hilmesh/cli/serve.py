"""`serve()`: run nodes of a rig in this process with signals handled one way for every daemon.

SIGINT/SIGTERM stop the nodes in order (sim host first, stations last with their instruments
safe); a second signal stops at once, instruments still safe. The daemon commands only parse
their options and call this.
"""

from __future__ import annotations

from collections.abc import Sequence

from hilmesh.compose.process import Process
from hilmesh.mesh.node import Node
from hilmesh.mesh.session import stop_on_signals
from hilmesh.rig import Rig


def serve(rig: Rig, nodes: Sequence[Node]) -> tuple[Process, int]:
    """Run `nodes` until the run ends or a signal; the process (for summaries) and exit status."""
    with stop_on_signals() as stop:
        process = Process(rig, nodes)
        code = process.run(stop)
    return process, code
