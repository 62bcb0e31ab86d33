"""The electrochemical lead-acid plant (hilmesh.plants.leadacid), checked as a bench checks a
battery: rest voltage, current pulses, capacity at two rates, what it refuses. Real PyBaMM
solves throughout; the baselines (PyBaMM's Sulzer2019 as shipped, the 1-RC model) are computed in
the same test. These are Sulzer's cell scaled by capacity alone (`loqs`); the fitted stand-ins
are checked in tests/plants."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest

pybamm = pytest.importorskip("pybamm")

from hilmesh.components import registry  # noqa: E402
from hilmesh.components.common import ModelInputError  # noqa: E402
from hilmesh.errors import ConfigError  # noqa: E402
from hilmesh.plants import PlantTrip, plant_model  # noqa: E402
from hilmesh.plants.leadacid import LeadAcid, LeadAcidState  # noqa: E402


@pytest.fixture(scope="module")
def odyssey() -> LeadAcid:
    m = plant_model(registry.rating("odyssey-pc680"), "pybamm", "loqs")
    assert isinstance(m, LeadAcid)
    return m


@pytest.fixture(scope="module")
def deka() -> LeadAcid:
    m = plant_model(registry.rating("deka-6tagm"), "pybamm", "loqs")
    assert isinstance(m, LeadAcid)
    return m


def drop(m: LeadAcid, soc: float, amps: float, seconds: float = 1.0) -> float:
    """Rest voltage minus the terminal voltage after `seconds` at `amps` (discharge)."""
    state = m.initial(SOC=soc)
    rest = m.terminal(state, 0.0)
    state, _ = m.step(state, {"I": amps}, seconds)
    return rest - m.terminal(state, amps)


def test_full_rest_voltage_is_pybamms_own(odyssey: LeadAcid) -> None:
    """At SOC 1 the scaled plant rests where PyBaMM's Sulzer2019 battery, as shipped, starts."""
    params = pybamm.ParameterValues("Sulzer2019")
    params["Current function [A]"] = 0.0
    sim = pybamm.Simulation(pybamm.lead_acid.LOQS(), parameter_values=params)
    shipped = float(sim.solve([0, 1])["Battery voltage [V]"].entries[0])
    assert odyssey.rest_voltage(1.0) == pytest.approx(shipped, abs=1e-6)


def test_rest_voltage_rises_with_soc_and_does_not_depend_on_capacity(
    odyssey: LeadAcid, deka: LeadAcid
) -> None:
    socs = [0.15, 0.3, 0.5, 0.7, 0.9, 1.0]
    rests = [odyssey.rest_voltage(s) for s in socs]
    assert all(b > a for a, b in itertools.pairwise(rests)), rests
    for s, v in zip(socs, rests, strict=True):  # more plates, same electrolyte: same OCV
        assert deka.rest_voltage(s) == pytest.approx(v, abs=1e-6)
    pack = plant_model(registry.rating("deka-6tagm-pack30"), "pybamm", "loqs")
    assert isinstance(pack, LeadAcid)
    assert pack.rest_voltage(0.5) == pytest.approx(30 * deka.rest_voltage(0.5), rel=1e-9)


def test_a_rest_voltage_start_rests_there(odyssey: LeadAcid) -> None:
    v = 0.5 * (odyssey.rest_voltage(0.4) + odyssey.rest_voltage(0.8))
    state = odyssey.initial(V_rest=v)
    assert 0.4 < state.SOC < 0.8
    assert odyssey.terminal(state, 0.0) == pytest.approx(v, abs=1e-6)
    assert odyssey.initial(SOC=0.5).SOC == pytest.approx(0.5, abs=1e-9)


def test_a_pulse_five_times_larger_drops_less_than_five_times(
    odyssey: LeadAcid, deka: LeadAcid
) -> None:
    small, large = drop(odyssey, 0.5, 5.0), drop(odyssey, 0.5, 25.0)
    assert 0.0 < small < large
    ratio = large / small
    assert 1.5 < ratio < 4.5, ratio  # Butler-Volmer kinetics: the drop grows like asinh(I)
    one_rc = registry.model(registry.rating("odyssey-pc680"))  # the baseline: linear in I

    def rc_drop(amps: float) -> float:
        s = one_rc.initial(SOC=0.5)
        rest = one_rc.step(s, {"I": 0.0}, 0.0)[1]["V"]
        s, _ = one_rc.step(s, {"I": amps}, 1.0)
        return rest - one_rc.step(s, {"I": amps}, 0.0)[1]["V"]

    assert rc_drop(25.0) / rc_drop(5.0) == pytest.approx(5.0, rel=1e-9)
    # Scaled to capacity: the Deka at the same C-rate drops the same (similar by construction).
    k = deka.Q / odyssey.Q
    assert drop(deka, 0.5, 5.0 * k) == pytest.approx(small, rel=1e-4)
    assert drop(deka, 0.5, 25.0 * k) == pytest.approx(large, rel=1e-4)


def test_a_step_reports_the_voltage_at_its_start_under_its_current(odyssey: LeadAcid) -> None:
    state = odyssey.initial(SOC=0.6)
    at_once = odyssey.step(state, {"I": 12.0}, 0.0)[1]["V"]
    after, out = odyssey.step(state, {"I": 12.0}, 2.0)
    assert out["V"] == pytest.approx(at_once, abs=1e-9)
    assert after.SOC < state.SOC
    assert odyssey.step(state, {"I": 12.0}, 0.0)[0] is state  # dt = 0 does not move the state


