"""The in-process StepLink: a sim host and its coordinator in one process.

The sim host's step is a call into the coordinator (`CoordinatorNode.step`), and its answers come
back through the coordinator's output listener onto the sim host's queue, from whichever thread
produced them (the Zenoh callback of a station's measurement, or the sim host's own thread for an
answer from the model). The inputs are still published on `sim/<b>/in`, after the commands are out,
so a recording is the same as a distributed rig's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from hilmesh.coordinator.node import CoordinatorNode
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.node import Declarations
from hilmesh.simhost.link import Answer, Answers, put_inputs


class LocalLink:
    """The coordinator of this process, called directly."""

    via = "in process"

    def __init__(self, coordinator: CoordinatorNode) -> None:
        self.coordinator = coordinator
        self._answers: Answers | None = None
        self._pubs: dict[str, Any] = {}
        coordinator.listen(self._on_output)

    def open(self, decls: Declarations, keys: Keys, answers: Answers) -> None:
        self._answers = answers
        names = self.coordinator.bindings
        self._pubs = {name: decls.publisher(keys.sim_in(name)) for name in names}

    def _on_output(
        self, binding: str, k: int, t: float, signals: dict[str, float], source: str
    ) -> None:
        answers = self._answers
        if answers is not None:
            answers.put(Answer(binding, k, signals, source))

    def send(
        self, k: int, t: float, inputs: Mapping[str, dict[str, float]], source: str
    ) -> dict[str, str]:
        refused = self.coordinator.step(k, t, inputs)
        self.publish(k, t, inputs, source)  # for the recorder, while the stations work
        return refused

    def publish(
        self, k: int, t: float, inputs: Mapping[str, dict[str, float]], source: str
    ) -> dict[str, str]:
        put_inputs(self._pubs, k, t, inputs, source)
        return {}


def wire(nodes: Sequence[Any]) -> None:
    """Give a sim host the in-process link to a coordinator of the same process, if there is one
    (before activation: the coordinator then takes the inputs from the link, not the mesh)."""
    hosts = [n for n in nodes if n.kind == "simhost"]
    coordinators = [n for n in nodes if isinstance(n, CoordinatorNode)]
    if hosts and coordinators:
        hosts[0].use_link(LocalLink(coordinators[0]))
