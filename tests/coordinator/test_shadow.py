"""Shadow-model alignment: coulomb counting of the measured current, state from rest voltage."""

from __future__ import annotations

import pytest

from hilmesh.components import registry
from hilmesh.coordinator import shadow


def test_battery_soc_follows_the_measured_current() -> None:
    model = registry.model(registry.rating("deka-6tagm-pack30"))
    state = model.initial(SOC=0.6)
    # The step was commanded at 100 A but the hardware carried 80 A for 1 s.
    after = shadow.correct(model, state, {"I": 100.0}, {"I": 80.0}, 1.0)
    assert after.SOC == pytest.approx(0.6 + 20.0 / model.Q)


@pytest.mark.parametrize("soc", [0.1, 0.35, 0.5, 0.8, 0.95])
def test_battery_soc_recovered_from_rest_voltage(soc: float) -> None:
    """A pack that just worked rests with its polarisation: the SOC comes from the rest voltage
    less the polarisation the shadow carries, which is kept."""
    model = registry.model(registry.rating("deka-6tagm-pack30"))
    rest_v = model.step(model.initial(SOC=soc, V_c=-3.0), {"I": 0.0}, 0.0)[1]["V"]
    aligned = shadow.align_to_rest(model, model.initial(SOC=0.5, V_c=-3.0), {"V": rest_v})
    assert aligned.SOC == pytest.approx(soc, abs=1e-9)
    assert aligned.V_c == -3.0


def test_a_rejoin_after_a_discharge_keeps_the_soc() -> None:
    """The shadow and the pack agree; 30 s of 150 A leave 10 V of polarisation, the pack rests
    for 2 s (safe) while the shadow carries on, then one step at rest: taking the rest voltage
    as V_OC would move the SOC, the alignment from the pack's relaxed state keeps it."""
    model = registry.model(registry.rating("deka-6tagm-pack30"))
    unit = model.initial(SOC=0.6)
    for _ in range(3000):
        unit = model.step(unit, {"I": 150.0}, 0.01)[0]
    assert unit.V_c < -5.0
    state = unit
    for _ in range(200):  # the shadow runs the vehicle's inputs, the pack is safe
        state = model.step(state, {"I": 80.0}, 0.01)[0]
    hw_now = model.step(unit, {"I": 0.0}, 2.01)[0]
    rest_v = model.step(hw_now, {"I": 0.0}, 0.0)[1]["V"]
    r = shadow.realign(model, state, {"V": rest_v}, {"I": 80.0}, 0.01, unit, 2.01)
    assert r.after["SOC"] == pytest.approx(hw_now.SOC, abs=1e-9)
    assert r.after["V_c"] == pytest.approx(hw_now.V_c, rel=1e-9)
    naive = model.soc_at(rest_v / model.n_cells)
    assert abs(naive - hw_now.SOC) > 0.02, "the old alignment would have moved it"


def test_ultracap_voltage_recovered_from_rest() -> None:
    model = registry.model(registry.rating("maxwell-pc2500"))
    aligned = shadow.align_to_rest(model, model.initial(), {"V": 1.5 * model.n_cells})
    assert aligned.V_OC == pytest.approx(1.5)


def test_stateless_kinds_pass_through() -> None:
    model = registry.model(registry.rating("prius-pm-30kw"))
    state = model.initial()
    assert shadow.correct(model, state, {"I": 1.0}, {"I": 2.0}, 0.01) is state
    assert shadow.align_to_rest(model, state, {"V": 1.0}) is state
