"""The coordinator's lean step path: what it puts is what the generic codec makes and reads,
what it refused it still refuses, and its common step makes no Result, Pending or Message.

A CoordinatorNode of the series vehicle's three bindings on line, not activated: its publishers
capture the payloads (unit tests of the step path's logic; the process tests run it on a mesh).
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import pytest

from bench.binding import bound_node, meas_for
from hilmesh.coordinator import binding as binding_module
from hilmesh.coordinator import switches
from hilmesh.coordinator.node import CoordinatorNode
from hilmesh.coordinator.states import State
from hilmesh.mesh import codec
from hilmesh.mesh.codec import Message, decode, encode

DT = 0.01


class Captured:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)


def captured() -> tuple[CoordinatorNode, dict[str, Any], dict[str, tuple[Captured, ...]]]:
    node, inputs = bound_node()
    pubs = {name: (Captured(), Captured(), Captured()) for name in node.bindings}
    for name, (out, model, cmd) in pubs.items():
        node._wire(name, out, model, cmd)
    node.safe_asked = []  # type: ignore[attr-defined]
    node._station_ctl_async = lambda station, req: node.safe_asked.append(station)  # type: ignore[attr-defined,method-assign]
    return node, inputs, pubs


def run(node: CoordinatorNode, inputs: dict[str, Any], ks: range, meas: dict[str, Any]) -> None:
    for k in ks:
        assert node.step(k, k * DT, inputs) == {}
        for name, b in node.bindings.items():
            station = b.config.station or ""
            node._meas(station, encode(Message(k, k * DT, meas[name], station)), None, 0)


def test_what_the_lean_path_puts_decodes_to_the_values_the_binding_computed() -> None:
    node, inputs, pubs = captured()
    meas = meas_for(node, inputs)
    run(node, inputs, range(3), meas)
    for name, b in node.bindings.items():
        out_pub, model_pub, cmd_pub = pubs[name]
        assert len(cmd_pub.payloads) == len(model_pub.payloads) == len(out_pub.payloads) == 3
        gains, out_gains = dict(b._in_gains), dict(b._out_gains)
        for k in range(3):
            cmd = decode(cmd_pub.payloads[k], b.spec.inputs, b.spec.inputs)
            assert (cmd.k, cmd.t, cmd.source) == (k, k * DT, "coordinator")
            want = {n: inputs[name][n] * gains[n] for n in b.spec.inputs}
            assert cmd.signals == pytest.approx(want)
            # byte for byte what the generic encoder makes of the same message
            assert cmd_pub.payloads[k] == encode(Message(k, k * DT, cmd.signals, "coordinator"))
            ref = decode(model_pub.payloads[k])
            assert ref.source == "model" and set(ref.signals) == set(b.spec.outputs)
            assert model_pub.payloads[k] == encode(Message(k, k * DT, ref.signals, "model"))
            out = decode(out_pub.payloads[k])
            assert (out.k, out.t, out.source) == (k, k * DT, "hardware")
            want = {n: meas[name][n] * g for n, g in out_gains.items()}
            want.update({n: ref.signals[n] for n in b._from_model})
            assert out.signals == pytest.approx(want, rel=1e-12)
            # the recorder's and the view's reader: a plain msgpack map of the same fields
            body = msgpack.unpackb(out_pub.payloads[k])
            assert set(body) == {"k", "t", "s", "src"} and body["s"] == out.signals
        assert b.counters.hardware_steps == 3 and b.counters.commands == 3


@pytest.mark.parametrize(
    ("k", "t", "why"),
    [
        (3, 3 * DT, "not after step"),  # steps out of order
        (10**7, 10**7 * DT, "jumps"),  # far-future k
        (5, 0.3, "is not step 5"),  # t != k * dt
        (5, math.nan, "is not step 5"),
    ],
)
def test_the_lean_path_refuses_what_the_binding_refused(k: int, t: float, why: str) -> None:
    node, inputs, pubs = captured()
    run(node, inputs, range(4), meas_for(node, inputs))
    refused = node.step(k, t, inputs)
    assert set(refused) == set(node.bindings) and all(why in r for r in refused.values())
    assert all(len(p[2].payloads) == 4 for p in pubs.values()), "no command went out"


def test_a_non_finite_or_out_of_envelope_input_is_refused_before_the_shadow_steps() -> None:
    node, inputs, pubs = captured()
    run(node, inputs, range(2), meas_for(node, inputs))
    b = node.bindings["battery"]
    before = b.shadow
    name = b.spec.inputs[0]
    for k, bad in ((2, math.nan), (3, math.inf), (4, 1e9)):
        refused = node.step(k, k * DT, {"battery": {**inputs["battery"], name: bad}})
        assert "battery" in refused and b.shadow is before
    assert len(pubs["battery"][2].payloads) == 2 and b.counters.refused == 3


def test_an_input_whose_command_overflows_is_refused_and_never_put() -> None:
    """A finite input, times a finite gain, can still make an infinite command:
    refused with the reason, the shadow not stepped, nothing put to the station."""
    node, inputs, pubs = captured()
    run(node, inputs, range(2), meas_for(node, inputs))
    b = node.bindings["battery"]
    name, _, _, gain, i = b._in_plan[0]
    assert gain != 0.0
    b._in_plan = ((name, -math.inf, math.inf, 1e307, i), *b._in_plan[1:])
    before = b.shadow
    refused = node.step(2, 2 * DT, {"battery": {**inputs["battery"], name: 100.0}})
    assert "battery" in refused and "not finite" in str(refused["battery"]), refused
    assert b.shadow is before and len(pubs["battery"][2].payloads) == 2


@pytest.mark.parametrize("broken", ["nan", "inf", "truncated"])
def test_a_measurement_in_the_learnt_layout_but_broken_still_trips(broken: str) -> None:
    node, inputs, pubs = captured()
    meas = meas_for(node, inputs)
    run(node, inputs, range(2), meas)
    b = node.bindings["battery"]
    station = b.config.station or ""
    layout = node._meas_layouts[station]  # learnt from the first measurement
    node.step(2, 2 * DT, inputs)
    good = encode(Message(2, 2 * DT, meas["battery"], station))
    if broken == "truncated":
        payload = good[:-3]
    else:
        signals = dict.fromkeys(meas["battery"], float(broken))
        payload = msgpack.packb({"k": 2, "t": 2 * DT, "s": signals, "src": station})
        assert len(payload) == len(good), "the same layout, byte for byte, but its values"
    assert layout.unpack(payload) is None
    node._meas(station, payload, None, 0)
    assert b.state is State.FAULT and "garbage measurement" in (b.fault or "")
    assert b.counters.malformed == 1 and node.safe_asked == [station]  # type: ignore[attr-defined]
    out = decode(pubs["battery"][0].payloads[-1])
    assert out.k == 2 and out.source == "model", "the pending step answered by the model"


def test_a_measurement_outside_the_stations_envelope_falls_back_bumplessly() -> None:
    node, inputs, pubs = captured()
    meas = meas_for(node, inputs)
    run(node, inputs, range(3), meas)
    b = node.bindings["battery"]
    station = b.config.station or ""
    node.step(3, 3 * DT, inputs)
    assert b.hardware is not None
    name, (lo, hi) = next((n, w) for n, w in b.hardware.limits.items() if n in b.spec.outputs)
    far = {n: (hi + (hi - lo) if n == name else v) for n, v in meas["battery"].items()}
    node._meas(station, encode(Message(3, 3 * DT, far, station)), None, 0)
    assert b.state is State.FAULT and "outside the envelope" in (b.fault or "")
    assert node.safe_asked == [station]  # type: ignore[attr-defined]
    out = decode(pubs["battery"][0].payloads[-1])
    assert out.k == 3 and out.source == "model"


def test_the_common_step_makes_no_result_pending_or_message(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    node, inputs, pubs = captured()
    meas = meas_for(node, inputs)
    payloads = {
        name: [encode(Message(k, k * DT, meas[name], b.config.station or "")) for k in range(60)]
        for name, b in node.bindings.items()
    }
    made: list[str] = []

    def counting(what: str, real: Any) -> Any:
        def make(*args: Any, **kwargs: Any) -> Any:
            made.append(what)
            return real(*args, **kwargs)

        return make

    def steps(ks: range) -> None:
        for k in ks:
            node.step(k, k * DT, inputs)
            for name, b in node.bindings.items():
                node._meas(b.config.station or "", payloads[name][k], None, 0)

    steps(range(10))  # warm: the layouts learnt, the Pending records made once
    for module, names in (
        (binding_module, ("Result", "Pending", "Output")),
        (switches, ("Result", "Output")),
        (codec, ("Message", "encode", "unpack_step")),
    ):
        for name in names:
            monkeypatch.setattr(module, name, counting(name, getattr(module, name)))
    steps(range(10, 60))
    assert made == []
    assert all(len(p[0].payloads) == 60 for p in pubs.values())


class Sample:
    """What a Zenoh subscriber hands the node: a key and a payload."""

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key
        self.payload = self
        self._bytes = payload

    def to_bytes(self) -> bytes:
        return self._bytes


def test_inputs_from_the_mesh_are_read_by_their_layout_and_still_checked() -> None:
    node, inputs, pubs = captured()
    b = node.bindings["battery"]
    key = str(node.keys.sim_in("battery"))
    for k in range(3):
        node._on_input(Sample(key, encode(Message(k, k * DT, inputs["battery"], "simhost"))))
    assert "battery" in node._in_layouts and len(pubs["battery"][2].payloads) == 3
    nan = msgpack.packb(
        {"k": 3, "t": 3 * DT, "s": dict.fromkeys(inputs["battery"], math.nan), "src": "simhost"}
    )
    node._on_input(Sample(key, nan))
    assert b.counters.malformed == 1 and len(pubs["battery"][2].payloads) == 3
    node._on_input(Sample(key, encode(Message(2, 2 * DT, inputs["battery"], "simhost"))))
    assert b.counters.refused == 1, "a step again: refused by the binding"
    node._on_input(Sample(key, encode(Message(3, 3 * DT, inputs["battery"], "simhost"))))
    cmd = decode(pubs["battery"][2].payloads[-1])
    assert cmd.k == 3 and b.counters.commands == 4
