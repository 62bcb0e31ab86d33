"""The model form at the run's own currents (hilmesh.characterize.formrun) on synthetic pairs with
known answers: a battery whose resistance grows with current (an extra drop k*I*|I| beside its
own 1-RC rating), the form it predicts, how it grows with the cycle's current, and the
characterisation that cannot reach the cycle's currents."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from hilmesh.characterize import formrun as fr
from hilmesh.characterize.predict import predict
from hilmesh.characterize.report import text_report
from hilmesh.components import registry
from hilmesh.demo.chapter5 import PROTOTYPE
from hilmesh.plants import PlantTrip
from tests.characterize.test_predict import setup_for

K = 2e-5  # V/A^2 per battery: the extra drop of the synthetic battery, k*I*|I|


class Quadratic:
    """A rating's own 1-RC model with a current-dependent resistance R(I) = R + K*|I| on top:
    the part of its voltage no 1-RC reading can follow, known exactly."""

    def __init__(self, model: Any, k: float = K, trip_above: float = math.inf) -> None:
        self.model, self.k, self.trip_above = model, k, trip_above
        self.started_at: float | None = None

    def initial(self, V_rest: float) -> Any:
        self.started_at = V_rest
        for soc in np.linspace(0.0, 1.0, 2001):  # the SOC whose rest voltage is V_rest
            s = self.model.initial(SOC=float(soc))
            if self.model.step(s, {"I": 0.0}, 0.0)[1]["V"] >= V_rest:
                return s
        return s

    def step(self, state: Any, inputs: dict[str, float], dt: float) -> tuple[Any, dict[str, float]]:
        i = inputs["I"]
        if abs(i) > self.trip_above:
            raise PlantTrip(f"synthetic: cannot take {i:.4g} A")
        state, out = self.model.step(state, inputs, dt)
        return state, {"V": out["V"] - self.k * i * abs(i)}


def deka() -> Any:
    return registry.model(registry.rating("deka-6tagm"))


def test_the_form_at_the_run_currents_is_the_known_extra_drop() -> None:
    model = deka()
    rng = np.random.default_rng(3)
    current = np.repeat(rng.normal(0.0, 40.0, 300), 10)  # held 1 s at dt 0.1 s
    start = model.initial(SOC=0.6)
    run = fr.form_at_run(Quadratic(model), model, start, current, 0.1, 30.0, "synthetic")
    want = -K * current * np.abs(current) * 30.0
    assert run.done == run.steps == len(current) and run.stopped is None
    np.testing.assert_allclose(run.trace, want, rtol=1e-9, atol=1e-12)
    assert run.rms == pytest.approx(float(np.std(want)), rel=1e-9)
    assert run.current_peak_a == pytest.approx(float(np.max(np.abs(current))))


def test_a_finer_run_is_characterised_at_form_dt_on_its_block_mean_current() -> None:
    model = deka()
    current = np.repeat([10.0, 80.0, -30.0, 0.0], 50)  # 0.01 s steps, 0.5 s each
    run = fr.form_at_run(Quadratic(model), model, model.initial(SOC=0.6), current, 0.01, 1.0, "s")
    assert run.dt == pytest.approx(fr.FORM_DT)
    blocks = fr.block_mean(current, 10)
    assert len(blocks) == 20 and blocks[0] == 10.0
    np.testing.assert_allclose(run.trace, np.repeat(-K * blocks * np.abs(blocks), 10), atol=1e-12)


def test_the_form_grows_with_the_cycle_current_as_the_resistance_does() -> None:
    """A linear reading grows in proportion to the current; this battery's misfit grows as the
    square of it, and the estimate at the run's currents follows."""
    model = deka()
    current = np.repeat(np.sin(np.linspace(0, 20, 200)) * 50.0, 5)
    rms = []
    for scale in (1.0, 2.0, 4.0):
        run = fr.form_at_run(
            Quadratic(model), model, model.initial(SOC=0.6), scale * current, 0.1, 30.0, "s"
        )
        rms.append(run.rms)
    assert rms[1] / rms[0] == pytest.approx(4.0, rel=1e-6)
    assert rms[2] / rms[1] == pytest.approx(4.0, rel=1e-6)


def test_the_prediction_adds_the_form_trace_to_the_pi_mismatch_and_grows_with_the_cycle() -> None:
    """The matched Deka (no pi-mismatch, current gain 1) on the synthetic battery: the whole
    prediction is the extra drop at the hardware's own current, rescaled x30; the EV's larger
    current gives a larger one (here the linear reading of r^2 would grow by the RMS ratio
    only)."""
    proto, hw = registry.rating(PROTOTYPE), registry.rating("deka-6tagm")
    out = {}
    for config in ("PAR", "EV"):
        setup = setup_for(config, duration=60.0, window=False)
        pred = predict(setup, proto, hw, pairs=False, plant=(Quadratic(deka()), "synthetic"))
        assert pred.form_run is not None and pred.form is not None
        i = pred.trace.inputs["I"]  # gain 1 for the matched battery (n 1 to 30: volts x30)
        want = float(np.std(-K * i * np.abs(i) * 30.0))
        assert pred.error.rms_unbiased < 1e-9
        assert pred.form_run.rms == pytest.approx(want, rel=1e-3)
        assert pred.total_rms == pytest.approx(want, rel=1e-3)
        assert pred.form.share == pytest.approx(1.0, abs=1e-6)
        out[config] = (pred.total_rms, float(np.sqrt(np.mean(i * i))))
    (par, i_par), (ev, i_ev) = out["PAR"], out["EV"]
    assert ev / par > 1.5 * i_ev / i_par  # faster than in proportion to the RMS current


