"""The vehicle step: road-load physics, energy balance, strategies, the closed loop, cost."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pytest

from hilmesh.components import registry
from hilmesh.vehicle.cycles import Cycle, cycle_names, load_cycle
from hilmesh.vehicle.powertrain import VehicleSim
from hilmesh.vehicle.presets import load_vehicle, vehicle_names
from hilmesh.vehicle.roadload import road_power

DT = 0.01
STEP_COST_STEPS = 12000  # the first 120 s of a cycle: its per-step cost, best of three


def _steady(tmp_path: Path, kmh: float, hold: float = 60.0) -> Cycle:
    """Ramp to kmh in 20 s, hold, stop: a user cycle for steady-state checks."""
    v = kmh / 3.6
    p = tmp_path / "steady.csv"
    p.write_text(f"cycSecs,cycMps\n0,0\n20,{v}\n{20 + hold},{v}\n{40 + hold},0\n")
    return load_cycle(p)


def test_ev1_steady_100_kmh_matches_hand_calculation(tmp_path: Path) -> None:
    # Hand calculation from the preset's figures (ev1.toml), independent of roadload.py.
    m = 2970 * 0.45359237 + 80  # kg, curb + driver
    v = 100 / 3.6
    rolling = m * 9.81 * 0.005 * v
    aero = 0.5 * 1.2 * 0.19 * 1.8 * v**3
    hand = rolling + aero
    p = load_vehicle("ev1")
    assert road_power(p.body, v) == pytest.approx(hand, rel=1e-12)
    r = VehicleSim(p, _steady(tmp_path, 100.0)).run()
    cruise = (r["t"] > 30) & (r["t"] < 70)
    wheel = r["P_wheel"][cruise]
    battery = r["P_storage"][cruise]
    assert np.allclose(wheel, hand, rtol=1e-9)
    expect_battery = hand / 0.97 / 0.9 + 400.0  # driveline, motor efficiency, accessories
    assert np.allclose(battery, expect_battery, rtol=1e-9)
    print(
        f"EV1 at 100 km/h: rolling {rolling:.0f} W + aero {aero:.0f} W = {hand / 1e3:.2f} kW "
        f"at the wheels, {expect_battery / 1e3:.2f} kW from the battery"
    )
    assert 5e3 < hand < 9e3  # a Cd 0.19 car: well below a conventional car's ~12-15 kW


def test_grade_and_inertia_terms(tmp_path: Path) -> None:
    p = load_vehicle("insight")
    m, f = p.body.mass, p.body.rotating_inertia
    v = 20.0
    flat = road_power(p.body, v)
    assert road_power(p.body, v, accel=1.0) - flat == pytest.approx(m * (1 + f) * 1.0 * v)
    g = 0.05
    climb = road_power(p.body, v, grade=g)
    expect = flat + m * 9.81 * (math.sin(g) + p.body.rolling_resistance * (math.cos(g) - 1)) * v
    assert climb == pytest.approx(expect, rel=1e-12)
    assert road_power(p.body, 0.0) == 0.0


@pytest.mark.parametrize("name", vehicle_names())
def test_energy_balance_over_us06(name: str) -> None:
    p = load_vehicle(name)
    cyc = load_cycle("us06")
    r = VehicleSim(p, cyc, DT).run()
    b = p.body
    # Over a cycle that starts and ends at rest on the flat, the wheel energy is exactly the
    # rolling and aero work (the kinetic energy comes back to zero).
    v = r["v"]
    moving = v > 0
    resist = (
        b.mass * b.gravity * b.rolling_resistance * moving
        + 0.5 * b.air_density * b.drag_coefficient * b.frontal_area * v**2
    ) * v
    e_wheel = r["P_wheel"].sum() * DT
    assert e_wheel == pytest.approx(resist.sum() * DT, rel=1e-9)
    # Sources = wheel work delivered + brakes + accessories + losses, every step.
    sources = r["P_storage"] + r["P_engine"] + r["P_fc"]
    sinks = r["P_wheel"] - r["P_unmet"] + r["P_brake"] + r["P_accessory"] + r["P_loss"]
    assert np.max(np.abs(sources - sinks)) < 1e-6 * max(1.0, np.max(np.abs(sources)))
    # The storage terminal power is what the current and voltage carry.
    assert np.allclose(r["V_storage"] * r["I_storage"], r["P_storage"], rtol=1e-9, atol=1e-6)
    assert np.all(r["P_brake"] >= -1e-9) and np.all(r["P_loss"] >= -1e-9)
    assert all(np.all(np.isfinite(x)) for x in r.values())
    # The trace is followed: short by less than 1 % of the traction energy over the US06.
    unmet_wh = r["P_unmet"].sum() * DT / 3600
    traction_wh = r["P_wheel"].clip(0).sum() * DT / 3600
    print(
        f"{name} US06: wheel {e_wheel / 3.6e6:.3f} kWh, "
        f"brakes {r['P_brake'].sum() * DT / 3.6e6:.3f} kWh, "
        f"losses {r['P_loss'].sum() * DT / 3.6e6:.3f} kWh, unmet {unmet_wh:.1f} Wh, "
        f"SOC {r['SOC'][0]:.3f} -> {r['SOC'][-1]:.3f}"
    )
    assert unmet_wh < 0.01 * traction_wh


@pytest.mark.parametrize("name", vehicle_names())
@pytest.mark.parametrize("cycle", cycle_names())
def test_no_nan_for_any_preset_on_any_cycle(name: str, cycle: str) -> None:
    p = load_vehicle(name)
    sim = VehicleSim(p, load_cycle(cycle), DT, bound=p.components)
    # Feedback: the storage at its nominal voltage, nothing else (the rest from the built-in maps).
    fb = {p.storage_kind: {"V": p.storage.voltage}}
    total = 0.0  # a NaN or inf anywhere in any demand or record propagates into this sum
    for k in range(sim.n_steps):
        for sig in sim.demands(k, fb).values():
            total += sum(sig.values())
        if k % 97 == 0:
            total += sum(sim.record(k).values())
    assert math.isfinite(total)
    assert 0.0 < sim.soc < 1.0


def test_insight_is_charge_sustaining_on_us06() -> None:
    r = VehicleSim(load_vehicle("insight"), load_cycle("us06"), DT).run()
    soc = r["SOC"]
    assert abs(soc[-1] - soc[0]) < 0.03
    assert soc.min() > 0.4 and soc.max() < 0.8  # stayed in its band
    assert r["I_storage"].max() > 0 and r["I_storage"].min() < 0  # assist and regen both used


def test_ev1_depletes_on_us06() -> None:
    r = VehicleSim(load_vehicle("ev1"), load_cycle("us06"), DT).run()
    assert r["SOC"][-1] < r["SOC"][0] - 0.05
    assert r["I_storage"].min() < 0  # regeneration
    assert r["P_fuel"].max() == 0.0


def _with_deka_pack(name: str, cycle: str) -> dict[str, np.ndarray]:
    """Closed loop with the real deka-6tagm-pack30 model, as the sim host runs it."""
    rating = registry.rating("deka-6tagm-pack30")
    model = registry.model(rating)
    v = rating.values
    params = load_vehicle(name).with_storage(
        voltage=v["n_cells"] * v["V_nom"], capacity=v["Q"], soc_initial=0.45
    )
    state = model.initial(SOC=0.45)
    fb = {"battery": dict(model.step(state, {"I": 0.0}, 0.0)[1])}
    sim = VehicleSim(params, load_cycle(cycle), DT, bound=("battery",))
    rows = []
    for k in range(sim.n_steps):
        d = sim.demands(k, fb)
        state, out = model.step(state, d["battery"], DT)
        fb = {"battery": dict(out)}
        rows.append((d["battery"]["I"], out["V"]))
    i, v_pack = np.array(rows).T
    return {
        "I_storage": i,
        "V_pack": v_pack,
        "SOC_start": np.array(0.45),
        "SOC_pack": np.array(model.observe(state)["SOC"]),
    }


@pytest.mark.parametrize(("name", "lo", "hi"), [("insight", 15.0, 80.0), ("ev1", 200.0, 400.0)])
def test_currents_for_the_30_deka_pack_on_us06(name: str, lo: float, hi: float) -> None:
    r = _with_deka_pack(name, "us06")
    i = r["I_storage"]
    net_ah = i.sum() * DT / 3600
    print(
        f"{name} US06 on 30 x Deka 6TAGM: I peak {i.max():.1f} A, min {i.min():.1f} A, "
        f"net {net_ah:+.2f} Ah, V {r['V_pack'].min():.1f}..{r['V_pack'].max():.1f} V, "
        f"pack SOC {float(r['SOC_start']):.4f} -> {float(r['SOC_pack']):.4f}"
    )
    assert lo < i.max() < hi
    assert np.all(np.isfinite(i))
    if name == "ev1":
        assert net_ah > 1.0  # charge depleting: clear net discharge
    else:
        assert abs(net_ah) < 1.0  # charge sustaining on a 120 Ah pack: near-zero net charge


def test_lower_returned_voltage_draws_more_current() -> None:
    p = load_vehicle("ev1")
    cyc = load_cycle("us06")
    hi = VehicleSim(p, cyc, DT, bound=("battery",))
    lo = VehicleSim(p, cyc, DT, bound=("battery",))
    k_peak = int(np.argmax(VehicleSim(p, cyc, DT).run()["P_storage"]))
    for k in range(k_peak + 1):
        d_hi = hi.demands(k, {"battery": {"V": 372.0}})
        d_lo = lo.demands(k, {"battery": {"V": 330.0}})
    i_hi, i_lo = d_hi["battery"]["I"], d_lo["battery"]["I"]
    assert i_lo > i_hi > 100.0
    assert i_lo * 330.0 == pytest.approx(i_hi * 372.0, rel=1e-12)  # same power either way
    assert d_lo["motor"]["V"] == 330.0
    # The controller's SOC estimate counts the larger current.
    assert lo.soc < hi.soc


def test_unbound_storage_ignores_feedback_and_bad_voltage_is_floored() -> None:
    p = load_vehicle("ev1")
    cyc = load_cycle("us06")
    free = VehicleSim(p, cyc, DT)
    ref = VehicleSim(p, cyc, DT)
    bound = VehicleSim(p, cyc, DT, bound=("battery",))
    for k in range(3000):
        a = free.demands(k, {"battery": {"V": 1.0}})["battery"]["I"]
        b = ref.demands(k, None)["battery"]["I"]
        assert a == b
        c = bound.demands(k, {"battery": {"V": float("nan") if k % 2 else 0.0}})["battery"]["I"]
        assert math.isfinite(c)
        assert abs(c) <= p.battery.power_max / (0.25 * p.battery.voltage) + 1e-9  # type: ignore[union-attr]


def test_motor_and_engine_commands_invert_the_component_models() -> None:
    # theta and theta_cmd are chosen so that the thesis models (Eqs. 2.1, 4.8) return the torque
    # the strategy asked for; checked with the real models of the registry.
    motor_r = registry.rating("prius-pm-30kw")
    engine_r = registry.rating("toyota-1p8l-90kw")
    p = (
        load_vehicle("series")
        .with_part(
            "motor",
            current_max=motor_r["I_max"],
            power_max=motor_r["P_max"],
            torque_max=motor_r["T_max"],
        )
        .with_part(
            "engine",
            power_max=engine_r["P_max"],
            speed_at_power_max=engine_r["omega_Pmax"],
            P1=engine_r["P1"],
            P2=engine_r["P2"],
        )
    )
    # The strategy knows Eq. 2.2's envelope, not the machine's field weakening: the motor is
    # the rating's size with Eqs. 2.1-2.2's shape (a rating without shape parameters).
    sized = {k: motor_r[k] for k in ("I_max", "P_max", "T_max")}
    motor = registry.model(dataclasses.replace(motor_r, values=sized))
    engine = registry.model(engine_r)
    sim = VehicleSim(p, load_cycle("udds"), DT)
    checked = [0, 0]
    for k in range(sim.n_steps):
        d = sim.demands(k)
        if k % 7:
            continue
        rec = sim.record(k)
        dm, de = d["motor"], d["engine"]
        if dm["Omega"] > 10 and abs(dm["theta"]) < 0.99:
            t = motor.step(None, dm, DT)[1]["T"]
            assert math.isclose(t * dm["Omega"], rec["P_motor"], rel_tol=1e-9, abs_tol=1e-6)
            checked[0] += 1
        if rec["engine_on"] and 0.0 < de["theta_cmd"] < 1.0:
            t = engine.step(None, de, DT)[1]["T"]
            assert math.isclose(t * de["omega"], rec["P_engine"], rel_tol=1e-9, abs_tol=1e-6)
            checked[1] += 1
    assert checked[0] > 1000 and checked[1] > 500


def test_fuel_cell_closes_the_loop_through_returned_power() -> None:
    p = load_vehicle("fcev")
    cyc = load_cycle("hwfet")
    full = VehicleSim(p, cyc, DT, bound=("fuelcell",))
    weak = VehicleSim(p, cyc, DT, bound=("fuelcell",))
    fb_full: dict[str, dict[str, float]] = {"fuelcell": {"P": 0.0}}
    fb_weak: dict[str, dict[str, float]] = {"fuelcell": {"P": 0.0}}
    for k in range(20000):
        ref = full.demands(k, fb_full)["fuelcell"]["P_ref"]
        fb_full = {"fuelcell": {"P": ref}}  # a stack that delivers what it is asked
        ref = weak.demands(k, fb_weak)["fuelcell"]["P_ref"]
        fb_weak = {"fuelcell": {"P": 0.5 * ref}}  # a stack delivering half
    assert weak.soc < full.soc - 0.05  # the battery made up what the stack did not deliver


def test_record_must_follow_demands_and_step_range() -> None:
    sim = VehicleSim(load_vehicle("ev1"), load_cycle("us06"), DT)
    with pytest.raises(RuntimeError):
        sim.record(0)
    sim.demands(0)
    assert sim.record(0)["t"] == 0.0
    with pytest.raises(IndexError):
        sim.demands(sim.n_steps)
    assert sim.n_steps == 60000


def test_binding_a_kind_the_vehicle_lacks_is_a_config_error() -> None:
    from hilmesh.errors import ConfigError

    with pytest.raises(ConfigError, match="has no engine"):
        VehicleSim(load_vehicle("ev1"), load_cycle("us06"), DT, bound=("engine",))


def test_step_cost() -> None:
    cyc = load_cycle("us06")
    results = {}
    for name in ("ev1", "insight", "fcev"):
        p = load_vehicle(name)
        best = math.inf
        for _ in range(3):
            sim = VehicleSim(p, cyc, DT, bound=(p.storage_kind,))
            fb = {p.storage_kind: {"V": 372.0}}
            demands = sim.demands
            steps = min(sim.n_steps, STEP_COST_STEPS)
            t0 = time.perf_counter()
            for k in range(steps):
                demands(k, fb)
            best = min(best, (time.perf_counter() - t0) / steps)
        results[name] = best * 1e6
    # Baseline in the same run: the cheapest possible step that builds the same two messages.
    n = 60000
    t0 = time.perf_counter()
    for k in range(n):
        _ = {"battery": {"I": k * 0.5}, "motor": {"V": 372.0, "Omega": 1.0, "theta": 0.1}}
    base = (time.perf_counter() - t0) / n * 1e6
    print(
        "per-step cost of demands(): "
        + ", ".join(f"{k} {v:.2f} us" for k, v in results.items())
        + f"; baseline (two dicts only) {base:.2f} us; ev1/baseline {results['ev1'] / base:.1f}x"
    )
    # Against the baseline of the same run, not an absolute time a loaded machine stretches:
    # 7x on a quiet machine; the bound is the old 20 us over a quiet 0.6 us baseline.
    assert results["ev1"] < 34.0 * base, (results, base)
