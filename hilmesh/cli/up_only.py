"""`hilmesh up RIG --only NODE...`: start some nodes of a rig that is up, e.g. a lost station.

The nodes join the router the running `up` uses (from its state file next to its logs, else
`--router` or the rig's [mesh] connect) and the instrument simulators it opened (a station's
pty or port); nothing starts if the rig is not up or a node named is still alive. They run
until the rig's coordinator leaves (its run ended) or a signal, then stop, instruments safe.
"""

from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError
from hilmesh.launch.lines import Lines
from hilmesh.rig import Rig

_say = Lines()


def _check(rig: Rig, nodes: list[str]) -> None:
    known = rig.nodes()
    for node in nodes:
        if node not in known:
            raise HilmeshError(
                f"--only {node}: not a node of rig {rig.name!r} (nodes: {', '.join(known)})"
            )
        if node == "simhost":
            raise HilmeshError("--only simhost: the sim host's run is the rig's; run `up` again")


def run_only(args: argparse.Namespace, rig: Rig, out: Path) -> int:
    from hilmesh.cli.up import _serving
    from hilmesh.launch.children import Launcher
    from hilmesh.launch.state import read_state
    from hilmesh.launch.up import Up, listening
    from hilmesh.mesh.config import session_config
    from hilmesh.mesh.keys import Keys
    from hilmesh.mesh.session import open_session, stop_on_signals

    nodes = list(dict.fromkeys(args.only))
    _check(rig, nodes)
    state = read_state(out, rig) or {}
    endpoint = args.router or state.get("endpoint") or rig.connect[0]
    if not listening(endpoint):
        raise HilmeshError(
            f"rig {rig.name!r} is not up: no router listens at {endpoint} (start the rig with "
            f"`hilmesh up {rig.path}`)"
        )
    coordinator_gone = threading.Event()

    def on_alive(sample: Any) -> None:
        if str(sample.key_expr).endswith("/coordinator") and "DELETE" in str(sample.kind):
            coordinator_gone.set()

    conf = session_config("client", connect=[endpoint])
    with stop_on_signals() as stop, open_session(conf) as session:
        alive = _serving(session).get(rig.name)
        if not alive:
            raise HilmeshError(f"rig {rig.name!r} is not up on the router at {endpoint}")
        running = [n for n in nodes if n.split(":", 1)[-1] in alive]
        if running:
            raise HilmeshError(f"{', '.join(running)} of rig {rig.name!r} is running already")
        session.liveliness().declare_subscriber(Keys(rig.name).alive_all(), on_alive)
        with Launcher(out / "logs" / "only", forward=_say) as launcher:
            drivers = dict(state.get("drivers") or {})
            up = Up(rig, endpoint, launcher, out, _say, stop=stop, only=nodes, drivers=drivers)
            try:
                up.start()
            except HilmeshError as exc:
                _say(f"hilmesh up: error: {exc}")
                up.stop()
                return 2
            _say(f"hilmesh up: {', '.join(nodes)} of rig {rig.name} ready, on {endpoint}")
            either = _Either(stop, coordinator_gone)
            up.wait(either)
            up.stop(getattr(stop, "urgent", None))
    for node, r in up.result()["nodes"].items():
        if r["status"] not in (0, None):
            _say(f"hilmesh up: {node} ended with status {r['status']}: {r.get('error', '')}")
    return 0 if up.clean else 1


class _Either:
    """Waits like the stop event (signals noticed), also ending when `other` is set."""

    def __init__(self, stop: threading.Event, other: threading.Event) -> None:
        self.stop, self.other = stop, other

    def wait(self, timeout: float) -> bool:
        return self.stop.wait(timeout) or self.other.is_set()
