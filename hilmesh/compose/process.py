"""Process: several nodes of one rig in one OS process, on one shared Zenoh session.

Nodes are activated in dependency order (stations, recorder, coordinator, view, sim host); a sim
host and a coordinator of the same process are wired by the in-process step link
(hilmesh.compose.steplink), so a step is a call. Each node's `run` gets its own thread.

With the rig's `[realtime]` on, the process asks the OS for it before the session opens (so
Zenoh's threads inherit the priority and affinity), freezes the collector once every node is
active, and keeps the rig's priority only on the step path: Zenoh's threads (the callbacks that
carry commands, measurements and outputs) and the sim host's pacer. Every other node's `run`
thread (a station's idle loop, the coordinator's watchdog, the recorder, the view) and the
process's own waiting thread go back to normal priority, and a watchdog at normal priority
stops the rig if a real-time thread stops yielding.

A node that raises is closed at once, as a crash would end it
(its liveliness token disappears, so the coordinator falls back to the model or the sim host to
its local model), and its neighbours go on; the node whose end is the run's end (the sim host)
stops the others when it returns. Stopping deactivates in reverse order: the sim host first, the
stations last with their instruments safe. A second signal (`stop.urgent`) skips every orderly
wait and only makes the instruments safe.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from hilmesh.errors import HilmeshError
from hilmesh.mesh.config import session_config
from hilmesh.mesh.node import Node
from hilmesh.mesh.session import open_session
from hilmesh.realtime import grant
from hilmesh.realtime.config import RealtimeConfig
from hilmesh.realtime.watchdog import SpinWatchdog
from hilmesh.rig import Rig

ORDER = {"station": 0, "recorder": 1, "coordinator": 2, "view": 3, "simhost": 4}
"""Activation order by node kind; deactivation runs in reverse."""
JOIN_S = 10.0
"""How long a node's thread may take to return after the stop event."""

Log = Callable[[str], None]


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def label(node: Node) -> str:
    """How a node names itself in its lines: `station cycler`, `coordinator`, `record`."""
    if node.kind == "station":
        return f"station {node.name}"
    return "record" if node.kind == "recorder" else node.name


def _what(exc: BaseException) -> str:
    return str(exc) if isinstance(exc, HilmeshError) else f"{type(exc).__name__}: {exc}"


