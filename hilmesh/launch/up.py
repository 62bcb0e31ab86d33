"""Bring a whole rig up on one machine: router, instrument simulators, stations, coordinator,
recorder, then the sim host; and down again in order.

Each process of the rig's layout (`Rig.layout()`, from `[processes]`) is one
`hilmesh node --rig RIG NODE...` child. The children that do not run the sim host start first
and must all report ready; the sim host's process starts last. When its run ends (or on a
signal) the others stop in order: sim host, view, coordinator, recorder, stations last with
their instruments safe. A child that dies while the rig starts stops the others at once, and
the error names it. A node lost mid-run is reported and the run goes on when the rig can: a
station's binding is on its model until the operator restarts it (`--only station:NAME`);
only the loss of what the run cannot do without (the coordinator, apart from its sim host)
ends it. Like `ros2 launch` with component containers, but for one rig file.
"""

from __future__ import annotations

import contextlib
import json
import re
import signal
import socket
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from hilmesh.errors import HilmeshError
from hilmesh.launch.children import Child, Launcher
from hilmesh.realtime import grant
from hilmesh.rig import Rig

RANK = {"station": 0, "recorder": 1, "coordinator": 2, "view": 3, "simhost": 4}
READY_S = 60.0
"""How long a process may take to report every node ready."""
STOP_GRACE_S = 30.0
"""How long a process may take to stop after SIGTERM (the recorder finishes its file)."""

Log = Callable[[str], None]


class Waits(Protocol):
    """What `Up.wait` waits on: a stop event (or anything that waits like one)."""

    def wait(self, timeout: float) -> bool: ...


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def listening(endpoint: str, timeout: float = 0.3) -> bool:
    """Whether something accepts TCP connections at a `tcp/HOST:PORT` (or tls/) endpoint."""
    _, _, address = endpoint.partition("/")
    host, _, port = address.split("?")[0].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def _kind(node: str) -> str:
    return node.split(":", 1)[0]


def exit_text(code: int | None) -> str:
    """An exit status in words: `exit status 2`, `signal SIGKILL`."""
    if code is None:
        return "no exit status"
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"signal {signal.Signals(-code).name}"
    return f"exit status {code}"


@dataclass
class Group:
    """One process of the layout and what it reported."""

    name: str
    nodes: tuple[str, ...]
    child: Child | None = None
    status: int | None = None
    report: dict[str, Any] = field(default_factory=dict)
    lost: bool = False

    @property
    def rank(self) -> int:
        return max(RANK.get(_kind(n), 2) for n in self.nodes)

    @property
    def has_simhost(self) -> bool:
        return "simhost" in self.nodes


