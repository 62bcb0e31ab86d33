"""Switches that fall on a current step, on a real Binding with real battery models.

The pack current steps from -2.0 A to -10.2 A at the step of the switch: the pack's ohmic
response moves the voltage about 2 V within that step. The vehicle must see that response from
whichever source answers, so the error of the output against the model stays what it was
between the sources before the switch (within 1.5x), instead of the whole step response.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from hilmesh.components import registry
from hilmesh.coordinator.binding import Binding, Hardware, Result
from hilmesh.coordinator.states import State
from hilmesh.rig import BindingConfig
from hilmesh.similitude.law import ScalingLaw

PROTO, HW = "deka-6tagm-pack30", "deka-6tagm"
DT = 0.01
K_STEP = 200  # the step where the current steps and the switch happens
LOW, HIGH = -2.0, -10.2


@dataclass
class Run:
    """A binding against a simulated unit (the hardware rating's own model)."""

    b: Binding
    hw_model: Any
    hw_state: Any
    twin: Any  # the prototype model never switched or aligned: the vehicle's reference
    twin_state: Any
    out: dict[int, float] = field(default_factory=dict)
    source: dict[int, str] = field(default_factory=dict)
    model: dict[int, float] = field(default_factory=dict)
    ref: dict[int, float] = field(default_factory=dict)
    hw: dict[int, float] = field(default_factory=dict)

    def take(self, r: Result) -> Result:
        for o in r.outputs:
            assert o.k not in self.out, f"step {o.k} answered twice"
            self.out[o.k], self.source[o.k] = o.signals["V"], o.source
        return r

    def step(self, k: int, current: float, station: bool = True) -> Result:
        """Step k of the vehicle; the station answers at once unless `station` is False."""
        r = self.take(self.b.on_input(k, k * DT, {"I": current}, now=0.0))
        assert r.model_out is not None
        self.model[k] = r.model_out["V"]
        self.twin_state, twin_out = self.twin.step(self.twin_state, {"I": current}, DT)
        self.ref[k] = twin_out["V"]
        if r.command is not None and station:
            self.hw_state, meas = self.hw_model.step(self.hw_state, r.command, DT)
            self.hw[k] = meas["V"] * 30.0
            return self.take(self.b.on_measurement(k, {"V": meas["V"], **r.command}))
        return r


def rig(
    shadow_soc: float = 0.5, hw_soc: float = 0.51, t_b: float = 1.0, align: str = "rest"
) -> Run:
    spec = registry.spec("battery")
    proto, hw = registry.rating(PROTO), registry.rating(HW)
    cfg = BindingConfig(
        name="battery",
        component="battery",
        prototype=PROTO,
        station="cycler",
        initial={"SOC": shadow_soc},
        T_b=t_b,
        align=align,  # type: ignore[arg-type]
    )
    model = registry.model(proto)
    b = Binding(cfg, spec, proto, model, DT)
    b.attach(Hardware("cycler", hw, {}), ScalingLaw(spec, proto, hw))
    hw_model = registry.model(hw)
    return Run(b, hw_model, hw_model.initial(SOC=hw_soc), model, model.initial(SOC=shadow_soc))


def worst(errors: dict[int, float], ks: range) -> float:
    return max(abs(errors[k]) for k in ks)


def test_a_fall_back_on_a_current_step_carries_the_steps_response() -> None:
    run = rig()
    run.b.switch("hardware", 0.0)
    for k in range(K_STEP):
        run.step(k, LOW)
    assert all(run.source[k] == "hardware" for k in range(1, K_STEP))
    run.step(K_STEP, HIGH, station=False)  # the station dies with this step in flight
    run.take(run.b.trip("station lost (liveliness token gone)", run.b.last_t))
    for k in range(K_STEP + 1, K_STEP + 300):
        run.step(k, HIGH)
    assert run.source[K_STEP] == "model" and run.b.state is State.FAULT
    moved = run.model[K_STEP] - run.model[K_STEP - 1]
    assert moved > 2.0, "the step is a current step"
    err = {k: run.out[k] - run.model[k] for k in run.out}
    steady = worst(err, range(K_STEP - 100, K_STEP))
    at = worst(err, range(K_STEP, K_STEP + 300))
    print(f"\nfall-back on a {moved:.2f} V step: error {at:.4f} V, steady {steady:.4f} V")
    assert 0.0 < steady and at <= 1.5 * steady, (at, steady)


def test_a_join_on_a_current_step_carries_the_steps_response() -> None:
    """`switch hardware --now` at a current step: no rest step, no re-alignment."""
    run = rig()
    for k in range(K_STEP):
        run.step(k, LOW)
    run.b.switch("hardware", run.b.last_t)
    for k in range(K_STEP, K_STEP + 600):
        run.step(k, HIGH)
    assert run.source[K_STEP - 1] == "model" and run.source[K_STEP] == "hardware"
    assert run.model[K_STEP] - run.model[K_STEP - 1] > 2.0, "the step is a current step"
    err = {k: run.out[k] - run.model[k] for k in run.out}
    between = {k: run.hw[k] - run.model[k] for k in run.hw}
    steady = worst(between, range(K_STEP, K_STEP + 600))
    at = worst(err, range(K_STEP, K_STEP + 600))
    print(f"\njoin on a current step: error {at:.4f} V, hardware - model {steady:.4f} V")
    assert at <= 1.5 * steady, (at, steady)
    assert err[K_STEP + 599] == pytest.approx(between[K_STEP + 599], abs=1e-3), "on hardware"


def test_an_online_sequence_on_a_current_step_reports_the_alignment_and_hides_it() -> None:
    """The shadow believes SOC 0.43, the unit rests at 0.475: the rest step aligns the shadow
    and says so; the join's step carries the current step's response, and the alignment's move
    of the shadow never reaches the vehicle (its output follows the unaligned reference's
    changes, converging to the hardware over T_b)."""
    run = rig(shadow_soc=0.43, hw_soc=0.475)
    for k in range(K_STEP):
        run.step(k, LOW)
    run.b.begin_online()
    rest = run.step(K_STEP, LOW)  # the rest step, answered by the model
    assert rest.online and rest.aligned is not None
    aligned = rest.aligned
    assert aligned["old"]["SOC"] == pytest.approx(0.43, abs=1e-3)
    assert aligned["new"]["SOC"] == pytest.approx(0.475, abs=1e-3)
    assert aligned["rest"]["V"] == pytest.approx(run.hw[K_STEP], rel=1e-12)
    assert aligned["shift"]["V"] > 1.0 and "rest" in aligned["why"]
    for k in range(K_STEP + 1, K_STEP + 800):
        run.step(k, HIGH)
    assert run.source[K_STEP] == "model" and run.source[K_STEP + 1] == "hardware"
    response = run.ref[K_STEP + 1] - run.ref[K_STEP]
    assert response > 2.0, "the join's step is a current step"
    # Step by step the output changes as the reference does, plus the transfer's decay.
    shift = aligned["shift"]["V"]
    for k in range(K_STEP - 5, K_STEP + 800):
        d_out = run.out[k] - run.out[k - 1]
        d_ref = run.ref[k] - run.ref[k - 1]
        assert abs(d_out - d_ref) <= 1.5 * shift * DT / run.b.config.T_b + 1e-3, k
    assert run.out[K_STEP + 799] == pytest.approx(run.hw[K_STEP + 799], abs=0.01)


def test_align_none_keeps_the_operators_state() -> None:
    run = rig(shadow_soc=0.43, hw_soc=0.475, align="none")
    run.step(0, LOW)
    run.b.begin_online()
    rest = run.step(1, LOW)
    assert rest.online and rest.aligned is None
    assert run.b.model.observe(run.b.shadow)["SOC"] == pytest.approx(0.43, abs=1e-4)


def test_predicted_steps_in_flight_are_answered_once_at_a_fall_back() -> None:
    """With delay compensation a step is answered by its prediction at once; a fall-back with
    such steps in flight must not answer them again from the model."""
    run = rig()
    run.b.config = BindingConfig(**{**vars(run.b.config), "compensate": True})
    run.b.switch("hardware", 0.0)
    for k in range(50):
        run.step(k, LOW)
    for k in range(50, 53):
        run.step(k, HIGH, station=False)  # predicted, in flight
    r = run.take(run.b.trip("stale", run.b.last_t))
    assert not r.outputs and not run.b.pending
    run.step(53, HIGH)
    assert sorted(run.out) == list(range(54))
    assert [run.source[k] for k in (50, 53)] == ["predicted", "model"]


def test_the_align_entry_is_read_and_checked() -> None:
    from hilmesh.errors import ConfigError
    from hilmesh.rig.entries import binding_entry

    base = {"component": "battery", "prototype": PROTO, "station": "cycler"}
    assert binding_entry("battery", base, "rig.toml").align == "rest"
    assert binding_entry("battery", {**base, "align": "none"}, "rig.toml").align == "none"
    with pytest.raises(ConfigError, match="'rest' or 'none'"):
        binding_entry("battery", {**base, "align": "sideways"}, "rig.toml")
