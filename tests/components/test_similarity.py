"""Dynamic similarity: matched characteristic groups give identical rescaled traces.

For each kind, a hardware rating is built from a prototype rating so that every characteristic
group (the ScalingLaw's Similarity) matches while the sizes differ. The prototype model is
driven by a signal, the hardware model by the scaled signal with dt_H = dt_P * time_factor;
the rescaled hardware outputs and states must equal the prototype's to 1e-9 (relative to the
signal's peak). The converse runs unmatched pairs and shows the traces then differ.
"""

from __future__ import annotations

import math

import pytest

from hilmesh.components import registry
from hilmesh.similitude.law import ScalingLaw
from tests.components.pairs import derive, run_pair, sampled

TOL = 1e-9
DT = 0.01  # prototype step (s)


def current_profile(mean: float, amp: float):
    """A power-assist-like current: two sines, a regen square wave and a mean drain (A)."""

    def f(t: float) -> dict[str, float]:
        square = 1.0 if math.sin(2 * math.pi * t / 31.0) > 0 else -1.0
        i = mean + amp * (
            0.6 * math.sin(2 * math.pi * t / 11.3)
            + 0.3 * math.sin(2 * math.pi * t / 2.7)
            + 0.4 * square
        )
        return {"I": i}

    return f


def law_for(kind: str, prototype, hardware) -> ScalingLaw:
    return ScalingLaw(registry.spec(kind), prototype, hardware)


def check_matched(kind, prototype, hardware, inputs, initial=None):
    law = law_for(kind, prototype, hardware)
    assert law.similarity.similar, law.similarity.to_list()
    traces = run_pair(law, registry.model(prototype), registry.model(hardware), inputs, DT, initial)
    names = (*law.spec.outputs, *law.spec.names("state"))
    worst = {n: traces.worst_relative(n) for n in names}
    print(
        f"{kind}: {prototype.name} vs {hardware.name}, time factor {law.time_factor:.4f}, "
        f"worst relative error {worst}"
    )
    for n in names:
        assert worst[n] <= TOL, (n, worst[n])
    return law, traces


# ------------------------------------------------------------------------------- battery


def scaled_battery(base, a=2.7, b=0.11, c=1.05, n_cells=6):
    """R x a, Q x b, voltages x c and tau chosen so that pi1 = Q*R_int/(tau*V_nom) holds."""
    return derive(
        base,
        f"{base.name}-similar",
        {"R_int": a, "R_c": a, "Q": b, "V_OC": c, "V_nom": c, "tau": a * b / c},
        n_cells=n_cells,
    )


def test_battery_lead_acid_pack_and_scaled_battery_agree():
    proto = registry.rating("deka-6tagm-pack30")
    hw = scaled_battery(proto)
    law, tr = check_matched(
        "battery", proto, hw, sampled(30_000, DT, current_profile(40.0, 120.0)), {"SOC": 0.7}
    )
    assert law.time_factor == pytest.approx(2.7 * 0.11 / 1.05)
    assert law.input_gains["I"] == pytest.approx(1.05 / 2.7)
    assert law.output_gains["V"] == pytest.approx(180 / (6 * 1.05))
    # The run crossed V_OC(SOC) knots and moved V_c both ways: not a trivial agreement.
    assert min(tr.prototype["SOC"]) < 0.69
    assert min(tr.prototype["V_c"]) < 0 < max(tr.prototype["V_c"])


def test_battery_nimh_packs_with_soc_dependent_r_c_agree():
    """The shipped 6 Ah and 12.5 Ah NiMH packs are built matched (ADVISOR R ~ 1/capacity)."""
    proto = registry.rating("nimh-6ah-120")
    hw = registry.rating("nimh-12p5ah-120")
    _, tr = check_matched(
        "battery", proto, hw, sampled(20_000, DT, current_profile(15.0, 25.0)), {"SOC": 0.8}
    )
    assert max(tr.prototype["SOC"]) - min(tr.prototype["SOC"]) > 0.1  # several table knots


def test_battery_scaled_nimh_with_different_cell_count_agrees():
    proto = registry.rating("nimh-6ah-120")
    hw = scaled_battery(proto, a=0.37, b=3.1, c=0.93, n_cells=11)
    check_matched(
        "battery", proto, hw, sampled(20_000, DT, current_profile(10.0, 30.0)), {"SOC": 0.55}
    )


