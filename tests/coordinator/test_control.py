"""The coordinator's control verbs as a closed set: each word has its function, a request names
the verb and the switch target by their words (the wire stays the same), and a word outside
the set is one line naming the allowed ones. A CoordinatorNode built from a rig, no mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hilmesh.coordinator import control
from hilmesh.coordinator.control import Verb, answer
from hilmesh.coordinator.node import CoordinatorNode
from hilmesh.mesh.codec import encode_obj
from hilmesh.mesh.vocab import Source
from hilmesh.rig import check, load_rig
from tests.coordinator.rigs import battery_rig


@pytest.fixture
def node(tmp_path: Path) -> CoordinatorNode:
    rig = load_rig(battery_rig(tmp_path, "tcp/127.0.0.1:7447"))
    check(rig)
    return CoordinatorNode(rig)


def _ask(node: CoordinatorNode, **req: Any) -> dict[str, Any]:
    return answer(node, encode_obj(req))


def test_every_verb_has_its_function_and_equals_its_word() -> None:
    assert set(control._VERBS) == set(Verb)
    assert control.VERBS == tuple(v.value for v in Verb)
    assert Verb.SWITCH == "switch" and Verb("get") is Verb.GET
    assert control.SWITCH_TO == ("hardware", "model") == (Source.HARDWARE, Source.MODEL)


def test_a_verb_outside_the_set_names_the_allowed_ones(node: CoordinatorNode) -> None:
    reply = _ask(node, op="swtich", binding="battery")
    assert reply["ok"] is False
    assert reply["error"] == f"unknown op 'swtich' (ops: {', '.join(v.value for v in Verb)})"
    assert _ask(node, op=7)["error"].startswith("unknown op 7 (ops: status, switch, ")


def test_the_words_on_the_wire_reach_their_verbs(node: CoordinatorNode) -> None:
    reply = _ask(node, op="status", binding="battery")
    assert reply["ok"] is True and reply["binding"] == "battery"
    bad = _ask(node, op="switch", binding="battery", to="hardwar")
    assert bad == {"ok": False, "error": "switch needs to = 'hardware' or 'model'"}
    mark = _ask(node, op="mark", text="here")
    assert mark == {"ok": True, "marker": "here", "k": -1}  # before the first step
