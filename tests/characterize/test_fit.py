"""The dynamic-current regression (thesis Eqs. 5.3-5.5, erratum 13) on synthetic measurements.

Synthetic logs come from the battery Model driven by the scaled Table 5-1 profile through the same
loop a station run uses. The Model holds the current between samples (zero-order hold), so the
`zoh` fit is exact for it; Eq. 5.4 (linear interpolation of I) is the thesis's and its bias on
such data is shown to be small. The built-in ratings carry a V_OC(SOC) table, so their SOC drift
over the record is a model mismatch of the 1-RC fit (about 1 %), which the charge term removes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from hilmesh.characterize.fit import Terms, dynamic_current, fit_battery, fit_ultracap
from hilmesh.characterize.measure import ModelUnit, run_profile
from hilmesh.characterize.measurement import Measurement
from hilmesh.characterize.profile import FREEDOMCAR_50WH
from hilmesh.components import registry
from hilmesh.errors import ConfigError
from tests.characterize.synth import battery_truth, flat, ramped, run, with_noise

# Thesis Table 5-2: per-cell values (lower half) and r^2 as printed; battery level (upper half).
TABLE_5_2: dict[str, Any] = {
    "odyssey-pc680": {
        "cell": {"V_OC": 2.090, "R_c": 0.00708, "R_int": 0.00404, "tau": 14.1},
        "battery": {"V_OC": 12.54, "R_c": 0.0425, "R_int": 0.0243, "tau": 14.1},
        "r2": 0.915,
        "divisor": 60,
    },
    "deka-6tagm": {
        "cell": {"V_OC": 2.081, "R_c": 0.00192, "R_int": 0.00145, "tau": 17.2},
        "battery": {"V_OC": 12.48, "R_c": 0.0115, "R_int": 0.00868, "tau": 17.2},
        "r2": 0.980,
        "divisor": 30,
    },
}
PARAMS = ("V_OC", "R_c", "R_int", "tau")


def _sig(x: float, digits: int) -> float:
    return float(f"{x:.{digits}g}")


def test_eq_5_4_is_exact_for_a_current_linear_between_samples() -> None:
    # dI_c/dt = (I - I_c)/tau with I a ramp: the exact solution against the recursion, on an
    # uneven time grid (the loop path) and an even one (the filter path).
    tau, slope = 7.0, 3.0
    t_even = np.linspace(0.0, 40.0, 401)
    t_uneven = np.sort(np.concatenate(([0.0, 40.0], np.random.default_rng(1).uniform(0, 40, 300))))
    for t in (t_even, t_uneven):
        current = slope * t
        exact = slope * (t - tau * (1.0 - np.exp(-t / tau)))
        got = dynamic_current(t, current, tau, "linear")
        assert np.max(np.abs(got - exact)) < 1e-9 * np.max(exact)
    # Held current: a step from 0 to 5 A at t = 0 relaxes as 5*(1 - exp(-t/tau)).
    t = t_even
    step = np.where(t >= 0.0, 5.0, 0.0)
    got = dynamic_current(t, step, tau, "zoh")
    assert np.max(np.abs(got - 5.0 * (1.0 - np.exp(-t / tau)))) < 1e-12
    # The sign of erratum 13: I_c follows I (the printed Eq. 5.2 would run away from it).
    assert 0.0 < got[-1] < 5.0


def test_held_current_fit_recovers_the_model_exactly() -> None:
    r = flat("odyssey-pc680")
    m = run(r, 1 / 60, cycles=3).measurement
    f = fit_battery(m, Terms(hold="zoh", rested=True))
    truth = battery_truth(r)
    for p in PARAMS:
        assert getattr(f, p) == pytest.approx(truth[p], rel=1e-6), p
    assert f.r2 == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("name", sorted(TABLE_5_2))
def test_data_generated_from_table_5_2_gives_back_table_5_2(name: str) -> None:
    """The thesis check: Table 5-2's model on its profile (Table 5-1), the current linear between
    samples as Eq. 5.4 assumes, the thesis's regression (rested start) -> Table 5-2; with noise
    at the thesis's r^2 the same within the 95 % intervals."""
    ref = TABLE_5_2[name]
    r = flat(name)
    held = run(r, 1 / ref["divisor"], cycles=10).measurement
    clean = ramped(r, held, substeps=20)
    f = fit_battery(clean, Terms(hold="linear", rested=True))
    cell = f.per_cell(6)
    for p in PARAMS:
        printed = ref["cell"][p]
        digits = len(f"{printed:.6g}".replace(".", "").lstrip("0"))
        assert _sig(cell[p], digits) == printed, (p, cell[p])
        # The printed halves are rounded independently (6 x 0.00404 = 0.02424 -> 0.0243).
        assert getattr(f, p) == pytest.approx(ref["battery"][p], rel=5e-3), p

    print(
        f"\n{name}: noise-free fit, battery "
        + ", ".join(f"{p} {getattr(f, p):.5g}" for p in PARAMS)
        + "; per cell "
        + ", ".join(f"{p} {cell[p]:.4g}" for p in PARAMS)
        + f"; r2 {f.r2:.6f}"
    )
    sigma = math.sqrt(np.var(clean.V) * (1 - ref["r2"]) / ref["r2"])
    noisy = with_noise(clean, sigma, seed=11)
    g = fit_battery(noisy, Terms(hold="linear", rested=True))
    assert g.r2 == pytest.approx(ref["r2"], abs=0.01)
    truth = battery_truth(r)
    for p in PARAMS:
        lo, hi = g.ci[p]
        assert lo is not None and hi is not None
        assert lo <= truth[p] <= hi, (p, g.ci[p], truth[p])
        assert getattr(g, p) == pytest.approx(truth[p], rel=0.03), p
    print(
        f"\n{name}: thesis-noise fit (sigma {sigma * 1e3:.1f} mV, r2 {g.r2:.3f}): "
        + ", ".join(f"{p} {getattr(g, p):.5g} [{g.ci[p][0]:.5g}, {g.ci[p][1]:.5g}]" for p in PARAMS)
    )


