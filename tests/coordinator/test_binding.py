"""Binding logic on the real battery model and ScalingLaw (no mesh): the data path's arithmetic."""

from __future__ import annotations

import math

import pytest

from hilmesh.components import registry
from hilmesh.coordinator.binding import Binding, Hardware, Result
from hilmesh.coordinator.states import State
from hilmesh.rig import BindingConfig
from hilmesh.similitude.law import ScalingLaw

PROTO = "deka-6tagm-pack30"


def make(
    hardware: str = "odyssey-pc680",
    t_b: float = 0.5,
    method: str = "offset",
    limits: dict[str, tuple[float, float]] | None = None,
) -> Binding:
    spec = registry.spec("battery")
    proto = registry.rating(PROTO)
    cfg = BindingConfig(
        name="battery",
        component="battery",
        prototype=PROTO,
        station="cycler",
        initial={"SOC": 0.5},
        transfer_method=method,
        T_b=t_b,
    )  # type: ignore[arg-type]
    b = Binding(cfg, spec, proto, registry.model(proto), 0.01)
    hw = registry.rating(hardware)
    lim = limits if limits is not None else {"I": (-100.0, 200.0), "V": (7.2, 14.7)}
    b.attach(Hardware("cycler", hw, lim), ScalingLaw(spec, proto, hw))
    return b


def out(r: Result) -> dict[str, float] | None:
    """The one output a result carries (None if it carries none)."""
    assert len(r.outputs) <= 1, r.outputs
    return r.outputs[0].signals if r.outputs else None


def test_model_only_answers_at_once() -> None:
    b = make()
    r = b.on_input(0, 0.0, {"I": 10.0}, now=0.0)
    assert r.command is None
    assert out(r) == r.model_out
    assert 370.0 < out(r)["V"] < 376.0  # type: ignore[index]


def test_hardware_path_scales_and_rescales() -> None:
    b = make(t_b=0.0)
    b.switch("hardware", 0.0)
    r = b.on_input(0, 0.0, {"I": 10.0}, now=0.0)
    assert r.command == {"I": pytest.approx(10.0 * 0.00145 / 0.00404)}
    got = b.on_measurement(0, {"V": 12.4, "I": r.command["I"]})
    (o,) = got.outputs
    assert o.k == 0 and o.signals["V"] == pytest.approx(12.4 * 30.0) and o.source == "hardware"


def test_command_clamped_to_station_limits() -> None:
    b = make(limits={"I": (-5.0, 5.0)})
    b.switch("hardware", 0.0)
    r = b.on_input(0, 0.0, {"I": 1000.0}, now=0.0)
    assert r.command == {"I": 5.0}
    assert b.counters.clamped == 1


def test_measurement_outside_envelope_trips_and_answers_from_model() -> None:
    b = make()
    b.switch("hardware", 0.0)
    r = b.on_input(0, 0.0, {"I": 1.0}, now=0.0)
    got = b.on_measurement(0, {"V": 16.0})
    assert b.fault is not None and "envelope" in b.fault and got.fault == b.fault
    assert b.source == "model" and b.state is State.FAULT
    assert out(got) == {"V": pytest.approx(r.model_out["V"])}  # type: ignore[index]


def test_nan_measurement_trips() -> None:
    b = make()
    b.switch("hardware", 0.0)
    b.on_input(0, 0.0, {"I": 1.0}, now=0.0)
    b.on_measurement(0, {"V": math.nan})
    assert b.fault is not None


def test_fault_latches_until_reset() -> None:
    b = make()
    b.switch("hardware", 0.0)
    assert b.trip("test", 0.0).fault == "test"
    assert b.trip("again", 0.0).fault is None
    with pytest.raises(ValueError):
        b.switch("hardware", 0.0)
    with pytest.raises(ValueError):
        b.begin_online()
    assert b.reset()
    assert b.state is State.STANDBY and b.source == "model"
    b.switch("hardware", 0.0)
    assert b.on_hardware


def test_reset_of_a_healthy_binding_changes_nothing() -> None:
    b = make()
    b.switch("hardware", 0.0)
    assert not b.reset()
    assert b.state is State.ONLINE and b.source == "hardware"