def test_capacity_falls_with_rate_in_proportion_to_size(odyssey: LeadAcid, deka: LeadAcid) -> None:
    """From full to 1.75 V per cell: less at 1 C than at C/20, both below Q (PyBaMM's SOC 1 -> 0
    is the rating's Q); the same fractions for a battery of 8.8 times the capacity."""
    fractions = {}
    for m in (odyssey, deka):
        q_ah = m.Q / 3600.0
        c20 = m.capacity(q_ah / 20.0, dt=600.0) / m.Q
        c1 = m.capacity(q_ah, dt=60.0) / m.Q
        assert 0.5 < c1 < c20 < 1.0, (c1, c20)
        fractions[m.rating.name] = (c20, c1)
    (a20, a1), (b20, b1) = fractions.values()
    assert b20 == pytest.approx(a20, abs=2e-3)
    assert b1 == pytest.approx(a1, abs=2e-3)


def test_an_exhausted_electrolyte_trips_at_the_limit(odyssey: LeadAcid) -> None:
    state = odyssey.initial(SOC=0.2)
    with pytest.raises(PlantTrip, match="electrolyte exhausted") as info:
        odyssey.step(state, {"I": 2.0 * odyssey.Q / 3600.0}, 3600.0)
    reached = info.value.state
    assert isinstance(reached, LeadAcidState) and reached.SOC < 0.05  # at its limit, not past
    assert odyssey.observe(reached)["c_e"] > 0.0
    assert math.isfinite(odyssey.terminal(reached, 0.0))  # at rest it still answers


def test_a_current_beyond_what_it_can_carry_trips_and_the_state_is_kept(odyssey: LeadAcid) -> None:
    state = odyssey.initial(SOC=0.5)
    with pytest.raises(PlantTrip, match="below the window") as held:  # 150 C, in seconds
        odyssey.step(state, {"I": 2000.0}, 60.0)
    assert isinstance(held.value.state, LeadAcidState) and held.value.state.t < 60.0
    with pytest.raises(PlantTrip) as refused:  # charging at 1000 C: above the window at once
        odyssey.step(state, {"I": -1000.0 * odyssey.Q / 3600.0}, 0.05)
    assert refused.value.state is None  # the step was not taken
    after, out = odyssey.step(state, {"I": 1.0}, 0.05)  # the state is as it was
    assert after.SOC < state.SOC and math.isfinite(out["V"])


def test_bad_inputs_and_conditions_are_one_clear_error(odyssey: LeadAcid) -> None:
    state = odyssey.initial(SOC=0.5)
    with pytest.raises(ModelInputError):
        odyssey.step(state, {"I": math.nan}, 0.05)
    with pytest.raises(ModelInputError):
        odyssey.step(state, {"I": 1.0}, -0.05)
    with pytest.raises(ConfigError, match="V_c"):
        odyssey.initial(V_c=0.0)
    with pytest.raises(ConfigError, match="SOC"):
        odyssey.initial(SOC=0.05)  # below the lowest state the plant can start from
    with pytest.raises(ConfigError, match="not both"):
        odyssey.initial(SOC=0.5, V_rest=12.2)
    with pytest.raises(ConfigError, match="V_rest"):
        odyssey.initial(V_rest=20.0)


def test_the_plant_is_chosen_by_name_with_one_line_errors() -> None:
    ody = registry.rating("odyssey-pc680")
    assert type(plant_model(ody)).__name__ == "BatteryModel"
    with pytest.raises(ConfigError, match="unknown plant"):
        plant_model(ody, "spice")
    with pytest.raises(ConfigError, match="pybamm plant only"):
        plant_model(ody, "1rc", "full")
    with pytest.raises(ConfigError, match="unknown model"):
        plant_model(ody, "pybamm", "spm")
    with pytest.raises(ConfigError, match="maxwell-pc2500 is not a battery"):
        plant_model(registry.rating("maxwell-pc2500"), "pybamm")
    narrow = dataclasses.replace(ody, limits={"V.lo": 15.0, "V.hi": 14.0})
    with pytest.raises(ConfigError, match="window"):
        plant_model(narrow, "pybamm")
    below_full = dataclasses.replace(ody, limits={"V.lo": 7.2, "V.hi": 12.0})
    with pytest.raises(ConfigError, match="cannot start"):  # the full cell rests at 12.99 V
        plant_model(below_full, "pybamm").initial(SOC=0.5)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_the_full_model_rests_alike_and_relaxes_by_diffusion(odyssey: LeadAcid) -> None:
    """Full resolves the electrolyte across the cell: at rest it agrees with LOQS, under a
    long pulse its concentration gradient adds a drop that LOQS (uniform electrolyte) lacks."""
    full = plant_model(registry.rating("odyssey-pc680"), "pybamm", "full")
    assert isinstance(full, LeadAcid)
    assert full.rest_voltage(0.6) == pytest.approx(odyssey.rest_voltage(0.6), abs=5e-3)
    assert drop(full, 0.6, 13.6, 30.0) > drop(odyssey, 0.6, 13.6, 30.0)
