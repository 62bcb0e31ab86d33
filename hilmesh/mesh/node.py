"""Node: the one lifecycle every actor of a rig shares (station, coordinator, sim host, recorder).

    configure (constructor: from the rig, no I/O)
      -> activate(session, peers)   declarations through one holder, instruments opened
      -> run(stop)                  until the stop event (or the node's own end, e.g. a run done)
      -> deactivate()               instruments safe, pending steps answered
      -> close()                    every declaration undeclared in reverse order

like a ROS 2 managed node. Where nodes run is the rig's business (`[processes]`): a `Process`
(hilmesh.compose.process) activates several nodes on one shared session and hands each the others as
`peers`, so that a sim host can call its coordinator directly instead of publishing to it.
"""

from __future__ import annotations

import abc
import contextlib
import enum
import threading
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import zenoh

from hilmesh.errors import HilmeshError


class NodeError(HilmeshError):
    """A node could not be activated or failed while running; the message names the node."""


class Lifecycle(enum.Enum):
    """Where a node is in its lifecycle."""

    CONFIGURED = "configured"
    ACTIVE = "active"
    INACTIVE = "inactive"
    CLOSED = "closed"


_ALLOWED: Mapping[Lifecycle, frozenset[Lifecycle]] = {
    Lifecycle.CONFIGURED: frozenset({Lifecycle.ACTIVE, Lifecycle.CLOSED}),
    Lifecycle.ACTIVE: frozenset({Lifecycle.INACTIVE}),
    Lifecycle.INACTIVE: frozenset({Lifecycle.CLOSED}),
    Lifecycle.CLOSED: frozenset(),
}
"""The lifecycle's transitions; anything else is a programming error, raised at once."""


class Declarations:
    """Every Zenoh entity a node declares, undeclared in reverse order by `close()`.

    The liveliness token goes through here too, so a node that closes (or crashes inside a
    shared process) disappears from the mesh exactly as a killed process would.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._entities: list[Any] = []
        self._lock = threading.Lock()

    def add(self, entity: Any) -> Any:
        with self._lock:
            self._entities.append(entity)
        return entity

    def publisher(self, key: str, **options: Any) -> Any:
        return self.add(self.session.declare_publisher(key, **options))

    def subscriber(self, key: str, handler: Any = None, **options: Any) -> Any:
        return self.add(self.session.declare_subscriber(key, handler, **options))

    def queryable(self, key: str, handler: Any, **options: Any) -> Any:
        return self.add(self.session.declare_queryable(key, handler, **options))

    def token(self, key: str) -> Any:
        return self.add(self.session.liveliness().declare_token(key))

    def liveliness_subscriber(self, key: str, handler: Any, history: bool = False) -> Any:
        return self.add(self.session.liveliness().declare_subscriber(key, handler, history=history))

    def drop(self, entity: Any) -> None:
        """Undeclare one entity now (e.g. a token whose time is over); `close` skips it."""
        with self._lock:
            if entity not in self._entities:
                return
            self._entities.remove(entity)
        entity.undeclare()

    def close(self) -> list[str]:
        """Undeclare everything, newest first; returns what failed (it never raises)."""
        with self._lock:
            entities, self._entities = self._entities, []
        errors = []
        for entity in reversed(entities):
            try:
                entity.undeclare()
            except Exception as exc:  # an exit path: undeclare the rest regardless
                errors.append(f"{type(entity).__name__}.undeclare(): {exc}")
        return errors

    def __len__(self) -> int:
        return len(self._entities)


class Node(abc.ABC):
    """One actor of a rig with the common lifecycle.

    Subclasses implement `on_activate`, `run` and, where they hold hardware or pending work,
    `on_deactivate`; the base class keeps the transitions honest and the declarations in one
    holder. `ends_run` marks the node whose end is the end of the run (the sim host): when its
    `run` returns, the process stops its neighbours. `paces_steps` marks the node whose `run`
    is on the step path (the sim host's pacer): under real time only that thread keeps the
    rig's priority; every other node's `run` (a station's idle loop, the coordinator's
    watchdog, the recorder, the view) goes back to normal priority, since their step work runs
    in Zenoh's callbacks, which keep it.
    """

    kind: str = "node"
    ends_run: bool = False
    paces_steps: bool = False

    def __init__(self, name: str) -> None:
        self.name = name
        self.lifecycle = Lifecycle.CONFIGURED
        self.decl: Declarations | None = None
        self.peers: Mapping[str, Node] = {}
        self.exit_status = 0
        self.error: str | None = None
        self.log: Callable[[str], None] = _stdout

    # -- transitions ----------------------------------------------------------------------------
    def _to(self, new: Lifecycle) -> None:
        if new not in _ALLOWED[self.lifecycle]:
            raise NodeError(
                f"node {self.name}: cannot go from {self.lifecycle.value} to {new.value}"
            )
        self.lifecycle = new

    def activate(self, session: zenoh.Session, peers: Mapping[str, Node] | None = None) -> None:
        """Declare on `session`; `peers` are the other nodes of this process, by name."""
        self._to(Lifecycle.ACTIVE)
        self.decl = Declarations(session)
        self.peers = dict(peers or {})
        self.on_activate(session)

    def deactivate(self) -> None:
        """Stop taking work: instruments safe, pending steps answered. Idempotent."""
        if self.lifecycle is not Lifecycle.ACTIVE:
            return
        self._to(Lifecycle.INACTIVE)
        self.on_deactivate()

    def close(self) -> list[str]:
        """Undeclare everything in reverse order; returns what failed. Idempotent."""
        if self.lifecycle is Lifecycle.CLOSED:
            return []
        if self.lifecycle is Lifecycle.ACTIVE:
            self.deactivate()
        errors: list[str] = []
        try:
            errors += self.on_close()
        finally:
            if self.decl is not None:
                errors += self.decl.close()
            self.lifecycle = Lifecycle.CLOSED
        return errors

    @contextlib.contextmanager
    def active(
        self, session: zenoh.Session, peers: Mapping[str, Node] | None = None
    ) -> Iterator[Node]:
        """`with node.active(session): node.run(stop)`; deactivated and closed on every path."""
        try:
            self.activate(session, peers)
            yield self
        finally:
            self.close()

    # -- what a node does -----------------------------------------------------------------------
    @abc.abstractmethod
    def on_activate(self, session: zenoh.Session) -> None:
        """Declare keys (through `self.decl`), open instruments, attach to peers."""

    @abc.abstractmethod
    def run(self, stop: threading.Event) -> None:
        """Work until `stop` is set (or, for a node that `ends_run`, until its run is over)."""

    def on_deactivate(self) -> None:  # noqa: B027 - optional hook
        """Instruments safe, pending work answered; declarations are still in place."""

    def on_close(self) -> list[str]:
        """Release what is not a declaration (files, drivers); returns what failed."""
        return []

    def summary(self) -> dict[str, Any]:
        """What the node reports at the end (JSON-able)."""
        return {}

    def ready_line(self) -> str:
        """The line printed once the node is active (launchers wait for `ready`)."""
        return f"hilmesh {self.name}: ready"

    @property
    def decls(self) -> Declarations:
        if self.decl is None:
            raise NodeError(f"node {self.name} is not active")
        return self.decl


def _stdout(line: str) -> None:
    print(line, flush=True)