def test_stale_steps_expire_and_flush_from_model() -> None:
    b = make()
    b.switch("hardware", 0.0)
    for k in range(3):
        b.on_input(k, k * 0.01, {"I": 5.0}, now=float(k) * 0.001)
    assert [p.k for p in b.expired(now=1.0, timeout=0.05)] == [0, 1, 2]
    r = b.trip("stale", 0.02)
    assert [o.k for o in r.outputs] == [0, 1, 2]
    assert all(o.source == "model" for o in r.outputs)
    assert not b.pending


def test_transfer_absorbs_the_offset() -> None:
    """Hardware 5 % above the model under a varying current: switching to the model with offset
    decay moves the output no more than 1.5x the largest step change of the second before; a hard
    switch (T_b = 0) jumps by the whole offset."""

    def run(t_b: float) -> tuple[float, float]:
        b = make(t_b=t_b)
        b.switch("hardware", 0.0)
        outs = []
        for k in range(400):
            current = 50.0 * math.sin(2 * math.pi * 0.2 * k * 0.01)
            r = b.on_input(k, k * 0.01, {"I": current}, now=0.0)
            if k < 300:
                got = out(b.on_measurement(k, {"V": r.model_out["V"] * 1.05 / 30.0}))  # type: ignore[index]
                assert got is not None
                outs.append(got["V"])
            else:
                got = out(r)
                assert got is not None
                outs.append(got["V"])
            if k == 299:
                b.switch("model", k * 0.01)
        changes = [abs(a - c) for a, c in zip(outs[1:], outs[:-1], strict=True)]
        before = max(changes[199:299])
        at = max(changes[299:310])
        return at, before

    at, before = run(2.0)
    assert at <= 1.5 * before, (at, before)
    hard_at, hard_before = run(0.0)
    assert hard_at > 10 * hard_before, (hard_at, hard_before)


def test_online_sequence_preconditions_aligns_and_joins_without_a_jump() -> None:
    """On line: one step at rest (answered by the model when the rest measurement is in), the
    shadow aligned to the rest voltage, then hardware joined with the offset taken at the first
    step where both sources exist."""
    b = make(t_b=1.0)
    b.shadow = b.model.initial(SOC=0.8)  # the shadow believes 0.8; the hardware rests at 0.5
    rest_hw = b.model.step(b.model.initial(SOC=0.5), {"I": 0.0}, 0.0)[1]["V"] / 30.0
    b.begin_online()
    assert b.state is State.STANDBY and b.want_online
    r = b.on_input(0, 0.0, {"I": 10.0}, now=0.0)
    assert r.command == {"I": 0.0} and not r.outputs
    assert b.state is State.PRECONDITIONING
    got = b.on_measurement(0, {"V": rest_hw, "I": 0.0})
    assert got.online and got.outputs[0].source == "model"
    answered = got.outputs[0].signals["V"]
    assert b.source == "hardware" and b.state is State.ONLINE
    assert b.model.observe(b.shadow)["SOC"] == pytest.approx(0.5, abs=1e-9)
    r = b.on_input(1, 0.01, {"I": 10.0}, now=0.0)
    hw_v = 1.02 * r.model_out["V"]  # type: ignore[index]
    got = b.on_measurement(1, {"V": hw_v / 30.0, "I": r.command["I"]})  # type: ignore[index]
    # Continues from the last output by the model's own change over the step (the current is
    # held, so a few mV of polarisation), not by the re-alignment's jump of the shadow.
    assert out(got) == {"V": pytest.approx(answered, abs=0.01)}, "continues from the last output"
    for k in range(2, 1200):
        r = b.on_input(k, k * 0.01, {"I": 10.0}, now=0.0)
        v = 1.02 * r.model_out["V"]  # type: ignore[index]
        got = b.on_measurement(k, {"V": v / 30.0, "I": r.command["I"]})  # type: ignore[index]
    assert out(got) == {"V": pytest.approx(v, rel=1e-4)}, "ends on hardware"