def test_battery_empty_pack_clamps_alike():
    """Driving both into SOC = 0 keeps them similar (the clamp is on a dimensionless state)."""
    proto = registry.rating("deka-6tagm-pack30")
    hw = scaled_battery(proto)
    _, tr = check_matched(
        "battery", proto, hw, sampled(6_000, DT, lambda t: {"I": 400.0}), {"SOC": 0.05}
    )
    assert tr.prototype["SOC"][-1] == 0.0


# ------------------------------------------------------------------------------ ultracap


def test_ultracap_scaled_pack_agrees_including_saturation():
    cell = registry.rating("maxwell-pc2500")
    proto = derive(cell, "pc2500-x144", n_cells=144)
    hw = derive(cell, "small-cap", {"C": 0.3, "R": 2.0, "V_max": 0.9}, n_cells=3)

    def f(t: float) -> dict[str, float]:
        return {"I": 150.0 * math.sin(2 * math.pi * t / 40.0) - 60.0 + 400.0 * (t % 9 < 0.5)}

    law, tr = check_matched("ultracap", proto, hw, sampled(12_000, DT, f))
    assert law.time_factor == pytest.approx(0.6)
    v_top = 144 * cell.values["V_max"]
    assert max(tr.prototype["V"]) == pytest.approx(v_top)  # the pack hit its saturation


# --------------------------------------------------------------------------------- motor


def motor_inputs(n: int) -> list[dict[str, float]]:
    """Sweeps through unsaturated, torque-limited, power-limited, stall and V = 0 points."""
    out = []
    for i in range(n):
        t = i * DT
        out.append(
            {
                "V": 0.0 if i % 97 == 0 else 250.0 + 40.0 * math.sin(t),
                "Omega": 0.0 if i % 89 == 0 else 600.0 * abs(math.sin(0.05 * t)),
                "theta": math.sin(0.3 * t),
            }
        )
    return out


def test_motor_prius_and_induction_differ_only_in_their_shape():
    """The three parameters of Eqs. 2.1-2.2 all repeat, so what is left to differ is the shape:
    a PM machine and an induction machine are not one machine at two sizes."""
    proto = registry.rating("prius-pm-30kw")
    hw = registry.rating("induction-35kw")
    law = law_for("motor", proto, hw)
    assert {e.variable for e in law.similarity.unmatched} == {"chi", "k_bd", "k_cu", "k_fe"}
    tr = run_pair(law, registry.model(proto), registry.model(hw), motor_inputs(20_000), DT)
    assert tr.rms("T") > 1.0 and tr.rms("I") > 1.0
    same = derive(hw, "induction-with-pm-shape", **{k: proto.values[k] for k in SHAPE})
    _, tr = check_matched("motor", proto, same, motor_inputs(20_000))
    assert max(abs(v) for v in tr.prototype["T"]) == pytest.approx(305.0)  # torque limit reached


SHAPE = ("chi", "k_bd", "k_cu", "k_fe")


def test_motor_derived_rating_agrees():
    proto = registry.rating("prius-pm-30kw")
    hw = derive(proto, "prius-small", {"I_max": 0.07, "P_max": 0.02, "T_max": 0.05})
    check_matched("motor", proto, hw, motor_inputs(5_000))


# -------------------------------------------------------------------------------- engine


def engine_inputs(n: int, omega_max: float) -> list[dict[str, float]]:
    return [
        {
            "omega": omega_max * (0.5 + 0.5 * math.sin(0.07 * i * DT)),
            "theta_cmd": 0.5 + 0.6 * math.sin(0.9 * i * DT),  # also beyond [0, 1]
        }
        for i in range(n)
    ]


def test_engine_toyota_and_ford_differ_in_their_full_load_curves():
    """Each engine's full-load curve peaks where its own does (P1, P2 from its published peak):
    the 4-cylinder and the V6 are not one engine at two sizes; with one curve they would be."""
    proto = registry.rating("toyota-1p8l-90kw")
    hw = registry.rating("ford-4p0l-120kw")
    law = law_for("engine", proto, hw)
    assert {e.variable for e in law.similarity.unmatched} == {"P1", "P2"}
    tr = run_pair(law, registry.model(proto), registry.model(hw), engine_inputs(10_000, 700.0), DT)
    assert tr.rms("T") > 1.0
    same = derive(hw, "ford-with-toyota-curve", P1=proto.values["P1"], P2=proto.values["P2"])
    check_matched("engine", proto, same, engine_inputs(10_000, 700.0))