def test_the_prediction_is_the_rms_of_the_summed_traces_not_their_quadrature() -> None:
    setup = setup_for("PAR", duration=60.0, window=False)
    proto, hw = registry.rating(PROTOTYPE), registry.rating("odyssey-pc680")
    model = registry.model(hw)
    pred = predict(setup, proto, hw, pairs=False, plant=(Quadratic(model), "synthetic"))
    assert pred.form_run is not None and pred.form is not None
    summed = float(np.std(pred.trace.error + pred.form_run.trace))
    assert pred.total_rms == pytest.approx(summed, rel=1e-12)
    assert pred.quadrature_rms == pytest.approx(math.hypot(pred.error.rms_unbiased, pred.form.rms))
    d = pred.to_dict()
    assert d["form"]["method"] == "run" and d["form"]["source"] == "synthetic"
    assert d["total_rms_v"] == pred.total_rms and d["lower_bound"] is False
    assert d["form"]["linear"]["method"] == "r2"  # the r^2 reading beside, for comparison
    text = text_report(d, 372.5)
    assert "model form at this run's currents" in text and "lower bound" not in text


def test_a_characterisation_beyond_the_batterys_reach_is_said_and_makes_a_lower_bound() -> None:
    setup = setup_for("EV", duration=60.0, window=False)
    proto, hw = registry.rating(PROTOTYPE), registry.rating("deka-6tagm")
    plant = Quadratic(deka(), trip_above=150.0)
    pred = predict(setup, proto, hw, pairs=False, plant=(plant, "synthetic"))
    run = pred.form_run
    assert run is not None and run.lower_bound and 0 < run.done < run.steps
    assert "cannot take" in (run.stopped or "")
    assert np.all(run.trace[run.done :] == 0.0)
    assert pred.lower_bound
    text = text_report(pred.to_dict(), 374.0)
    lines = [ln for ln in text.splitlines() if "cannot be made at the cycle's currents" in ln]
    assert len(lines) == 1
    assert "at least" in text and "(a lower bound)" in text


def test_a_current_beyond_the_ratings_limits_stops_the_characterisation_there() -> None:
    model = deka()
    current = np.array([10.0, 50.0, 500.0, 20.0])
    assert fr.beyond(current, (-100.0, 200.0)) == 2
    assert fr.beyond(current, None) is None
    run = fr.form_at_run(
        Quadratic(model), model, model.initial(SOC=0.6), current, 0.1, 1.0, "s", (-100.0, 200.0)
    )
    assert (
        run.done == 2
        and run.lower_bound
        and "outside the rating's current limits" in (run.stopped or "")
    )


def test_the_r2_reading_stays_where_asked_and_none_drops_the_form() -> None:
    setup = setup_for("PAR", duration=30.0, window=False)
    proto, hw = registry.rating(PROTOTYPE), registry.rating("odyssey-pc680")
    plant = (Quadratic(registry.model(hw)), "synthetic")
    r2 = predict(setup, proto, hw, sensitivity=False, form="r2", plant=plant)
    assert r2.form_run is None and r2.floor is not None and not r2.lower_bound
    assert r2.total_rms == pytest.approx(math.hypot(r2.error.rms_unbiased, r2.floor.rms))
    none = predict(setup, proto, hw, sensitivity=False, form="none", plant=plant)
    assert none.form is None and none.total_rms == pytest.approx(none.error.rms_unbiased)
    with pytest.raises(ValueError, match="form must be one of"):
        predict(setup, proto, hw, sensitivity=False, form="bogus")  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_odyssey_stand_in_departs_from_its_rating_far_beyond_the_linear_floor_in_the_ev() -> (
    None
):
    """The fitted stand-in at the EV run's currents (its first 120 s): the form at the run's
    currents is several times the r^2 reading, which carried the profile's residual linearly."""
    pytest.importorskip("pybamm")
    setup = setup_for("EV", duration=120.0)
    proto, hw = registry.rating(PROTOTYPE), registry.rating("odyssey-pc680-fitted")
    pred = predict(setup, proto, hw, sensitivity=False)
    assert pred.form_run is not None and pred.floor is not None
    assert "stand-in" in pred.form_run.source and not pred.lower_bound
    assert pred.form_run.rms > 3.0 * pred.floor.rms, (pred.form_run.rms, pred.floor.rms)


def test_only_a_rating_characterised_on_a_shipped_stand_in_has_a_plant_at_hand() -> None:
    """A printed rating's hardware is a real battery (not here): its form stays the r^2
    reading; `NAME-fitted` was measured on NAME's stand-in, which then stands for it."""
    assert fr.hardware_plant(registry.rating("deka-6tagm")) is None
    assert fr.hardware_plant(registry.rating(PROTOTYPE)) is None
