"""Characterise the electrochemical plant as the thesis characterised its batteries, then predict
with the 1-RC rating it gives: the round trip from plant to rating file to HIL prediction.

The packaged `*-loqs` ratings (Sulzer's cell scaled by capacity alone, the `loqs` form) were
written by `hilmesh characterize` on a sim:// station with `plant=pybamm&model=loqs`; the same
profile run here in-process (the station's sim:// driver steps the plant exactly as ModelUnit
does) must give them again. The prediction is then checked against
the plant itself standing in as hardware: where the 1-RC form cannot follow it (a resistance
that falls with current), the prediction falls short, more so in the charge-depleting EV run.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybamm")

from hilmesh.characterize.fit import BatteryFit, Terms, fit_battery
from hilmesh.characterize.measure import ModelUnit, run_profile
from hilmesh.characterize.measurement import Measurement
from hilmesh.characterize.profile import FREEDOMCAR_50WH
from hilmesh.characterize.simulate import Predictor, Setup, sized_storage
from hilmesh.components import registry
from hilmesh.demo.chapter5 import INITIAL_OCV, PROTOTYPE, soc_for_ocv
from hilmesh.plants import plant_model
from hilmesh.similitude.load import envelope
from hilmesh.vehicle.cycles import load_cycle
from hilmesh.vehicle.presets import load_vehicle

SCALE = {"odyssey-pc680": 1 / 60, "deka-6tagm": 1 / 30}  # the thesis's divisors (Sec. 5.1.1)


def characterise(name: str) -> tuple[BatteryFit, np.ndarray, np.ndarray]:
    """The packaged procedure: SOC 0.5, FreedomCar at the thesis's divisor, 10 cycles of 0.1 s
    samples, the station's window and resistance hint; the fit with the charge term, tau <= 60 s.
    Returns the fit and the log's current and voltage."""
    rating = registry.rating(name)
    plant = plant_model(rating, "pybamm", "loqs")
    win = envelope(rating)
    run = run_profile(
        ModelUnit(plant, plant.initial(SOC=0.5)),
        FREEDOMCAR_50WH.scaled(SCALE[name]),
        0.1,
        10,
        rest=5.0,
        window=win["V"],
        r_hint=rating.values["n_cells"] * rating.values["R_int"],
        current_window=win["I"],
    )
    m = run.measurement
    return fit_battery(m, Terms(charge=True), tau_bounds=(0.05, 60.0)), m.I, m.V


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", ["odyssey-pc680", "deka-6tagm"])
def test_the_packaged_rating_is_what_characterising_the_plant_gives(name: str) -> None:
    fit, current, volts = characterise(name)
    packaged = registry.rating(f"{name}-loqs")
    cell = fit.per_cell(6)
    for p in ("V_OC", "R_c", "R_int", "tau"):
        assert packaged.values[p] == pytest.approx(cell[p], rel=1e-4), p
        lo, hi = fit.ci[p]
        assert lo is not None and hi is not None and lo < fit.to_dict(6)[p] < hi
    assert 0.9 < fit.r2 < 0.99  # a good but imperfect 1-RC reading, as Table 5-2's 0.915 / 0.980
    # The thesis's own procedure (no charge term, tau free) gives no valid 1-RC battery here.
    plain = fit_battery(fit_input(current, volts))
    assert plain.R_c < 0 or plain.tau > 250.0, (plain.R_c, plain.tau)
    # Round trip through the rating file: its Model under the logged current gives the log back,
    # less well than the fit (the file cannot carry the fitted drift term dV_OC/dq, which on
    # this plant stands for more than the SOC drift: Odyssey 0.85 against the fit's 0.936).
    model = registry.model(packaged)
    state = model.initial(SOC=0.5)
    v = np.empty(len(current))
    for k, i in enumerate(current):
        state, out = model.step(state, {"I": float(i)}, 0.1)
        v[k] = out["V"]
    d = volts - v
    r2 = 1.0 - float(np.sum((d - d.mean()) ** 2)) / float(np.sum((volts - volts.mean()) ** 2))
    print(f"\n{name}: fit r2 {fit.r2:.4f}, the rating file's model on the same log r2 {r2:.4f}")
    assert 0.8 < r2 < fit.r2, (r2, fit.r2)


def fit_input(current: np.ndarray, volts: np.ndarray) -> Measurement:
    return Measurement(np.arange(len(current)) * 0.1, current, volts, "plant")


def hil_errors(config: str, hardware: str, seconds: float) -> dict[str, float]:
    """The Predictor's run (prototype in the vehicle's loop) with the characterised rating, and the
    plant driven by the same scaled current from the rest voltage its Table 5-2 rating has at the
    prototype's SOC: bias-removed RMS errors against the prototype, and plant against 1-RC."""
    proto = registry.rating(PROTOTYPE)
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV[config])
    vehicle = {"PAR": "insight", "EV": "ev1"}[config]
    params = sized_storage(load_vehicle(vehicle), proto, {"SOC": soc})
    setup = Setup(
        params, load_cycle("us06"), dt=0.05, initial={"SOC": soc}, duration=seconds, window=False
    )
    predictor = Predictor(setup, proto)
    rating = registry.rating(f"{hardware}-loqs")
    trace = predictor.simulate(rating)
    law = predictor.law(rating)
    g_i, g_v = float(law.input_gains["I"]), float(law.output_gains["V"])
    table = registry.model(registry.rating(hardware))
    plant = plant_model(registry.rating(hardware), "pybamm", "loqs")
    state = plant.initial(V_rest=table.n_cells * table.V_OC(soc))  # type: ignore[attr-defined]
    v = np.empty(len(trace.t))
    for k, i in enumerate(trace.current):
        state, out = plant.step(state, {"I": float(i) * g_i}, setup.dt)
        v[k] = out["V"] * g_v

    def rms(d: np.ndarray) -> float:
        return float(np.sqrt(np.mean((d - d.mean()) ** 2)))

    return {
        "measured": rms(v - trace.prototype["V"]),
        "predicted": rms(trace.error),
        "form": rms(v - trace.hardware["V"]),  # the plant against its own 1-RC reading
    }


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_the_prediction_falls_short_where_the_1rc_form_cannot_follow_the_plant() -> None:
    # The first 100 s of US06 (its first highway burst) show it as the whole 300 s did: PAR
    # predicted/measured 0.47 and EV 0.34 (0.52 and 0.33 over 300 s), EV form 9.5 V > 4.1 V.
    par = hil_errors("PAR", "odyssey-pc680", 100.0)
    ev = hil_errors("EV", "odyssey-pc680", 100.0)
    for e in (par, ev):
        assert 0.0 < e["predicted"] < e["measured"], e
    # Charge depleting at up to ~4 C asks more of the linear reading than charge sustaining...
    assert ev["predicted"] / ev["measured"] < par["predicted"] / par["measured"], (par, ev)
    # ...and the shortfall is the model's form: the plant departs from its own 1-RC rating by
    # more than the rating departs from the prototype (its groups' mismatch).
    assert ev["form"] > ev["predicted"], ev
