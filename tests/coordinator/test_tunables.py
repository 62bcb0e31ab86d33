"""Live tunables on a CoordinatorNode built from a rig (no mesh): declared at load, units and
bounds checked, each change put in force and queued as an event with its old and new value."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hilmesh.coordinator.control import answer
from hilmesh.coordinator.node import CoordinatorNode
from hilmesh.errors import ConfigError
from hilmesh.mesh.codec import decode_obj, encode_obj
from hilmesh.rig import check, load_rig
from tests.coordinator.rigs import battery_rig


def _rig(tmp_path: Path, tunable: str) -> Path:
    path = battery_rig(tmp_path, "tcp/127.0.0.1:7447")
    path.write_text(path.read_text() + f"tunable = {tunable}\n")
    return path


@pytest.fixture
def node(tmp_path: Path) -> CoordinatorNode:
    rig = load_rig(_rig(tmp_path, '["limits.I", "T_b", "method", "compensate", "model.R_int"]'))
    check(rig)
    return CoordinatorNode(rig)


def _ask(node: CoordinatorNode, **req: Any) -> dict[str, Any]:
    return answer(node, encode_obj(req))


def _events(node: CoordinatorNode) -> list[dict[str, Any]]:
    """The events queued so far: the stream (never started with no mesh) put into a list."""
    out: list[dict[str, Any]] = []
    node.events.start(lambda payload: out.append(decode_obj(payload)))
    assert node.events.close()
    return out


def test_set_puts_the_value_in_force_and_queues_an_event(node: CoordinatorNode) -> None:
    b = node.bindings["battery"]
    reply = _ask(node, op="set", name="battery.T_b", value="250 ms")
    assert reply == {"ok": True, "name": "battery.T_b", "old": 0.5, "new": 0.25, "unit": "s"}
    assert b.config.T_b == 0.25
    assert _ask(node, op="set", name="battery.method", value="crossfade")["ok"]
    assert b.config.transfer_method == "crossfade"
    assert _ask(node, op="set", name="battery.compensate", value="on")["new"] is True
    r_int = b.model.rating.values["R_int"]
    assert _ask(node, op="set", name="battery.model.R_int", value=f"{r_int * 2e3} mohm")["ok"]
    assert b.model.rating.values["R_int"] == pytest.approx(2 * r_int)
    assert b.prototype.values["R_int"] == r_int  # the scaling law's rating is left as it was
    ev = _events(node)
    assert [e["kind"] for e in ev] == ["tuned"] * 4
    assert ev[0]["name"] == "battery.T_b" and (ev[0]["old"], ev[0]["new"]) == (0.5, 0.25)


def test_a_limit_moves_inward_and_back_but_never_past_the_rig(node: CoordinatorNode) -> None:
    b = node.bindings["battery"]
    assert _ask(node, op="set", name="battery.limits.I", value="[-50 A, 80 A]")["ok"]
    assert b.refuse_input(0, 0.0, {"I": 100.0}) == (
        "input I = 100 outside the prototype's [-50, 80]"
    )
    assert _ask(node, op="set", name="battery.limits.I", value="-200 A .. 400 A")["ok"]
    reply = _ask(node, op="set", name="battery.limits.I", value="[-200 A, 401 A]")
    assert reply["ok"] is False
    assert (
        "wider than the rig's window [-200, 400] A; a limit may only move inward" in reply["error"]
    )
    assert b.refuse_input(0, 0.0, {"I": 100.0}) is None


@pytest.mark.parametrize(
    ("name", "value", "said"),
    [
        ("battery.T_b", "3 V", "'3 V' has dimension"),
        ("battery.T_b", "-1 s", "must not be negative"),
        ("battery.method", "slow", "must be offset or crossfade"),
        ("battery.limits.I", "80 A", 'a window is "[LO, HI]"'),
        ("battery.limits.I", "[80 A, -50 A]", "low 80 must be below high -50"),
        ("battery.model.R_int", "0 ohm", "must be positive"),
        (
            "battery.staleness",
            "1 s",
            "'battery.staleness' is not tunable (tunables: battery.limits.I",
        ),
        ("T_b", "1 s", "name a tunable as BINDING.NAME"),
    ],
)
def test_a_bad_change_is_one_line_and_changes_nothing(
    node: CoordinatorNode, name: str, value: str, said: str
) -> None:
    before = _ask(node, op="get")["tunables"]
    reply = _ask(node, op="set", name=name, value=value)
    assert reply["ok"] is False and said in reply["error"] and "\n" not in reply["error"]
    assert _ask(node, op="get")["tunables"] == before and not _events(node)


def test_get_one_or_all(node: CoordinatorNode) -> None:
    assert _ask(node, op="get", name="battery.T_b")["tunables"] == {
        "battery.T_b": {"value": 0.5, "unit": "s"}
    }
    assert list(_ask(node, op="get")["tunables"]) == [
        "battery.limits.I",
        "battery.T_b",
        "battery.method",
        "battery.compensate",
        "battery.model.R_int",
    ]


@pytest.mark.parametrize(
    ("tunable", "said"),
    [
        ('["limits.V"]', "unknown tunable 'limits.V' (tunables: limits.I, T_b, method"),
        ('["model.V_OC"]', "unknown tunable 'model.V_OC'"),  # a curve, not a scalar
        ('"T_b"', "must be a list of tunable names"),
    ],
)
def test_the_rig_loader_checks_the_declared_tunables(
    tmp_path: Path, tunable: str, said: str
) -> None:
    with pytest.raises(ConfigError) as err:
        check(load_rig(_rig(tmp_path, tunable)))
    assert said in str(err.value) and "bindings.battery.tunable" in str(err.value)
