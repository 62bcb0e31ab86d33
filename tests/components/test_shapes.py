"""The machines' own shapes: PM field weakening against induction breakdown, each type's losses,
each engine's full-load curve about its own torque peak."""

from __future__ import annotations

import math

import pytest

from hilmesh.components import motor_shape as ms
from hilmesh.components import registry
from hilmesh.components.engine import EngineModel
from hilmesh.similitude.spec import Rating

PM = registry.rating("prius-pm-30kw").values
IM = registry.rating("induction-35kw").values


def shape(v):
    return v["chi"], v["k_bd"]


def constant_power_end(chi: float, k_bd: float, w_hi: float = 50.0) -> float:
    """The highest w up to which the envelope still gives rated power (1/w), by bisection."""
    if ms.envelope(w_hi, chi, k_bd) * w_hi >= 1.0 - 1e-9:
        return w_hi
    lo, hi = 1.0, w_hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ms.envelope(mid, chi, k_bd) * mid >= 1.0 - 1e-9:
            lo = mid
        else:
            hi = mid
    return lo


def test_pm_keeps_constant_power_over_a_wider_speed_range_than_induction() -> None:
    pm, im = constant_power_end(*shape(PM)), constant_power_end(*shape(IM))
    assert pm == pytest.approx(4.556, abs=1e-3) and im == pytest.approx(IM["k_bd"])
    assert pm > 2 * im
    # Beyond the induction machine's constant-power end its torque falls as 1/w^2 ...
    for w in (2.0, 3.0, 4.0):
        assert ms.envelope(w, *shape(IM)) == pytest.approx(IM["k_bd"] / w**2)
        assert ms.envelope(w, *shape(PM)) == pytest.approx(1 / w)  # ... the PM keeps power
    # ... and the PM's field weakening ends at its top speed (6000 rpm, 6.4 x corner).
    top = ms.top_speed(*shape(PM))
    assert top == pytest.approx(6000 / (30e3 / 305 * 30 / math.pi), rel=0.01)
    assert ms.envelope(top * 1.001, *shape(PM)) == 0.0 < ms.envelope(top * 0.99, *shape(PM))
    assert ms.top_speed(*shape(IM)) == math.inf


def test_field_weakening_by_hand() -> None:
    """chi = 1: i_d = 1/w^2 - 1, torque sqrt(1 - i_d^2) >= 1/w (power above rated)."""
    w = 3.0
    i_d = 1 / w**2 - 1
    assert ms.field_weakening(w, 1.0) == pytest.approx(math.sqrt(1 - i_d**2))
    assert ms.field_weakening(w, 0.0) == pytest.approx(1 / w)  # no magnet: the voltage limit
    assert ms.field_weakening(1e300, 1.0) >= 1e-300  # rounding cannot zero it
    for chi in (0.0, 0.5, 1.0):
        assert all(ms.field_weakening(w, chi) * w >= 1 - 1e-12 for w in (1.5, 5, 50, 1e6))


def test_efficiency_differs_as_the_type_says() -> None:
    def eff(v, tau, w):
        return ms.efficiency(tau, w, v["k_cu"], v["k_fe"])

    # Low speed, full torque: the induction machine's copper losses cost it.
    assert eff(IM, 1.0, 0.2) < eff(PM, 1.0, 0.2) - 0.05
    # High speed, light load: the PM machine's magnets' iron loss costs it.
    assert eff(PM, 0.05, 4.0) < eff(IM, 0.05, 4.0) - 0.05
    # At the corner at full power both are efficient machines.
    assert 0.9 < eff(IM, 1.0, 1.0) < eff(PM, 1.0, 1.0) < 0.96


def test_the_motor_model_draws_its_losses_and_keeps_its_envelope() -> None:
    pm = registry.model(registry.rating("prius-pm-30kw"))
    corner = 30e3 / 305
    o = pm.step(None, {"V": 300.0, "Omega": 0.5 * corner, "theta": 0.2}, 0.01)[1]
    shaft = o["T"] * 0.5 * corner
    assert o["T"] == pytest.approx(0.2 * 130 * 300 / (0.5 * corner))  # Eq. 2.1's torque
    assert o["I"] * 300.0 == pytest.approx(shaft + pm.loss(o["T"], 0.5 * corner))
    im = registry.model(registry.rating("induction-35kw"))
    im_corner = 35e3 / 126.5
    w = 3.0
    full = im.step(None, {"V": 300.0, "Omega": w * im_corner, "theta": 1.0}, 0.01)[1]
    assert full["T"] == pytest.approx(126.5 * IM["k_bd"] / w**2)
    spin = pm.step(None, {"V": 300.0, "Omega": 3 * corner, "theta": 0.0}, 0.01)[1]
    assert spin["T"] == 0.0 and spin["I"] == pytest.approx(30e3 * PM["k_fe"] * 3 / 300.0)


def test_a_rating_without_shape_is_eqs_2_1_and_2_2() -> None:
    bare = registry.model(
        Rating("motor", "bare", "t", {"I_max": 130.0, "P_max": 30e3, "T_max": 305})
    )
    for omega in (50.0, 200.0, 500.0, 2000.0):
        o = bare.step(None, {"V": 300.0, "Omega": omega, "theta": 1.0}, 0.01)[1]
        assert o["T"] == pytest.approx(min(305.0, 30e3 / omega))
        assert o["I"] == pytest.approx(o["T"] * omega / 300.0)


def engine(name: str) -> EngineModel:
    m = registry.model(registry.rating(name))
    assert isinstance(m, EngineModel)
    return m


@pytest.mark.parametrize(
    ("name", "peak_rpm", "peak_nm", "rated_rpm"),
    [("toyota-1p8l-90kw", 4400, 165.4, 5600), ("ford-4p0l-120kw", 2800, 305.1, 4200)],
)
def test_engine_curves_peak_where_their_engine_does(name, peak_rpm, peak_nm, rated_rpm) -> None:
    e = engine(name)
    rpm = math.pi / 30
    speeds = [r * rpm for r in range(600, rated_rpm + 601, 10)]
    torques = [e.torque(w, 1.0) for w in speeds]  # full throttle: the full-load curve
    best = max(range(len(speeds)), key=lambda i: torques[i])
    assert speeds[best] / rpm == pytest.approx(peak_rpm, abs=10)
    assert torques[best] == pytest.approx(peak_nm, rel=2e-3)
    rated = rated_rpm * rpm
    assert e.torque(rated, 1.0) * rated == pytest.approx(e.P_max, rel=1e-12)  # P_max at omega_Pmax


def test_engine_curves_differ_in_normalised_form() -> None:
    """The 4-cylinder peaks late and low, the V6 early and high; the thesis's Eq. 4.7 (P1 = P2
    = 1) is the case with its peak at half speed, and this model is Eq. 4.7 there exactly."""
    four, six = engine("toyota-1p8l-90kw"), engine("ford-4p0l-120kw")
    assert four.w_peak > six.w_peak + 0.1 and four.d_peak < six.d_peak
    assert six.full_load(0.3) - four.full_load(0.3) > 0.1
    si = EngineModel(Rating("engine", "si", "t", {"P_max": 1.0, "omega_Pmax": 1.0, "P1": 1.0,
                                                  "P2": 1.0}))  # fmt: skip
    for w in (0.0, 0.3, 0.5, 0.9, 1.0, 1.3):
        assert si.full_load(w) == pytest.approx(1 + w - w * w, abs=1e-15)