def test_engine_derived_rating_agrees():
    proto = registry.rating("ford-4p0l-120kw")
    hw = derive(proto, "ford-small", {"P_max": 0.1, "omega_Pmax": 1.7})
    check_matched("engine", proto, hw, engine_inputs(5_000, 500.0))


# ------------------------------------------------------------------------------ fuelcell


def scaled_fuelcell(base, a=0.08, m=0.09, k=0.5):
    """Powers x a, flows x m, every time constant x k; flow maps scaled on both axes."""
    return derive(
        base,
        f"{base.name}-similar",
        {"P_max_c": a, "P_max_h": a, "mdot_max": m, "tau": k, "tau_h": k, "tau_c": k},
        table_x={"mdot_c": a, "mdot_h": a},
        table_y={"mdot_c": m, "mdot_h": m},
    )


def fuelcell_inputs(n: int, p_max: float) -> list[dict[str, float]]:
    return [
        {"P_ref": p_max * (0.6 + 0.5 * math.sin(0.02 * i * DT) + 0.2 * math.sin(0.8 * i * DT))}
        for i in range(n)
    ]


def test_fuelcell_scaled_stack_agrees_through_warm_up():
    proto = registry.rating("anl-pem-50kw")
    hw = scaled_fuelcell(proto)
    law, tr = check_matched("fuelcell", proto, hw, fuelcell_inputs(60_000, 50e3))
    assert law.time_factor == pytest.approx(0.5)
    assert max(tr.prototype["T"]) > 0.3  # warmed well up over the run (T starts at 0)


# ------------------------------------------------------------------------------ converse


def test_unmatched_batteries_differ_odyssey_vs_deka_for_the_30_deka_pack():
    """Thesis ch. 5: the Deka battery is similar to the 30-Deka pack, the Odyssey is not."""
    proto = registry.rating("deka-6tagm-pack30")
    inputs = sampled(30_000, DT, current_profile(20.0, 100.0))
    rms = {}
    for name in ("deka-6tagm", "odyssey-pc680"):
        hw = registry.rating(name)
        law = law_for("battery", proto, hw)
        for scaled_time in (True, False):
            tr = run_pair(
                law,
                registry.model(proto),
                registry.model(hw),
                inputs,
                DT,
                {"SOC": 0.6},
                time_factor=None if scaled_time else 1.0,
            )
            rms[name, scaled_time] = (tr.rms("V"), tr.rms("V", remove_bias=True))
        print(
            f"{name} as hardware: pi1/pi2 matched={law.similarity.similar}, "
            f"V RMS error {rms[name, True][0]:.4f} V (bias removed {rms[name, True][1]:.4f} V) "
            f"with time factor {law.time_factor:.3f}; "
            f"{rms[name, False][0]:.4f} V ({rms[name, False][1]:.4f} V) in real time"
        )
    assert law_for("battery", proto, registry.rating("deka-6tagm")).similarity.similar
    assert not law_for("battery", proto, registry.rating("odyssey-pc680")).similarity.similar
    assert rms["deka-6tagm", True][0] < 1e-9 * 375
    assert rms["odyssey-pc680", True][0] > 0.1  # volts on a ~375 V pack
    assert rms["odyssey-pc680", True][1] > 0.1


def test_unmatched_engine_diesel_coefficients_differ():
    """Thesis Sec. 4.2: a spark-ignition engine cannot predict a diesel (P1, P2 differ)."""
    proto = registry.rating("toyota-1p8l-90kw")
    hw = derive(registry.rating("ford-4p0l-120kw"), "ford-as-diesel", P1=0.6, P2=1.4)
    law = law_for("engine", proto, hw)
    assert not law.similarity.similar
    tr = run_pair(law, registry.model(proto), registry.model(hw), engine_inputs(5_000, 700.0), DT)
    print(f"engine SI prototype vs CI-coefficient hardware: T RMS error {tr.rms('T'):.2f} N*m")
    assert tr.rms("T") > 1.0


def test_unmatched_fuelcell_time_constant_differs():
    proto = registry.rating("anl-pem-50kw")
    hw = derive(scaled_fuelcell(proto), "slow-warm-up", {"tau_h": 2.0})
    law = law_for("fuelcell", proto, hw)
    assert not law.similarity.similar
    tr = run_pair(law, registry.model(proto), registry.model(hw), fuelcell_inputs(60_000, 50e3), DT)
    print(
        f"fuel cell with tau_h/tau doubled: T RMS error {tr.rms('T'):.4f}, "
        f"P RMS error {tr.rms('P'):.1f} W"
    )
    assert tr.rms("T") > 0.01
