"""The sim host's one way to its bindings: a StepLink sends a step's inputs and delivers answers.

Two implementations carry the same messages: `MeshLink` here (inputs on `sim/<b>/in`, outputs
from `sim/<b>/out`), and the in-process link of a composed rig (hilmesh.compose.steplink), which
calls the coordinator in the same process and still publishes every key for the recorder. Either
way the answers arrive as `Answer` tuples on one queue, and the sim host waits for them by
blocking on that queue until the step's deadline: one wait, never a poll, so the threads that
carry the answers (Zenoh's among them, at the same real-time priority) always get the CPU.
"""

from __future__ import annotations

import contextlib
import queue
from collections.abc import Mapping
from typing import Any, NamedTuple, Protocol

import zenoh

from hilmesh.mesh.codec import CodecError, Message, decode, encode
from hilmesh.mesh.keys import InvalidKey, Keys, parse_key
from hilmesh.mesh.node import Declarations


class Answer(NamedTuple):
    """One binding's outputs for step k, as the coordinator sent them."""

    binding: str
    k: int
    signals: dict[str, float]
    source: str


GONE = Answer("", -1, {}, "")
"""Put on the answers' queue when the coordinator disappears: a waiting step gives up at once."""
MALFORMED = Answer("", -2, {}, "")
"""Put when an answer could not be decoded: counted by the sim host, never used."""

Answers = queue.SimpleQueue[Answer]


class StepLink(Protocol):
    """What the sim host needs of the coordinator's side, wherever that runs."""

    via: str  # "over the mesh" / "in process", for the ready line

    def open(self, decls: Declarations, keys: Keys, answers: Answers) -> None:
        """Declare what the link needs; answers go to `answers` from then on."""

    def send(
        self, k: int, t: float, inputs: Mapping[str, dict[str, float]], source: str
    ) -> dict[str, str]:
        """Step k's inputs of every binding, all stations commanded before anything else;
        returns the bindings whose input was refused, with why (their answer will not come)."""
        ...

    def publish(
        self, k: int, t: float, inputs: Mapping[str, dict[str, float]], source: str
    ) -> dict[str, str]:
        """Step k's inputs for the record only: the coordinator is gone, nobody answers."""
        ...


class MeshLink:
    """The coordinator in another process: one put per binding, answers from its subscriber."""

    via = "over the mesh"

    def __init__(self, outputs: Mapping[str, tuple[str, ...]]) -> None:
        self.outputs = dict(outputs)  # binding -> its output signals
        self._pubs: dict[str, Any] = {}
        self._answers: Answers | None = None

    def open(self, decls: Declarations, keys: Keys, answers: Answers) -> None:
        self._answers = answers
        self._pubs = {name: decls.publisher(keys.sim_in(name)) for name in self.outputs}
        decls.subscriber(keys.sim_out_all(), self._on_out)

    def _on_out(self, smp: Any) -> None:
        answers = self._answers
        if answers is None:
            return
        try:
            name = parse_key(smp.key_expr).name
            signals = self.outputs.get(name)
            if signals is None:
                return
            msg = decode(smp.payload.to_bytes(), signals, signals)
        except (InvalidKey, CodecError):
            answers.put(MALFORMED)
            return
        answers.put(Answer(name, msg.k, msg.signals, msg.source))

    def send(
        self, k: int, t: float, inputs: Mapping[str, dict[str, float]], source: str
    ) -> dict[str, str]:
        put_inputs(self._pubs, k, t, inputs, source)
        return {}

    publish = send


def put_inputs(
    pubs: Mapping[str, Any], k: int, t: float, inputs: Mapping[str, dict[str, float]], source: str
) -> None:
    """Step k's inputs on each binding's `sim/<b>/in` publisher (a congested link drops, never
    stops the step)."""
    for name, signals in inputs.items():
        with contextlib.suppress(zenoh.ZError):
            pubs[name].put(encode(Message(k, t, signals, source)))