class Process:
    """Runs `nodes` of `rig` in this process until the run ends or `stop` is set."""

    def __init__(
        self,
        rig: Rig,
        nodes: Sequence[Node],
        log: Log | None = None,
        err: Log = _stderr,
        realtime: RealtimeConfig | None = None,
    ) -> None:
        names = [n.name for n in nodes]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise HilmeshError(f"node(s) {', '.join(twice)} listed twice in one process")
        self.rig = rig
        self.nodes = sorted(nodes, key=lambda n: ORDER.get(n.kind, 2))
        self.log = log
        self.err = err
        self.realtime = realtime if realtime is not None else rig.realtime
        self.name = process_name(rig, [n.name for n in self.nodes], [_spec(n) for n in self.nodes])
        self.granted: grant.Granted | None = None
        self.group: Any = None  # a StationGroup, when the layout puts stations together here
        for node in self.nodes:
            if log is not None:
                node.log = log
        if any(n.kind == "simhost" for n in self.nodes) and any(
            n.kind == "coordinator" for n in self.nodes
        ):
            from hilmesh.compose.steplink import wire

            wire(self.nodes)

    def run(self, stop: threading.Event) -> int:
        """Activate, run, deactivate and close every node; the worst exit status (0 = clean)."""
        try:
            self.granted = grant.apply(self.realtime, self.name)
        except grant.RealtimeRefused as exc:
            self.err(f"hilmesh {self.name}: error: {exc}")
            return 2
        for line in self.granted.lines:
            self.err(line)
        conf = session_config(**self.rig.session_args())
        with open_session(conf) as session:
            active: list[Node] = []
            for node in self.nodes:
                peers = {n.name: n for n in self.nodes if n is not node}
                try:
                    node.activate(session, peers)
                except Exception as exc:  # one line naming the node, the others stopped
                    node.error = _what(exc).removeprefix(f"{label(node)}: ")
                    node.exit_status = 2
                    self.err(f"hilmesh {label(node)}: error: {node.error}")
                    self._close(node)
                    for other in reversed(active):
                        self._deactivate(other)
                        self._close(other)
                    return 2
                active.append(node)
                self._say(node.ready_line())
            self._open_group(session)
            grant.freeze_gc(self.realtime, self.granted)
            if self.granted.fifo:
                SpinWatchdog(stop, self.err).start()
            threads = [
                threading.Thread(target=self._run, args=(n, stop), name=f"node-{n.name}")
                for n in self.nodes
            ]
            for t in threads:
                t.start()
            grant.background()  # this thread only waits for the end
            counted = not self.granted.fifo
            while not stop.wait(0.05):
                if not counted and len(self.granted.threads) == len(threads):
                    self.granted.fifo_threads = grant.fifo_thread_count()
                    counted = True
                if not any(t.is_alive() for t in threads):
                    break
            stop.set()
            urgent = getattr(stop, "urgent", None)
            if urgent is not None and urgent.is_set():
                self._urgent_exit()
            if self.group is not None:
                self.group.close()
            for node in reversed(self.nodes):
                self._deactivate(node)
            for t in threads:
                t.join(JOIN_S)
                if urgent is not None and urgent.is_set():
                    self._urgent_exit()
            for node in reversed(self.nodes):
                self._close(node)
        return max((n.exit_status for n in self.nodes), default=0)

    def _open_group(self, session: Any) -> None:
        """Stations the layout puts together in this process take one batch a step."""
        stations = self.rig.station_groups().get(self.name)
        if not stations:
            return
        from hilmesh.mesh.keys import Keys
        from hilmesh.stations.daemon.group import StationGroup
        from hilmesh.stations.daemon.node import StationNode

        nodes = [n for n in self.nodes if isinstance(n, StationNode) and n.name in stations]
        if len(nodes) == len(stations):
            self.group = StationGroup(self.name, nodes, Keys(self.rig.name))
            self.group.log = self._say
            self.group.open(session)

    def _run(self, node: Node, stop: threading.Event) -> None:
        if not node.paces_steps:
            grant.background()  # the step work of this node runs in Zenoh's callbacks
        if self.granted is not None:
            self.granted.note_thread(f"node-{node.name}")
        try:
            node.run(stop)
        except Exception as exc:  # a crash of one node: closed as if its process had died
            node.error = _what(exc).removeprefix(f"{label(node)}: ")
            node.exit_status = 2 if isinstance(exc, HilmeshError) else 1
            self.err(f"hilmesh {label(node)}: error: {node.error}")
            self._deactivate(node)
            self._close(node)
        finally:
            if node.ends_run:
                stop.set()

    def _deactivate(self, node: Node) -> None:
        try:
            node.deactivate()
        except Exception as exc:  # exit path: every node is deactivated regardless
            node.exit_status = max(node.exit_status, 1)
            self.err(f"hilmesh {label(node)}: deactivate: {_what(exc)}")

    def _close(self, node: Node) -> None:
        try:
            errors = node.close()
        except Exception as exc:  # exit path: every node is closed regardless
            errors = [_what(exc)]
        for line in errors:
            node.exit_status = max(node.exit_status, 1)
            self.err(f"hilmesh {label(node)}: {line}")

    def _urgent_exit(self) -> None:
        """Second signal: instruments safe, then out without waiting for anyone."""
        for node in self.nodes:
            if node.kind == "station":
                with contextlib.suppress(Exception):
                    node.deactivate()
        self.err("hilmesh: stopped at once (second signal); instruments safe")
        os._exit(130)

    def _say(self, line: str) -> None:
        if self.log is not None:
            self.log(line)
        else:
            print(line, flush=True)

    def summaries(self) -> dict[str, dict[str, Any]]:
        rt = self.granted.summary() if self.granted is not None and self.realtime.enabled else None
        group = {"group": dict(self.group.counters)} if self.group is not None else {}
        return {
            n.name: {
                "status": n.exit_status,
                "error": n.error,
                "realtime": rt,
                **n.summary(),
                **(group if n.kind == "station" else {}),
            }
            for n in self.nodes
        }


def _spec(node: Node) -> str:
    """How the rig's layout names a node: `station:NAME`, `coordinator`, `simhost`, ..."""
    return f"station:{node.name}" if node.kind == "station" else node.kind


def process_name(rig: Rig, names: Sequence[str], specs: Sequence[str]) -> str:
    """The layout's name of the process running `specs` (`[realtime.cpus]` is keyed by it)."""
    for name, group in rig.layout().items():
        if set(group) == set(specs):
            return name
    return "-".join(s.replace(":", "-") for s in specs) or "-".join(names)
