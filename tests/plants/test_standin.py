"""The fitted stand-ins: Sulzer's LOQS cell with a double layer and a series resistance, fitted so
that the thesis's characterisation of it returns its battery's Table 5-2 values.

Unit tests of the root finding run on an analytic stand-in for the characterisation (the same
four knobs, a known answer); the plant tests solve real PyBaMM; the slow test characterises each
shipped stand-in again, as `hilmesh characterize` does, and checks Table 5-2 within 15 %."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hilmesh.characterize import calibrate as cal
from hilmesh.characterize.fit import BatteryFit, Terms
from hilmesh.components import registry
from hilmesh.errors import ConfigError
from hilmesh.plants.standin import StandIn, shipped

HARDWARE = ("odyssey-pc680", "deka-6tagm")
THESIS_R2 = {"odyssey-pc680": 0.915, "deka-6tagm": 0.980}  # Table 5-2


def fake_fit(v_oc: float, r_c: float, r_int: float, tau: float) -> BatteryFit:
    return BatteryFit(v_oc, r_c, r_int, tau, 0.99, Terms(), {}, {}, {}, 10, 0.0, 0.0, (0.05, 60))


def analytic(name: str, standin: StandIn | None, cycles: int = 10) -> BatteryFit:
    """What a characterisation of the stand-in gives, as smooth closed forms with the coupling
    the plant shows (a Butler-Volmer part of R_int, tau from R_ct * C_dl)."""
    assert standin is not None
    r_ct = 0.0008 / standin.j0_scale**0.9  # ohm per cell
    r_int = 6 * (standin.R_contact + 0.05 * r_ct)
    return fake_fit(12.1 + 6 * standin.ocp_shift, 6 * r_ct, r_int, 40.0 * r_ct * standin.C_dl)


def test_the_root_finder_meets_the_targets_of_an_analytic_characterisation(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(cal, "characterise", analytic)
    out = cal.calibrate("odyssey-pc680", maxiter=12)
    assert out.worst < cal.TOLERANCE, out.errors
    assert out.evaluations <= 12
    want = cal.targets("odyssey-pc680")
    assert want == pytest.approx({"V_OC": 12.54, "R_c": 0.04248, "R_int": 0.02424, "tau": 14.1})
    # The known answer: the closed forms inverted by hand.
    r_ct = want["R_c"] / 6
    assert out.standin.j0_scale == pytest.approx((0.0008 / r_ct) ** (1 / 0.9), rel=0.03)
    assert out.standin.C_dl == pytest.approx(want["tau"] / (40.0 * r_ct), rel=0.03)
    assert out.standin.ocp_shift == pytest.approx((12.54 - 12.1) / 6, abs=1e-3)


def test_a_fit_that_cannot_converge_or_leaves_the_bounds_writes_nothing(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def stuck(name: str, standin: StandIn | None, cycles: int = 10) -> BatteryFit:
        return fake_fit(12.54, 0.001, 0.02424, 14.1)  # R_c deaf to every knob

    monkeypatch.setattr(cal, "characterise", stuck)
    monkeypatch.setattr(cal, "HERE", tmp_path)
    monkeypatch.setattr(cal, "RATINGS", tmp_path)
    assert cal.main(["odyssey-pc680", "--write", "--maxiter", "3"]) == 1
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("calibration failed, nothing written: odyssey-pc680:")
    assert "R_c" in line and "%" in line  # the residual
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ConfigError, match="outside"):
        StandIn("odyssey-pc680", -0.001, 1.0, 10.0, 0.0)  # a negative resistance
    with pytest.raises(ConfigError, match="C_dl"):
        StandIn("odyssey-pc680", 0.001, 1.0, math.inf, 0.0)


def test_each_hardware_battery_ships_a_stand_in_within_its_bounds() -> None:
    for name in HARDWARE:
        s = shipped(name)
        assert s is not None and s.rating == name
        assert "python -m hilmesh.characterize.calibrate" in s.made_by
        assert 0.0 < s.R_contact < 0.01 and 0.0 < s.j0_scale < 1.0
    assert shipped("maxwell-pc2500") is None
    assert shipped("odyssey-pc680-fitted") == shipped("odyssey-pc680")  # its characterisation


@pytest.fixture(scope="module")
def odyssey():  # type: ignore[no-untyped-def]
    pytest.importorskip("pybamm")
    from hilmesh.plants import plant_model

    return plant_model(registry.rating("odyssey-pc680"), "pybamm")


def test_the_pybamm_plant_is_the_fitted_stand_in_by_default(odyssey) -> None:  # type: ignore[no-untyped-def]
    from hilmesh.plants import plant_model

    assert odyssey.standin == shipped("odyssey-pc680")
    assert plant_model(registry.rating("odyssey-pc680"), "pybamm", "loqs").standin is None
    with pytest.raises(ConfigError, match="no fitted stand-in"):
        plant_model(registry.rating("deka-6tagm-pack30"), "pybamm", "fitted")


def test_the_series_resistance_drops_at_once_and_the_double_layer_builds(odyssey) -> None:  # type: ignore[no-untyped-def]
    """At one instant only I*R_contact moves (the double layer holds its charge); over tens of
    seconds the charge-transfer drop builds up with the fitted time constant."""
    s = odyssey.standin
    state = odyssey.initial(SOC=0.5)
    rest = odyssey.terminal(state, 0.0)
    assert rest == pytest.approx(12.54, abs=0.02)  # Table 5-2's V_OC at the characterisation SOC
    at_once = rest - odyssey.terminal(state, 10.0)
    assert at_once == pytest.approx(10.0 * 6 * s.R_contact, rel=1e-6)
    drops = []
    for seconds in (1.0, 14.0, 60.0):
        after, _ = odyssey.step(state, {"I": 10.0}, seconds)
        drops.append(rest - odyssey.terminal(after, 10.0) - at_once)
    assert 0.0 < drops[0] < drops[1] < drops[2]
    assert 0.45 < drops[1] / drops[2] < 0.8  # about 1 - 1/e after one tau


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("name", HARDWARE)
def test_characterising_the_shipped_stand_in_gives_table_5_2(name: str) -> None:
    pytest.importorskip("pybamm")
    fit = cal.characterise(name, shipped(name))
    want = cal.targets(name)
    errors = cal.errors(fit, want)
    print(f"\n{name}: {errors}, r2 {fit.r2:.4f} (thesis {THESIS_R2[name]})")
    for p in cal.PARAMS:
        assert abs(errors[p]) < 0.15, (p, errors)
    assert fit.r2 > THESIS_R2[name] - 0.05
    # The packaged rating the demo's stations scale with is this characterisation.
    rating = registry.rating(f"{name}-fitted")
    for p, v in fit.per_cell(6).items():
        assert rating.values[p] == pytest.approx(v, rel=1e-4), p