def test_online_without_rest_answer_falls_back() -> None:
    b = make()
    b.begin_online()
    b.on_input(0, 0.0, {"I": 1.0}, now=0.0)
    assert [p.k for p in b.expired(now=1.0, timeout=0.05)] == [0]
    r = b.trip("stale", 0.0)
    assert [o.k for o in r.outputs] == [0]
    assert b.source == "model" and b.state is State.FAULT


def test_compensation_answers_every_step_at_once_and_learns_the_residual_by_step() -> None:
    spec = registry.spec("battery")
    proto = registry.rating(PROTO)
    cfg = BindingConfig(
        name="battery",
        component="battery",
        prototype=PROTO,
        station="cycler",
        initial={"SOC": 0.5},
        T_b=0.0,
        compensate=True,
    )
    b = Binding(cfg, spec, proto, registry.model(proto), 0.01)
    hw = registry.rating("deka-6tagm")
    b.attach(Hardware("cycler", hw, {}), ScalingLaw(spec, proto, hw))
    b.switch("hardware", 0.0)
    first = b.on_input(0, 0.0, {"I": 10.0}, now=0.0)
    assert first.outputs[0].source == "predicted", "answered now, not a round trip later"
    assert out(first) == first.model_out, "nothing learned yet: the shadow's own output"
    second = b.on_input(1, 0.01, {"I": 20.0}, now=0.0)
    # The measurement of step 0 arrives after step 1 went out (one step in flight).
    assert not b.on_measurement(0, {"V": (first.model_out["V"] + 3.0) / 30.0}).outputs  # type: ignore[index]
    assert not b.on_measurement(1, {"V": (second.model_out["V"] + 2.0) / 30.0}).outputs  # type: ignore[index]
    assert b.predictor is not None and b.predictor.delay == 0
    # The residual fell by 1 V for 10 A more: at 20 A it is 2 V, at 10 A 3 V again.
    r = b.on_input(2, 0.02, {"I": 20.0}, now=0.0)
    assert out(r) == {"V": pytest.approx(r.model_out["V"] + 2.0, abs=0.05)}  # type: ignore[index]
    r = b.on_input(3, 0.03, {"I": 10.0}, now=0.0)
    assert out(r) == {"V": pytest.approx(r.model_out["V"] + 3.0, abs=0.05)}  # type: ignore[index]
    assert b.counters.hardware_steps == 4 and b.counters.measurements == 2


# -- hostile input ------------------------------------------------------------------------------
def guarded(**kw: object) -> Binding:
    """A binding with the prototype's input window, as the coordinator builds it."""
    b = make()
    b._input_windows = (("I", -200.0, 400.0),)
    return b


@pytest.mark.parametrize(
    ("k", "t", "inputs", "why"),
    [
        (1, 0.01, {"I": 1e308}, "outside the prototype"),
        (1, 0.01, {"I": math.inf}, "not finite"),
        (1, 0.01, {"I": math.nan}, "not finite"),
        (1, 0.01, {}, "no input I"),
        (0, 0.0, {"I": 1.0}, "not after"),
        (10**6, 10**4, {"I": 1.0}, "jumps"),
        (2**64 - 1, 0.0, {"I": 1.0}, "not an integer in"),
        (1, 1e9, {"I": 1.0}, "is not step 1"),
        (-1, -0.01, {"I": 1.0}, "not an integer in"),
    ],
)
def test_hostile_inputs_are_refused_and_never_step_the_shadow(
    k: int, t: float, inputs: dict[str, float], why: str
) -> None:
    b = guarded()
    b.switch("hardware", 0.0)
    first = b.on_input(0, 0.0, {"I": 1.0}, now=0.0)
    b.on_measurement(0, {"V": first.model_out["V"] / 30.0})  # type: ignore[index]
    shadow, commands = b.shadow, b.counters.commands
    r = b.on_input(k, t, inputs, now=0.0)
    assert r.refused is not None and why in r.refused, r.refused
    assert r.command is None and not r.outputs and r.model_out is None
    assert b.shadow is shadow and b.counters.commands == commands
    assert b.counters.refused == 1 and b.state is State.ONLINE


