"""A measurement taken by places (`Binding.take_read`, the layout learnt) does what the same
measurement taken as a map does (`take_measurement`): the same answer, counters, shadow, faults
and clamps, step by step; the step path's staleness look and trace marks still happen.

Unit tests of the step path's logic on the series vehicle's three bindings, on line, not
activated (the process tests run it on a mesh).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from bench.binding import bound_node, meas_for
from hilmesh.coordinator import steppath
from hilmesh.coordinator.binding import Binding, Did
from hilmesh.coordinator.states import State
from hilmesh.mesh.codec import Layout, Message, encode
from hilmesh.realtime import steptrace

DT = 0.01
STEPS = 450  # past the transfer to the hardware (8 T_b, 4 s): by map, then by places
Meas = Callable[[Binding, int, dict[str, float]], dict[str, float]]


def plain(b: Binding, k: int, meas: dict[str, float]) -> dict[str, float]:
    return meas


def with_inputs(b: Binding, k: int, meas: dict[str, float]) -> dict[str, float]:
    """The measured inputs too, 2 % off the command: the shadow counts what the unit got."""
    return {**meas, **{n: 1.02 * v for n, v in zip(b.spec.inputs, b.cmd_values, strict=True)}}


def beyond_station(b: Binding, k: int, meas: dict[str, float]) -> dict[str, float]:
    assert b.hardware is not None
    name, (lo, hi) = next((n, w) for n, w in b.hardware.limits.items() if n in meas)
    return {**meas, name: hi + (hi - lo)} if k == STEPS - 10 else meas


def twin_steps(measured: Meas, narrow: bool = False) -> tuple[int, int]:
    """Two nodes step alike; one's bindings take each measurement by places, the other's as a
    map. Every step, both must be in the same state. Returns (steps by places, by map)."""
    by_places, inputs = bound_node()
    by_map, _ = bound_node()
    meas0 = meas_for(by_places, inputs)
    mapped = 0
    for name, a in by_places.bindings.items():
        b = by_map.bindings[name]
        if narrow:  # the prototype's window narrower than the hardware answers: clamped
            windows = {n: (-1e-3, 1e-3) for n in a.spec.outputs}
            a._output_windows, b._output_windows = windows, windows  # type: ignore[assignment]
        layout: Layout | None = None
        real = a.take_measurement

        def counted(k: int, meas: Any, real: Any = real) -> int:
            nonlocal mapped
            mapped += 1
            return int(real(k, meas))

        a.take_measurement = counted  # type: ignore[method-assign]
        for k in range(STEPS):
            t = k * DT
            assert a.take_input(k, t, inputs[name], 0.0) == b.take_input(k, t, inputs[name], 0.0)
            meas = measured(a, k, meas0[name])
            if layout is None:
                layout = Layout(tuple(meas), "station")
                a.read_as(layout.names)
            got = layout.unpack(layout.pack_map(k, t, meas))
            assert got is not None
            did = a.take_read(got)
            assert did == b.take_measurement(k, meas), (name, k)
            assert (a.state, a.fault, a.shadow) == (b.state, b.fault, b.shadow), (name, k)
            assert vars(a.counters) == vars(b.counters), (name, k)
            if did == Did.HARDWARE:
                assert (a.out_k, a.out_t, a.out) == (b.out_k, b.out_t, b.out), (name, k)
                assert (a.last_out, a.last_ref) == (b.last_out, b.last_ref)
            elif did == Did.SLOW:
                assert a.result == b.result, (name, k)
    return STEPS * len(by_places.bindings) - mapped, mapped


def test_a_measurement_by_places_answers_as_by_map_and_most_go_by_places() -> None:
    places, mapped = twin_steps(plain)
    assert places > 100 and mapped > 0, "the join and the transfer by map, the rest by places"


def test_measured_inputs_correct_the_shadow_alike() -> None:
    places, _ = twin_steps(with_inputs)
    assert places > 0


def test_a_measurement_outside_the_stations_window_trips_alike() -> None:
    twin_steps(beyond_station)


def test_an_output_outside_the_prototypes_window_is_clamped_alike() -> None:
    twin_steps(plain, narrow=True)


def test_a_layout_without_a_measured_output_goes_by_map() -> None:
    node, _ = bound_node()
    b = node.bindings["motor"]
    b.read_as(("I",))  # the motor's torque is not in it
    assert b._read_plan is None
    b.read_as(("T", "I"))
    assert b._read_plan is not None and [row[1] for row in b._read_plan] == [3, 2]


def test_an_overdue_step_is_still_found_by_the_step_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The staleness look waits until a pending step may be overdue, and no longer."""
    node, inputs = bound_node()
    node._station_ctl_async = lambda station, req: None  # type: ignore[method-assign]
    meas = meas_for(node, inputs)
    for k in range(4):  # past the warm-up's longer limit
        node.step(k, k * DT, inputs)
        for b in node.bindings.values():
            station = b.config.station or ""
            node._meas(station, encode(Message(k, k * DT, meas[b.name], station)), None, 0)
    node.step(4, 4 * DT, inputs)  # never answered
    sent = node.bindings["battery"].pending[4].sent
    limit = min(node._timeouts.values())
    clock = [sent + 0.5 * limit]
    monkeypatch.setattr(steppath.time, "monotonic", lambda: clock[0])
    node.step(5, 5 * DT, inputs)
    assert all(b.state is State.ONLINE for b in node.bindings.values())
    clock[0] = sent + limit + 1e-3
    node.step(6, 6 * DT, inputs)
    faults = {name: b.fault or "" for name, b in node.bindings.items()}
    assert all("stale" in why for why in faults.values()), faults


def test_every_point_of_every_step_is_marked_when_tracing(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    trace = steptrace.StepTrace(tmp_path)
    monkeypatch.setattr(steptrace, "TRACE", trace)
    node, inputs = bound_node()
    meas = meas_for(node, inputs)
    for k in range(80):
        node.step(k, k * DT, inputs)
        for b in node.bindings.values():
            station = b.config.station or ""
            node._meas(station, encode(Message(k, k * DT, meas[b.name], station)), None, 7)
    names = trace._names
    marked = {(k, names[p]) for k, p in zip(trace._k, trace._point, strict=True)}
    for name in node.bindings:
        for point in ("cmd", "meas", "out"):
            assert all((k, f"coordinator.{name}.{point}") in marked for k in range(80)), point
    arrived = [ns for p, ns in zip(trace._point, trace._ns, strict=True) if "meas" in names[p]]
    assert set(arrived) == {7}, "a measurement is marked when it arrived"