@pytest.mark.parametrize(("name", "soc"), [("odyssey-pc680", 0.5), ("deka-6tagm", 0.5)])
def test_built_in_ratings_are_recovered_within_a_few_percent(name: str, soc: float) -> None:
    # At the SOC where each V_OC(SOC) table gives its Table 5-2 V_OC (half charge, the
    # characterisation point); 2 mV noise, 10 cycles.
    r = registry.rating(name)
    m = run(r, 1 / 30, soc=soc, cycles=10, noise=0.002, seed=3).measurement
    truth = battery_truth(r)
    plain = fit_battery(m)  # Eq. 5.4, initial polarisation fitted, no charge term
    held = fit_battery(m, Terms(hold="zoh"))
    drift = fit_battery(m, Terms(hold="zoh", charge=True))
    for p in PARAMS:
        assert getattr(plain, p) == pytest.approx(truth[p], rel=0.03), p
        assert getattr(drift, p) == pytest.approx(truth[p], rel=0.003), p
        # The interpolation rule moves R_c and R_int by well under 1 % on held-current data.
        assert getattr(plain, p) == pytest.approx(getattr(held, p), rel=0.01), p
    slope = drift.extra["dVOC_dq"]
    expected = 6 * (0.05 / 0.25) / r.values["Q"]  # the table's 0.2 V per cell per unit SOC
    assert slope == pytest.approx(expected, rel=0.1)
    print(
        f"\n{name}: Eq. 5.4 fit "
        + ", ".join(
            f"{p} {getattr(plain, p):.5g} ({getattr(plain, p) / truth[p] - 1:+.2%})" for p in PARAMS
        )
        + f"; with the charge term tau {drift.tau:.4g} s"
    )


def test_confidence_intervals_cover_the_truth_about_95_percent_of_the_time() -> None:
    r = flat("odyssey-pc680")
    truth = battery_truth(r)
    clean = run(r, 1 / 60, cycles=2).measurement
    hits = dict.fromkeys(PARAMS, 0)
    n = 30
    for seed in range(n):
        f = fit_battery(with_noise(clean, 0.01, seed), Terms(hold="zoh", rested=True))
        for p in PARAMS:
            lo, hi = f.ci[p]
            hits[p] += lo is not None and hi is not None and lo <= truth[p] <= hi
    print(f"\ncoverage of the 95 % intervals over {n} seeds: {hits}")
    assert all(h >= 0.8 * n for h in hits.values()), hits


def test_a_record_that_does_not_start_at_rest_needs_the_initial_polarisation_term() -> None:
    r = flat("deka-6tagm")
    m = run(r, 1 / 30, cycles=4).measurement
    late = m.window(300)  # starts 25 s into the first cycle, polarised
    truth = battery_truth(r)
    free = fit_battery(late, Terms(hold="zoh"))
    assert free.tau == pytest.approx(truth["tau"], rel=1e-5)
    assert free.extra["V_c0"] < -0.01  # discharging for 25 s: V_c below zero
    rested = fit_battery(late, Terms(hold="zoh", rested=True))
    assert abs(rested.R_c / truth["R_c"] - 1) > 10 * abs(free.R_c / truth["R_c"] - 1)


def test_measurements_the_regression_cannot_use_are_refused() -> None:
    t = np.arange(50) * 0.1
    with pytest.raises(ConfigError, match="never changes"):
        Measurement(t, np.full(50, 3.0), np.full(50, 12.0))
    with pytest.raises(ConfigError, match="time must increase"):
        Measurement(t[::-1].copy(), np.arange(50.0), np.full(50, 12.0))
    with pytest.raises(ConfigError, match="finite"):
        Measurement(t, np.arange(50.0), np.r_[np.full(49, 12.0), np.nan])
    with pytest.raises(ConfigError, match="at least"):
        Measurement(t[:5], np.arange(5.0), np.full(5, 12.0))
    m = Measurement(t, np.arange(50.0), 12.0 - 0.01 * np.arange(50.0))
    with pytest.raises(ConfigError, match="tau search bounds"):
        fit_battery(m, tau_bounds=(5.0, 1.0))


def test_ultracapacitor_fit_recovers_c_and_r() -> None:
    r = registry.rating("maxwell-pc2500")
    model = registry.model(r)
    unit = ModelUnit(model, model.initial(V_OC=2.0), noise_V=1e-4, seed=2)
    res = run_profile(unit, FREEDOMCAR_50WH.scaled(1 / 400), 0.1, 3, window=(0.0, 2.5))
    f = fit_ultracap(res.measurement, hold="zoh")
    assert f.C == pytest.approx(r.values["C"], rel=0.01)
    assert f.R == pytest.approx(r.values["R"], rel=0.05)
    assert f.V_OC == pytest.approx(2.0, abs=1e-3)