def test_a_diverged_shadow_is_a_fault_and_is_rolled_back() -> None:
    b = make()
    b._output_windows = {"V": (100.0, 600.0)}
    b.switch("hardware", 0.0)
    good = b.shadow
    r = b.on_input(0, 0.0, {"I": 1e7}, now=0.0)  # no input window here: the shadow runs away
    assert r.refused is not None and "diverged" in r.refused
    assert b.state is State.FAULT and b.fault is not None and "diverged" in b.fault
    assert b.shadow is good
    r = b.on_input(1, 0.01, {"I": 1.0}, now=0.0)
    assert r.outputs and math.isfinite(r.outputs[0].signals["V"])


def test_a_new_run_may_start_at_any_step() -> None:
    b = make()
    for k in range(5):
        assert b.on_input(k, k * 0.01, {"I": 1.0}, now=0.0).refused is None
    assert b.on_input(0, 0.0, {"I": 1.0}, now=0.0).refused is not None
    b.new_run()
    assert b.on_input(0, 0.0, {"I": 1.0}, now=0.0).refused is None


def test_a_fall_back_with_steps_in_flight_carries_each_steps_response() -> None:
    """Two steps in flight when the station drops out, a current step in each: the offset is
    the last output less the model's output of that same step, so the first step answered by
    the model carries its own response (it does not hold the last value), and the second
    step's change is the model's."""
    b = make(t_b=0.2)
    b.switch("hardware", 0.0)
    r = b.on_input(0, 0.0, {"I": 10.0}, now=0.0)
    got = out(b.on_measurement(0, {"V": r.model_out["V"] * 0.98 / 30.0}))  # type: ignore[index]
    assert got is not None and r.model_out is not None
    heavy = b.on_input(1, 0.01, {"I": 290.0}, now=0.0).model_out
    light = b.on_input(2, 0.02, {"I": 0.0}, now=0.0).model_out
    assert heavy is not None and light is not None and light["V"] - heavy["V"] > 50.0
    flushed = b.trip("station fault: test", b.last_t).outputs
    assert [o.k for o in flushed] == [1, 2]
    offset = got["V"] - r.model_out["V"]
    assert flushed[0].signals["V"] == pytest.approx(heavy["V"] + offset)
    assert flushed[1].signals["V"] == pytest.approx(light["V"] + offset * math.exp(-0.01 / 0.2))


def test_no_output_leaves_the_prototypes_envelope() -> None:
    """However the transfer mixes the sources, the vehicle sees the envelope's edge at most,
    and the binding counts each such value."""
    b = make(t_b=0.2)
    b._output_windows = {"V": (300.0, 420.0)}
    b.switch("hardware", 0.0)
    for k in range(200):  # the hardware at 417 V, inside the envelope, the model at 375 V
        b.on_input(k, k * 0.01, {"I": 0.0}, now=0.0)
        last = out(b.on_measurement(k, {"V": 13.9}))
    assert last == {"V": pytest.approx(417.0)}
    b.switch("model", 1.99)  # an offset of +42 V, decaying
    r = b.on_input(200, 2.0, {"I": -150.0}, now=0.0)  # charging: the model rises to 414 V
    assert r.model_out is not None and r.model_out["V"] < 420.0
    assert out(r) == {"V": 420.0}
    assert b.counters.clamped_out == 1


def test_a_stations_info_is_parsed_or_refused_in_one_line() -> None:
    hw = registry.rating("odyssey-pc680")
    info = {
        "rating": {"component": "battery", "name": hw.name, "values": dict(hw.values)},
        "limits": {"I": [-100, 200], "V": [7.2, 14.7]},
        "driver": "sim://battery",
    }
    got = Hardware.from_info("cycler", info, "battery")
    assert got.rating.name == hw.name and got.limits["I"] == (-100.0, 200.0)
    assert got.driver == "sim://battery"
    with pytest.raises(ValueError, match="holds a battery, not a motor"):
        Hardware.from_info("cycler", info, "motor")
    for bad in ({}, {"rating": 3}, {**info, "limits": {"I": "wide"}}, {**info, "limits": None}):
        with pytest.raises(ValueError, match=r"^station 'cycler' sent an unusable info"):
            Hardware.from_info("cycler", bad, "battery")
