"""The model-form floor (hilmesh.characterize.floor) and its place in the prediction, on
synthetic pairs with known answers: a purely ohmic battery whose residual is exact, a matched
pair whose whole predicted error is the floor, and the parts adding up in quadrature."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hilmesh.characterize import floor as fl
from hilmesh.characterize.measure import ModelUnit, run_profile
from hilmesh.characterize.predict import predict
from hilmesh.characterize.profile import FREEDOMCAR_50WH
from hilmesh.components import registry
from hilmesh.demo.chapter5 import PROTOTYPE
from hilmesh.similitude.spec import Rating
from tests.characterize.test_predict import setup_for


def ohmic() -> Rating:
    """odyssey-pc680 with a flat V_OC and no polarisation branch: V = V_OC - n*R_int*I."""
    r = registry.rating("odyssey-pc680")
    return dataclasses.replace(r, tables={}, values={**r.values, "R_c": 1e-12})


def test_the_residual_of_an_ohmic_battery_is_its_voltage_spread_times_the_r2_factor() -> None:
    rating = ohmic()
    c = fl.Characterisation(rating.name, 0.9, 1 / 60, "synthetic")
    res, i_rms = fl.residual(rating, c)
    model = registry.model(rating)
    m = run_profile(
        ModelUnit(model, model.initial(SOC=0.5)),
        FREEDOMCAR_50WH.scaled(1 / 60),
        0.1,
        fl.CYCLES,
        auto_scale=False,
    ).measurement
    n_r = rating.values["n_cells"] * rating.values["R_int"]
    assert res == pytest.approx(n_r * float(np.std(m.I)) / 3.0, rel=2e-3)  # sqrt(0.1/0.9) = 1/3
    assert i_rms == pytest.approx(float(np.sqrt(np.mean(m.I**2))), rel=1e-9)
    f = fl.Floor(c, res, i_rms, 2 * i_rms, 30.0)
    assert f.rms == pytest.approx(60.0 * res)  # twice the current, thirty times the volts


def test_the_recorded_characterisations_are_found_by_rating() -> None:
    thesis = fl.characterisation(registry.rating("odyssey-pc680"))
    assert thesis is not None and thesis.r2 == 0.915 and thesis.scale == pytest.approx(1 / 60)
    fitted = fl.characterisation(registry.rating("deka-6tagm-fitted"))
    assert fitted is not None and 0.99 < fitted.r2 < 1.0 and fitted.scale == pytest.approx(1 / 30)
    assert fl.characterisation(registry.rating(PROTOTYPE)) is None
    assert fl.characterisation(registry.rating("maxwell-pc2500")) is None


def test_a_matched_pair_predicts_its_floor_alone_and_the_parts_add_in_quadrature(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    known = {"deka-6tagm": 0.98, "odyssey-pc680": 0.915}

    def recorded(rating):  # type: ignore[no-untyped-def]
        r2 = known.get(rating.name)
        return None if r2 is None else fl.Characterisation(rating.name, r2, 1 / 30, "synthetic")

    monkeypatch.setattr(fl, "characterisation", recorded)
    setup = setup_for("PAR", duration=60.0)
    proto = registry.rating(PROTOTYPE)
    deka = predict(setup, proto, registry.rating("deka-6tagm"), pairs=False)
    assert deka.error.rms_unbiased < 1e-9  # matched: no pi-mismatch at all
    assert deka.floor is not None and deka.form is not None
    current = deka.trace.inputs["I"]  # the Deka carries the prototype's current (gain 1)
    assert deka.floor.current_run_a == pytest.approx(float(np.sqrt(np.mean(current**2))))
    table_5_2 = registry.rating("deka-6tagm")
    res, i_char = fl.residual(table_5_2, recorded(table_5_2))
    want = res / i_char * deka.floor.current_run_a * 30.0
    assert deka.total_rms == pytest.approx(want, rel=1e-9)
    assert deka.form.share == pytest.approx(1.0, abs=1e-6)
    ody = predict(setup, proto, registry.rating("odyssey-pc680"), pairs=False)
    assert ody.form is not None and ody.floor is not None
    assert ody.floor.current_run_a == pytest.approx(0.3589 * deka.floor.current_run_a, rel=2e-3)
    assert ody.total_rms == pytest.approx(math.hypot(ody.error.rms_unbiased, ody.form.rms))
    shares = [e.share for e in ody.effects] + [ody.form.share]
    shares += [ody.window.share] if ody.window is not None else []
    assert sum(shares) == pytest.approx(1.0)
    text = ody.to_dict()
    assert text["form"]["r2"] == 0.915 and text["total_rms_v"] == ody.total_rms
