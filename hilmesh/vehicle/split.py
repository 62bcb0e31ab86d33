"""Rule-based power split, one small class per architecture, evaluated once per step.

Each splitter turns the precomputed shaft demand of step k into the power of every source and the
storage terminal power, and keeps the bookkeeping (brake, losses, unmet demand) that lets a test
close the energy balance. Charge-sustaining rules steer the SOC estimate into its band with a
correction proportional to the distance from the target (full `charge_power` at the band edge);
charge depletion lets the storage supply all traction power.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from hilmesh.vehicle.params import VehicleParams

if TYPE_CHECKING:
    from hilmesh.vehicle.powertrain import VehicleSim

_EMPTY: Mapping[str, float] = {}


class StepResult:
    """The power split of one step (W, rad/s); read by VehicleSim.record."""

    __slots__ = (
        "engine_on",
        "p_brake",
        "p_engine",
        "p_fc",
        "p_fc_ref",
        "p_fuel",
        "p_gen",
        "p_loss",
        "p_motor",
        "p_motor_elec",
        "p_store",
        "p_unmet",
        "theta_engine",
        "w_engine",
        "w_motor",
    )

    def __init__(self) -> None:
        self.engine_on = False
        self.p_brake = self.p_engine = self.p_fc = self.p_fc_ref = self.p_fuel = 0.0
        self.p_gen = self.p_loss = self.p_motor = self.p_motor_elec = self.p_store = 0.0
        self.p_unmet = self.theta_engine = self.w_engine = self.w_motor = 0.0


Split = Callable[["VehicleSim", int, Mapping[str, Mapping[str, float]], float], StepResult]


class _Base:
    """Shared pieces: motor envelope against storage limits, regeneration, wheel-side ledger."""

    def __init__(self, p: VehicleParams, dt: float) -> None:
        assert p.motor is not None
        self.p = p
        self.dt = dt
        self.eta_m = p.motor.efficiency
        self.eta_d = p.driveline.efficiency
        s = p.storage
        self.p_store_max = s.power_max
        self.soc_min, self.soc_max, self.soc_target = s.soc_min, s.soc_max, s.soc_target
        self.half_band = max(0.5 * (s.soc_max - s.soc_min), 1e-6)
        c = p.control
        self.regen_fraction, self.regen_v = c.regen_fraction, c.regen_speed_min
        self.charge_power = c.charge_power if p.strategy == "charge_sustaining" else 0.0
        self.acc = p.accessory_power
        self.motor_bound = False

    def correction(self, soc: float) -> float:
        """Extra storage discharge power (W, negative = charge) that steers SOC to target."""
        x = (soc - self.soc_target) / self.half_band
        x = -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
        return x * self.charge_power

    def regen(self, p_shaft: float, v: float, m_max: float, soc: float) -> float:
        """Motor shaft power (<= 0) taken from a braking demand p_shaft (<= 0)."""
        if soc >= self.soc_max or p_shaft >= 0.0:
            return 0.0
        fade = v / self.regen_v if v < self.regen_v else 1.0
        pm = p_shaft * self.regen_fraction * fade
        lim = min(m_max, self.p_store_max / self.eta_m)
        return -lim if pm < -lim else pm

    def motor_elec(
        self, r: StepResult, pm: float, fb: Mapping[str, Mapping[str, float]], v_bus: float
    ) -> float:
        """Electrical power of the motor: returned current if bound, else constant efficiency."""
        pe = pm / self.eta_m if pm > 0.0 else pm * self.eta_m
        r.p_loss += pe - pm
        if self.motor_bound:
            i = fb.get("motor", _EMPTY).get("I")
            if i is not None:
                return v_bus * i
        return pe

    def wheel_side(self, r: StepResult, p_wheel: float, p_shaft: float, delivered: float) -> None:
        """Brake, unmet demand and driveline/clutch losses for `delivered` shaft power."""
        if p_shaft > 0.0:
            f = delivered / p_shaft
            r.p_unmet = p_wheel * (1.0 - f)
            r.p_loss += (p_shaft - p_wheel) * f
        elif p_wheel < 0.0:
            carried = delivered / self.eta_d  # wheel-side power of the regenerated part (<= 0)
            r.p_brake = carried - p_wheel
            r.p_loss += delivered - carried


class EvSplit(_Base):
    """All traction from the storage through one motor (charge depleting)."""

    def __call__(
        self, sim: VehicleSim, k: int, fb: Mapping[str, Mapping[str, float]], v_bus: float
    ) -> StepResult:
        r = StepResult()
        p, m_max, soc = sim._p_shaft[k], sim._m_max[k], sim.soc
        r.w_motor = sim._w_shaft[k]
        if p > 0.0:
            avail = (
                min(m_max, (self.p_store_max - self.acc) * self.eta_m)
                if soc > self.soc_min
                else 0.0
            )
            pm = p if p < avail else avail
        else:
            pm = self.regen(p, sim._v[k], m_max, soc)
        r.p_motor = pm
        self.wheel_side(r, sim._p_wheel[k], p, pm)
        r.p_motor_elec = self.motor_elec(r, pm, fb, v_bus)
        r.p_store = r.p_motor_elec + self.acc
        return r


class ParallelSplit(_Base):
    """Engine and motor on one crankshaft behind a stepped gearbox (Honda IMA)."""

    def __init__(self, p: VehicleParams, dt: float) -> None:
        super().__init__(p, dt)
        assert p.engine is not None
        self.assist = p.control.assist_fraction
        self.eta_e = p.engine.efficiency

    def __call__(
        self, sim: VehicleSim, k: int, fb: Mapping[str, Mapping[str, float]], v_bus: float
    ) -> StepResult:
        r = StepResult()
        p, w, soc = sim._p_shaft[k], sim._w_shaft[k], sim.soc
        r.w_motor = r.w_engine = w
        if w <= 0.0:  # stopped: idle stop
            r.p_store = self.acc
            return r
        m_max = sim._m_max[k]
        if p > 0.0:
            e_max = sim._e_max[k]
            dis = (
                min(m_max, (self.p_store_max - self.acc) * self.eta_m)
                if soc > self.soc_min
                else 0.0
            )
            chg = min(m_max, self.p_store_max / self.eta_m) if soc < self.soc_max else 0.0
            pm = max(0.0, p - self.assist * e_max) + self.correction(soc)
            pm = -chg if pm < -chg else (dis if pm > dis else pm)
            pe = p - pm
            if pe > e_max:
                pe = e_max
                pm = min(p - pe, dis)
            elif pe < 0.0:
                pe, pm = 0.0, p
            r.engine_on = True
            r.p_engine = pe
            r.theta_engine = (pe / e_max + 0.1) / 1.1 if e_max > 0.0 else 0.0  # Eq. 4.6 inverted
            r.p_fuel = pe / self.eta_e
            delivered = pe + pm
        else:
            pm = self.regen(p, sim._v[k], m_max, soc) if sim._coupled[k] else 0.0
            delivered = pm
        r.p_motor = pm
        self.wheel_side(r, sim._p_wheel[k], p, delivered)
        r.p_motor_elec = self.motor_elec(r, pm, fb, v_bus)
        r.p_store = r.p_motor_elec + self.acc
        return r


class _EngineLine:
    """Engine on a speed-decoupled operating line: idle at no load up to omega_Pmax at P_max."""

    def __init__(self, p: VehicleParams) -> None:
        assert p.engine is not None
        e = p.engine
        self.e = e
        self.idle, self.w_p, self.pmax = e.speed_idle, e.speed_at_power_max, e.power_max

    def run(self, r: StepResult, pe: float) -> None:
        w = self.idle + (self.w_p - self.idle) * pe / self.pmax
        e = self.e
        x = w / self.w_p
        full = max(self.pmax / self.w_p * (e.P1 + e.P2 * x - x * x), 0.0) * w  # Eq. 4.7
        r.engine_on = True
        r.w_engine = w
        r.p_engine = pe
        r.theta_engine = (pe / full + 0.1) / 1.1 if full > 0.0 else 0.0  # Eq. 4.6 inverted
        r.p_fuel = pe / self.e.efficiency


class PowerSplit(_Base):
    """Power split treated simply: the engine adds to the motor shaft at its own speed.

    Electric drive at low demand and speed; above `engine_on_power` (or `ev_speed_max`, or with a
    low SOC) the engine runs, covers the demand less the SOC correction, and the motor tops up.
    """

    def __init__(self, p: VehicleParams, dt: float) -> None:
        super().__init__(p, dt)
        self.line = _EngineLine(p)
        self.on_power = p.control.engine_on_power
        self.ev_speed = p.control.ev_speed_max
        self.on = False

    def __call__(
        self, sim: VehicleSim, k: int, fb: Mapping[str, Mapping[str, float]], v_bus: float
    ) -> StepResult:
        r = StepResult()
        p, m_max, soc, v = sim._p_shaft[k], sim._m_max[k], sim.soc, sim._v[k]
        r.w_motor = sim._w_shaft[k]
        if p > 0.0:
            dis = (
                min(m_max, (self.p_store_max - self.acc) * self.eta_m)
                if soc > self.soc_min
                else 0.0
            )
            chg = min(m_max, self.p_store_max / self.eta_m) if soc < self.soc_max else 0.0
            if self.on:
                self.on = not (
                    p < 0.5 * self.on_power and v <= self.ev_speed and soc > self.soc_target
                )
            else:
                self.on = p > self.on_power or v > self.ev_speed or soc < self.soc_min or p > dis
            if self.on:
                pmax = self.line.pmax
                pe = min(max(p - self.correction(soc), 0.0), pmax)
                pm = min(max(p - pe, -chg), dis)
                pe = min(max(p - pm, 0.0), pmax)
                self.line.run(r, pe)
            else:
                pe, pm = 0.0, min(p, dis)
        else:
            self.on = False
            pe, pm = 0.0, self.regen(p, v, m_max, soc)
        r.p_motor = pm
        self.wheel_side(r, sim._p_wheel[k], p, pe + pm)
        r.p_motor_elec = self.motor_elec(r, pm, fb, v_bus)
        r.p_store = r.p_motor_elec + self.acc
        return r


class _BusSource(_Base):
    """Traction motor on the wheels and a second source on the electric bus (series, fuel cell)."""

    source_max = 0.0  # W the source can put on the bus

    def traction(
        self,
        r: StepResult,
        sim: VehicleSim,
        k: int,
        fb: Mapping[str, Mapping[str, float]],
        v_bus: float,
        source_now: float,
    ) -> float:
        """Motor power within its envelope and what storage + source (W on the bus) can give."""
        p, m_max, soc = sim._p_shaft[k], sim._m_max[k], sim.soc
        r.w_motor = sim._w_shaft[k]
        if p > 0.0:
            store = self.p_store_max if soc > self.soc_min else 0.0
            avail = min(m_max, (store + source_now - self.acc) * self.eta_m)
            pm = p if p < avail else max(avail, 0.0)
        else:
            pm = self.regen(p, sim._v[k], m_max, soc)
        r.p_motor = pm
        self.wheel_side(r, sim._p_wheel[k], p, pm)
        r.p_motor_elec = self.motor_elec(r, pm, fb, v_bus)
        return r.p_motor_elec + self.acc


class SeriesSplit(_BusSource):
    """Engine-generator follows the electric load less the SOC correction, with hysteresis."""

    def __init__(self, p: VehicleParams, dt: float) -> None:
        super().__init__(p, dt)
        assert p.generator is not None and p.engine is not None
        self.line = _EngineLine(p)
        self.eta_g = p.generator.efficiency
        self.source_max = min(p.generator.power_max, p.engine.power_max * self.eta_g)
        self.on_power = p.control.engine_on_power
        self.on = False
        self.engine_bound = False
        self.w_prev = 0.0

    def __call__(
        self, sim: VehicleSim, k: int, fb: Mapping[str, Mapping[str, float]], v_bus: float
    ) -> StepResult:
        r = StepResult()
        load = self.traction(r, sim, k, fb, v_bus, self.source_max)
        soc = sim.soc
        target = min(max(load - self.correction(soc), 0.0), self.source_max)
        if self.on:
            self.on = not (target < 0.5 * self.on_power and soc > self.soc_target)
        else:
            self.on = target > self.on_power or soc < self.soc_min
        pg = target if self.on else 0.0
        pe = pg / self.eta_g
        if self.on:
            self.line.run(r, pe)
        if self.engine_bound:
            t = fb.get("engine", _EMPTY).get("T")
            if t is not None:  # what the engine delivered last step, at last step's speed
                pe = t * self.w_prev
                pg = pe * self.eta_g
        self.w_prev = r.w_engine
        r.p_gen = pg
        r.p_loss += pe - pg
        r.p_store = load - pg
        return r


class FuelCellSplit(_BusSource):
    """Fuel cell follows the electric load less the SOC correction; the storage covers its lag."""

    def __init__(self, p: VehicleParams, dt: float) -> None:
        super().__init__(p, dt)
        fc = p.fuelcell
        assert fc is not None
        self.fc = fc
        self.eta_c = fc.converter_efficiency
        self.source_max = fc.power_max * self.eta_c
        self.alpha = 1.0 - math.exp(-dt / fc.tau)  # exact first-order lag over one step
        self.state = 0.0
        self.fc_bound = False

    def __call__(
        self, sim: VehicleSim, k: int, fb: Mapping[str, Mapping[str, float]], v_bus: float
    ) -> StepResult:
        r = StepResult()
        p_fc = self.state  # the lagged stack power at the start of the step
        if self.fc_bound:
            got = fb.get("fuelcell", _EMPTY).get("P")
            if got is not None:
                p_fc = got
        load = self.traction(r, sim, k, fb, v_bus, max(p_fc, 0.0) * self.eta_c)
        ref = min(max((load - self.correction(sim.soc)) / self.eta_c, 0.0), self.fc.power_max)
        self.state += self.alpha * (ref - self.state)
        r.p_fc_ref = ref
        r.p_fc = p_fc
        r.p_fuel = p_fc / self.fc.efficiency
        r.p_loss += p_fc * (1.0 - self.eta_c)
        r.p_store = load - p_fc * self.eta_c
        return r


_SPLITS: dict[str, type[_Base]] = {
    "ev": EvSplit,
    "parallel": ParallelSplit,
    "split": PowerSplit,
    "series": SeriesSplit,
    "fuelcell": FuelCellSplit,
}


def splitter_for(p: VehicleParams, dt: float, bound: frozenset[str] = frozenset()) -> Split:
    """The splitter of the vehicle's architecture, told which components answer over the mesh."""
    s = _SPLITS[p.architecture](p, dt)
    s.motor_bound = "motor" in bound
    if isinstance(s, SeriesSplit):
        s.engine_bound = "engine" in bound
    if isinstance(s, FuelCellSplit):
        s.fc_bound = "fuelcell" in bound
    return s  # type: ignore[return-value]
