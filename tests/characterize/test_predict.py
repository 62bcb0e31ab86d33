"""Predicted HIL error from the pi-groups, and which group causes it (thesis Sec. 5.2, 6.3).

The thesis's finding (Sec. 5.2): for the charge-sustaining PAR run pi2 equivalence may be
sufficient; for the charge-depleting EV run pi1 matters too, its error accumulating over the cycle.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from functools import cache
from pathlib import Path

import pytest

from hilmesh.characterize.predict import Prediction, Setup, predict, repeated, sized_storage
from hilmesh.characterize.similar import blend, groups
from hilmesh.cli import main
from hilmesh.components import registry
from hilmesh.demo.chapter5 import INITIAL_OCV, PROTOTYPE, soc_for_ocv
from hilmesh.rig import load_rig
from hilmesh.simhost.host import sized_by_bindings
from hilmesh.similitude.law import ScalingLaw
from hilmesh.vehicle.cycles import load_cycle
from hilmesh.vehicle.presets import load_vehicle
from tests.coordinator.rigs import battery_rig

VEHICLE = {"PAR": "insight", "EV": "ev1"}


def setup_for(config: str, dt: float = 0.05, times: int = 1, **kw: object) -> Setup:
    proto = registry.rating(PROTOTYPE)
    soc = soc_for_ocv(PROTOTYPE, INITIAL_OCV[config])
    params = sized_storage(load_vehicle(VEHICLE[config]), proto, {"SOC": soc})
    cycle = repeated(load_cycle("us06"), times)
    return Setup(params, cycle, dt, {"SOC": soc}, **kw)  # type: ignore[arg-type]


@cache
def prediction(config: str, hardware: str = "odyssey-pc680", times: int = 1) -> Prediction:
    return predict(
        setup_for(config, times=times),
        registry.rating(PROTOTYPE),
        registry.rating(hardware),
        pairs=times == 1,
    )


def effect(p: Prediction, group: str) -> Callable[[str], float]:
    e = next(e for e in p.effects if e.groups == (group,))
    return lambda field: float(getattr(e, field))


def law(hardware: str = "odyssey-pc680") -> ScalingLaw:
    return ScalingLaw(
        registry.spec("battery"),
        registry.rating(PROTOTYPE),
        registry.rating(hardware),
        time_scaling=False,
    )


def test_blends_take_each_group_from_the_side_asked() -> None:
    lw = law()
    refs = {g.name: g for g in groups(lw)}
    assert sorted(refs) == ["pi1", "pi2", "pi6", "pi7"]  # pi7: real time (erratum 18)
    assert refs["pi1"].ratio == pytest.approx(0.3852, abs=1e-4)
    assert refs["pi2"].ratio == pytest.approx(1.7525 / 1.3241, rel=1e-4)
    all_h = blend(lw, {})
    assert all_h.values == pytest.approx(dict(lw.hardware.values), rel=1e-12)
    for name in refs:
        one = blend(lw, {**dict.fromkeys(refs, "P"), name: "H"})
        got = {
            g.name: g for g in groups(ScalingLaw(lw.spec, lw.prototype, one, time_scaling=False))
        }
        for other, ref in refs.items():
            want = ref.hardware if other == name else ref.prototype
            assert got[other].hardware == pytest.approx(want, rel=1e-12), (name, other)
        # The unit keeps the hardware's size: the gains do not change.
        assert ScalingLaw(lw.spec, lw.prototype, one).input_gains == pytest.approx(lw.input_gains)
    half = blend(lw, {"pi2": 0.5})
    assert half.values["R_c"] / half.values["R_int"] == pytest.approx(
        (refs["pi2"].prototype * refs["pi2"].hardware) ** 0.5, rel=1e-12
    )


def test_a_similar_unit_predicts_no_error_and_the_matched_deka_neither() -> None:
    p = prediction("EV")
    assert p.similar.rms_unbiased < 1e-9  # every group from the prototype: dynamic similarity
    deka = predict(
        setup_for("EV", duration=120.0),
        registry.rating(PROTOTYPE),
        registry.rating("deka-6tagm"),
        sensitivity=False,
    )
    assert deka.error.rms_unbiased < 1e-9 and abs(deka.error.bias) < 1e-9


def test_charge_sustaining_run_pi2_dominates() -> None:
    p = prediction("PAR")
    print(f"\nPAR: {json.dumps(p.to_dict()['sensitivity'])}")
    assert p.dominant() == "pi2"
    # Shares are of every part, the model form included (Table 5-2's r^2 0.915): of the
    # pi-mismatch part alone, pi2's is most.
    assert p.form is not None
    pi_part = 1.0 - p.form.share
    assert effect(p, "pi2")("share") > 0.6 * pi_part
    assert effect(p, "pi1")("share") < 0.1 * pi_part
    assert effect(p, "pi6")("rms") < 1e-6  # same V_OC(SOC)/V_nom curve on both sides
    # The thesis's measured 1.063 V (0.3 %) is of the same order as the prediction.
    assert 0.3 < p.error.rms_unbiased < 1.5


def test_charge_depleting_run_pi1_matters_too() -> None:
    par, ev = prediction("PAR"), prediction("EV")
    print(f"\nEV: {json.dumps(ev.to_dict()['sensitivity'])}")
    # pi1's error grows with the charge drawn: six times the PAR run's over one US06 ...
    assert effect(ev, "pi1")("rms") > 4 * effect(par, "pi1")("rms")
    # ... it is the error that accumulates over the cycle (the largest drift of any group) ...
    drifts = {e.groups[0]: abs(e.drift) for e in ev.effects}
    assert max(drifts, key=drifts.__getitem__) == "pi1"
    # ... and over a longer charge-depleting drive it overtakes pi2; the PAR run's does not.
    ev4, par4 = prediction("EV", times=4), prediction("PAR", times=4)
    assert ev4.dominant() == "pi1"
    assert effect(ev4, "pi1")("rms") > 3 * effect(ev, "pi1")("rms")
    assert par4.dominant() == "pi2"
    # How close must the groups be: tighter for pi1 in EV than in PAR.
    ev_pi1 = ev.allowed(next(e for e in ev.effects if e.groups == ("pi1",)))
    par_pi1 = par.allowed(next(e for e in par.effects if e.groups == ("pi1",)))
    assert ev_pi1 is not None and par_pi1 is not None
    assert ev_pi1[1] < par_pi1[1]


def test_groups_add_up_except_through_the_time_group() -> None:
    p = prediction("EV")
    inter = {e.groups: e.interaction for e in p.pairs}
    assert inter[("pi1", "pi2")] < 1e-6 * p.error.rms_unbiased  # linear model: superposition
    assert inter[("pi2", "pi7")] > 0.01 * p.error.rms_unbiased


def test_coarse_step_and_either_loop_agree() -> None:
    fine = predict(
        setup_for("EV", dt=0.01, duration=200.0),
        registry.rating(PROTOTYPE),
        registry.rating("odyssey-pc680"),
        sensitivity=False,
    )
    for kw in ({"dt": 0.05}, {"dt": 0.01, "loop": "hardware"}):
        other = predict(
            setup_for("EV", duration=200.0, **kw),
            registry.rating(PROTOTYPE),
            registry.rating("odyssey-pc680"),
            sensitivity=False,
        )
        assert other.error.rms_unbiased == pytest.approx(fine.error.rms_unbiased, rel=0.03), kw


def test_storage_is_sized_as_the_sim_host_sizes_it(tmp_path: Path) -> None:
    rig = load_rig(battery_rig(tmp_path, "tcp/127.0.0.1:1", hardware="odyssey-pc680", soc=0.43))
    params = load_vehicle(rig.vehicle)
    ours = sized_storage(params, registry.rating(PROTOTYPE), {"SOC": 0.43})
    assert ours == sized_by_bindings(params, rig)


def test_similarity_command(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["similarity", PROTOTYPE, "odyssey-pc680", "--vehicle", "insight", "--duration", "60"]
    assert main([*argv, "--json", "--no-pairs"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["initial_ocv_v"] == 372.5
    assert out["initial"]["SOC"] == pytest.approx(soc_for_ocv(PROTOTYPE, 372.5))
    assert {e["group"] for e in out["sensitivity"]} == {"pi1", "pi2", "pi6", "pi7"}
    assert out["duration"] == pytest.approx(60.0)
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "predicted error" in text and "dominant group: pi2" in text
    assert main(["similarity", PROTOTYPE, "maxwell-pc2500"]) == 2
    assert "expected a 'battery' one" in capsys.readouterr().err
    assert main([*argv, "--dt", "0"]) == 2
    assert main([*argv, "--repeat", "0"]) == 2