class Up:
    """One rig's processes on `endpoint`, started by `launcher` (which always stops them).

    `only` starts just those nodes (each in its own process) to join a rig already up;
    `drivers` are station driver URLs already filled in (the running rig's simulators).
    `stop` (a signal's event) ends a start under way at once."""

    def __init__(
        self,
        rig: Rig,
        endpoint: str,
        launcher: Launcher,
        out_dir: Path,
        log: Log = _stderr,
        steps: int | None = None,
        view_port: int | None = None,
        stop: threading.Event | None = None,
        only: Sequence[str] = (),
        drivers: dict[str, str] | None = None,
        layout: dict[str, tuple[str, ...]] | None = None,
        site: str | None = None,
    ) -> None:
        self.rig = rig
        self.endpoint = endpoint
        self.launcher = launcher
        self.out_dir = out_dir
        self.log = log
        self.steps = steps
        self.view_port = view_port
        self.stop_event = stop
        self.only = tuple(only)
        if self.only:
            self.groups = [Group(n.replace(":", "-"), (n,)) for n in self.only]
        else:
            groups = layout if layout is not None else rig.layout()  # a site's: its part
            self.groups = [Group(name, nodes) for name, nodes in groups.items()]
        self.site = site
        self.simulators: dict[str, Child] = {}
        self.drivers: dict[str, str] = dict(drivers or {})
        self.n_steps: int | None = None
        self._gone: set[str] = set()
        # A simulator stands in for an instrument with a real-time controller of its own: under
        # [realtime] it runs at the rig's priority, so it answers like one on a busy machine.
        self._sim_priority = grant.priority(rig.realtime) if rig.realtime.enabled else None

    # -- start ----------------------------------------------------------------------------------
    def _stations(self) -> list[str]:
        nodes = {n for g in self.groups for n in g.nodes}
        return [s for s in self.rig.stations if f"station:{s}" in nodes]

    def start_simulators(self) -> None:
        """Start the instrument simulators the rig names; fill their pty/port into the URLs."""
        for name in self._stations():
            st = self.rig.stations[name]
            if name in self.drivers:
                continue
            if not st.simulators:
                if st.needs_simulator:
                    raise HilmeshError(
                        f"{self.rig.path}: stations.{name}.driver has a placeholder "
                        f"({st.driver}) but no simulator to fill it in"
                    )
                continue
            found: dict[str, str] = {}
            for sim, program, raw_args in st.simulators:
                args = [_fill(a, found) for a in raw_args]
                tag = f"{self.rig.name}-{name}-{sim or 'instrument'}"
                shown = f"{name}-{sim or 'instrument'}"
                if program == "modbus-sim":
                    module = ("-m", "hilmesh.emulators.modbus")
                    child = self.launcher.python(
                        tag, *module, *args, label=shown, priority=self._sim_priority
                    )
                else:
                    child = self.launcher.hilmesh(
                        tag, "instrument-sim", *args, label=shown, priority=self._sim_priority
                    )
                self.simulators[f"{name}.{sim}"] = child
                m = child.wait_line(
                    r"(?:instrument|modbus)-sim: (?:pty (\S+)|tcp (\S+):(\d+))",
                    READY_S,
                    self._abort,
                )
                prefix = f"{sim}." if sim else ""
                for key, value in (("pty", m.group(1)), ("host", m.group(2)), ("port", m.group(3))):
                    if value is not None:
                        found[prefix + key] = value
                where = m.group(1) or f"{m.group(2)}:{m.group(3)}"
                self.log(f"hilmesh up: {name}: {sim or program} on {where}")
            url = _fill(st.driver, found)
            if "{" in url:
                raise HilmeshError(
                    f"{self.rig.path}: stations.{name}.driver {url!r} names what no simulator "
                    f"opened (opened: {', '.join(sorted(found)) or 'nothing'})"
                )
            self.drivers[name] = url

    def _args(self, group: Group) -> list[str]:
        args = ["node", "--rig", self.rig.path, "--connect", self.endpoint, "--json"]
        args += ["--out", str(self.out_dir), "--rt" if self.rig.realtime.enabled else "--no-rt"]
        if self.site is not None:
            args += ["--site", self.site]
        for node in group.nodes:
            if node.startswith("station:") and node[8:] in self.drivers:
                args += ["--driver", f"{node[8:]}={self.drivers[node[8:]]}"]
        if self.steps is not None and group.has_simhost:
            args += ["--steps", str(self.steps)]
        if self.view_port is not None and "view" in group.nodes:
            args += ["--view-port", str(self.view_port)]
        return [*args, *group.nodes]

    def _spawn(self, group: Group) -> None:
        name = f"{self.rig.name}-{group.name}"
        group.child = self.launcher.hilmesh(name, *self._args(group), label=group.name)

    def _abort(self) -> str | None:
        """Why a start under way must give up: a signal, or a child that died meanwhile."""
        if self.stop_event is not None and self.stop_event.is_set():
            return "stopped by a signal before the rig was up"
        children = [(g.name, g.child) for g in self.groups]
        for name, child in (*children, *self.simulators.items()):
            if child is not None and child.proc.poll() is not None:
                return (
                    f"{name} exited with {exit_text(child.proc.returncode)} while the rig was "
                    f"starting: {child.tail()}"
                )
        return None

    def _ready(self, group: Group) -> None:
        assert group.child is not None
        for node in group.nodes:
            m = group.child.wait_line(
                rf"hilmesh {re.escape(label(node))}:.*\bready\b", READY_S, self._abort
            )
            if node == "simhost":
                steps = re.search(r"(\d+) steps of", m.string)
                self.n_steps = int(steps.group(1)) if steps else None
                asked, runs = self.steps, self.n_steps
                if asked is not None and runs is not None and asked > runs:
                    self.log(
                        f"hilmesh up: --steps {self.steps} above the rig's duration: "
                        f"running {self.n_steps}"
                    )

    def start(self) -> None:
        """Everything but the sim host's process, each ready; then the sim host's."""
        self.start_simulators()
        first = [g for g in self.groups if not g.has_simhost]
        last = [g for g in self.groups if g.has_simhost]
        for g in sorted(first, key=lambda g: g.rank):
            self._spawn(g)
        for g in sorted(first, key=lambda g: g.rank):
            self._ready(g)
        for g in last:
            self._spawn(g)
            self._ready(g)

    def restart(self, node: str) -> None:
        """Start a lost node's process again and wait until it is ready (a scenario's `start`,
        as `--only NODE` does from outside); HilmeshError when it cannot be."""
        group = next((g for g in self.groups if node in g.nodes), None)
        if group is None or group.child is None:
            raise HilmeshError(f"no process of {node} was launched")
        if group.child.proc.poll() is None:
            raise HilmeshError(f"{node} is running already")
        name = f"{self.rig.name}-{group.name}-again"
        group.child = self.launcher.hilmesh(name, *self._args(group), label=group.name)
        self._ready(group)
        group.lost = False
        self._gone.discard(group.name)

    # -- run and stop ---------------------------------------------------------------------------
    def wait(self, stop: Waits) -> None:
        """Until the sim host's process ends, a node the rig cannot do without is lost, or `stop`
        is set. Every other loss is reported (one line) and the run goes on."""
        while not stop.wait(0.1):
            for g in self.groups:
                if g.child is None or g.name in self._gone or g.child.proc.poll() is None:
                    continue
                self._gone.add(g.name)
                if g.has_simhost:
                    return
                g.lost = True
                fatal = self._lost(g)
                if fatal or (self.only and len(self._gone) == len(self.groups)):
                    return
            for name, child in self.simulators.items():
                if name not in self._gone and child.proc.poll() is not None:
                    self._gone.add(name)
                    self.log(
                        f"hilmesh up: instrument simulator {name} ended with "
                        f"{exit_text(child.proc.returncode)}: {child.tail()}"
                    )

    def _lost(self, g: Group) -> bool:
        """Report a process lost mid-run; whether the run must end for it."""
        assert g.child is not None
        self.log(
            f"hilmesh up: {g.name} ({', '.join(g.nodes)}) ended with "
            f"{exit_text(g.child.proc.returncode)}: {g.child.tail()}"
        )
        rig = self.rig.path
        if "coordinator" in g.nodes and not self.only:
            self.log(f"hilmesh up: {self.rig.name}: cannot go on without the coordinator: stopping")
            return True
        for node in g.nodes:
            if node.startswith("station:"):
                station = node[8:]
                for b in (n for n, b in self.rig.bindings.items() if b.station == station):
                    self.log(
                        f"hilmesh up: {b} goes on on its model; to bring {station} back: "
                        f"`hilmesh up {rig} --only {node}`, then `hilmesh ctl --rig {rig} "
                        f"reset {b}` and `hilmesh ctl --rig {rig} online {b}`"
                    )
            elif node == "recorder":
                self.log(f"hilmesh up: {self.rig.name}: the run goes on unrecorded")
        return False

    def stop(self, urgent: threading.Event | None = None) -> None:
        """Stop every process, sim host first, stations last (and their simulators after)."""
        for g in sorted(self.groups, key=lambda g: -g.rank):
            if g.child is None:
                continue
            if urgent is not None and urgent.is_set():
                g.child.signal(signal.SIGINT)  # a second signal to each: instruments safe, out
            grace = STOP_GRACE_S if g.rank >= 1 else 10.0
            g.status = self.launcher.stop(g.child, grace=grace)
            g.report = _report(g.child)
        for child in self.simulators.values():
            self.launcher.stop(child)

    # -- results --------------------------------------------------------------------------------
    def result(self) -> dict[str, Any]:
        """The sim host's summary, each node's exit status, the recordings."""
        out: dict[str, Any] = {}
        nodes: dict[str, Any] = {}
        recordings: list[str] = []
        for g in self.groups:
            reported = g.report.get("nodes", {})
            for node in g.nodes:
                name = node.split(":", 1)[-1]
                r = reported.get(name) or reported.get(f"{name}-{self.site}", {})
                nodes[node] = {
                    "status": r.get("status", g.status),
                    "process": g.name,
                    "exit": g.status,
                    **({"error": r["error"]} if r.get("error") else {}),
                    **({"lost": True} if g.lost else {}),
                    **({"realtime": r["realtime"]} if r.get("realtime") else {}),
                    **({"group": r["group"]} if r.get("group") else {}),
                }
                if name == "simhost":
                    out.update({k: v for k, v in r.items() if k not in ("status", "error")})
                if name == "recorder":
                    recordings += list(r.get("files", []))
        out["nodes"] = nodes
        out["recordings"] = recordings
        return out

    @property
    def clean(self) -> bool:
        return all(g.status == 0 for g in self.groups)


def _fill(text: str, found: dict[str, str]) -> str:
    for key, value in found.items():
        text = text.replace(f"{{{key}}}", value)
    return text


def label(node: str) -> str:
    """How a node names itself in its lines (`station cycler`, `record`, `coordinator`)."""
    if node.startswith("station:"):
        return f"station {node[8:]}"
    return "record" if node == "recorder" else node


def _report(child: Child) -> dict[str, Any]:
    for line in reversed(child.lines):
        if line.startswith("{"):
            with contextlib.suppress(json.JSONDecodeError):
                report = json.loads(line)
                if isinstance(report, dict) and "nodes" in report:
                    return report
    return {}
