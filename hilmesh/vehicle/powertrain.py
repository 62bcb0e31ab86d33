"""The backward-facing vehicle step the simulation host calls once per step.

Road load over the whole cycle is precomputed (roadload.py); each step splits the demand between
the power sources by a rule-based strategy and turns the split into the prototype-domain inputs
of every component (signal names of the component table). The loop is closed through the
returned signals of the bound components: the storage current is the terminal power divided by
the pack voltage that came back (thesis section 5.1), so the response of real hardware changes
what it is asked for. Unbound components are computed here with simple maps (constant
efficiencies, the full-load curve of thesis Eq. 4.7, a first-order fuel-cell lag).

Timing convention (as the Model contract): the demands of step k use the feedback received so far,
i.e. the outputs answering step k-1; the SOC estimate counts the commanded current of each step.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping

import numpy as np

from hilmesh.errors import ConfigError
from hilmesh.vehicle.cycles import Cycle
from hilmesh.vehicle.params import KINDS, VehicleParams
from hilmesh.vehicle.roadload import (
    engine_power_max,
    geared_shaft,
    motor_power_max,
    tractive_force,
)
from hilmesh.vehicle.split import Split, splitter_for

Feedback = Mapping[str, Mapping[str, float]]
_EMPTY: Mapping[str, float] = {}


class VehicleSim:
    """One vehicle on one cycle at a fixed step: `demands(k, feedback)` then `record(k)`.

    `bound` names the component kinds whose outputs come back over the mesh; for those the
    feedback replaces the built-in estimate whenever it holds the signal.
    """

    def __init__(
        self,
        params: VehicleParams,
        cycle: Cycle,
        dt: float = 0.01,
        bound: Collection[str] = (),
        soc_initial: float | None = None,
    ) -> None:
        unknown = set(bound) - set(params.components)
        if unknown:
            raise ConfigError(
                f"vehicle {params.name}",
                f"has no {', '.join(sorted(unknown))} to bind "
                f"(components: {', '.join(params.components)})",
            )
        self.params, self.cycle, self.dt = params, cycle, float(dt)
        self.components: tuple[str, ...] = params.components
        self.bound = frozenset(bound)
        self.n_steps = cycle.n_steps(dt)
        self.storage_kind = params.storage_kind
        store = params.storage
        self._q = store.capacity
        self._r = store.resistance
        self._v_floor = 0.25 * store.voltage  # a returned voltage below this is not believed
        self.soc = store.soc_initial if soc_initial is None else float(soc_initial)
        if not 0.0 <= self.soc <= 1.0:
            raise ConfigError(f"vehicle {params.name}", f"initial SOC {self.soc} not in [0, 1]")
        self._precompute()
        self._split: Split = splitter_for(params, self.dt, self.bound)
        self._last: dict[str, float] = {}
        self._k = -1

    # ---------------------------------------------------------------- precomputation
    def _precompute(self) -> None:
        p = self.params
        body, dl = p.body, p.driveline
        v, a, grade = self.cycle.resample(self.dt)
        force = tractive_force(body, v, a, grade)
        w_wheel = v / body.wheel_radius
        t_wheel = force * body.wheel_radius
        p_wheel = force * v
        self._t = (np.arange(self.n_steps) * self.dt).tolist()
        self._v, self._a, self._grade = v.tolist(), a.tolist(), grade.tolist()
        self._p_wheel = p_wheel.tolist()
        if p.architecture == "parallel":
            assert p.engine is not None and p.motor is not None
            shaft = geared_shaft(dl, p.engine, p.motor, w_wheel, t_wheel)
            self._gear = shaft.gear.tolist()
            self._w_shaft = shaft.omega.tolist()
            self._p_shaft = shaft.power.tolist()
            self._coupled = shaft.coupled.tolist()
            self._e_max = np.asarray(engine_power_max(p.engine, shaft.omega)).tolist()
        else:
            w_shaft = w_wheel * dl.final_drive
            eta = dl.efficiency
            self._gear = [0] * self.n_steps
            self._w_shaft = w_shaft.tolist()
            self._p_shaft = np.where(p_wheel > 0, p_wheel / eta, p_wheel * eta).tolist()
            self._coupled = (v > 0).tolist()
            self._e_max = [0.0] * self.n_steps
        assert p.motor is not None
        self._m_max = np.asarray(motor_power_max(p.motor, np.asarray(self._w_shaft))).tolist()

    # ---------------------------------------------------------------- the step
    def demands(self, k: int, feedback: Feedback | None = None) -> dict[str, dict[str, float]]:
        """Prototype-domain inputs of step k for every component kind of the vehicle."""
        if not 0 <= k < self.n_steps:
            raise IndexError(f"step {k} outside 0..{self.n_steps - 1}")
        fb = feedback or {}
        p = self.params
        store_fb = fb.get(self.storage_kind, _EMPTY) if self.storage_kind in self.bound else _EMPTY
        v_meas = store_fb.get("V")

        # Storage terminal voltage to divide by: the returned one if bound, else the estimate.
        v_oc = p.storage.open_voltage(self.soc)
        v_bus = v_meas if v_meas is not None else (self._v_last if k else v_oc)
        if not v_bus > self._v_floor:  # also catches NaN
            v_bus = self._v_floor

        s = self._split(self, k, fb, v_bus)
        p_store = s.p_store

        if v_meas is not None:
            current = p_store / v_bus
            v_term = v_bus
        else:
            current, v_term = _terminal(v_oc, self._r, p_store, self._v_floor)
        self.soc -= current * self.dt / self._q
        self._v_last = v_term if v_meas is None else v_bus
        self._k = k
        self._s = s
        self._current = current
        self._v_term = v_term

        out: dict[str, dict[str, float]] = {self.storage_kind: {"I": current}}
        motor = p.motor
        if motor is not None:
            w = s.w_motor
            theta = s.p_motor / (motor.current_max * v_bus) if w > 0 else 0.0
            theta = -1.0 if theta < -1.0 else (1.0 if theta > 1.0 else theta)
            out["motor"] = {"V": v_bus, "Omega": w, "theta": theta}
        if p.engine is not None:
            out["engine"] = {"omega": s.w_engine, "theta_cmd": s.theta_engine}
        if p.fuelcell is not None:
            out["fuelcell"] = {"P_ref": s.p_fc_ref}
        return out

    def record(self, k: int) -> dict[str, float]:
        """Vehicle signals of step k for the log; call after demands(k)."""
        if k != self._k:
            raise RuntimeError(f"record({k}) must follow demands({k}); last step was {self._k}")
        s = self._s
        return {
            "t": self._t[k],
            "v": self._v[k],
            "a": self._a[k],
            "grade": self._grade[k],
            "gear": float(self._gear[k]),
            "P_wheel": self._p_wheel[k],
            "P_shaft": self._p_shaft[k],
            "P_motor": s.p_motor,
            "P_motor_elec": s.p_motor_elec,
            "P_engine": s.p_engine,
            "P_generator": s.p_gen,
            "P_fc": s.p_fc,
            "P_fc_ref": s.p_fc_ref,
            "P_storage": s.p_store,
            "P_accessory": self.params.accessory_power,
            "P_brake": s.p_brake,
            "P_unmet": s.p_unmet,
            "P_fuel": s.p_fuel,
            "P_loss": s.p_loss,
            "I_storage": self._current,
            "V_storage": self._v_term,
            "SOC": self.soc,
            "omega_motor": s.w_motor,
            "omega_engine": s.w_engine,
            "engine_on": 1.0 if s.engine_on else 0.0,
        }

    def run(self, feedback: Feedback | None = None) -> dict[str, np.ndarray]:
        """Every step with fixed feedback (or none): the records as arrays, for tests and plots."""
        n = self.n_steps
        if n == 0:
            return {}
        steps, cur, volt, soc = [], [], [], []
        for k in range(n):
            self.demands(k, feedback)
            steps.append(self._s)
            cur.append(self._current)
            volt.append(self._v_term)
            soc.append(self.soc)
        first = self.record(n - 1)
        out: dict[str, np.ndarray] = {}
        for name in first:
            attr = _RECORD_ATTRS.get(name)
            if attr is not None:
                out[name] = np.array([getattr(s, attr) for s in steps], dtype=float)
        out.update(
            t=np.array(self._t),
            v=np.array(self._v),
            a=np.array(self._a),
            grade=np.array(self._grade),
            gear=np.array(self._gear, dtype=float),
            P_wheel=np.array(self._p_wheel),
            P_shaft=np.array(self._p_shaft),
            P_accessory=np.full(n, self.params.accessory_power),
            I_storage=np.array(cur),
            V_storage=np.array(volt),
            SOC=np.array(soc),
        )
        return {name: out[name] for name in first}

    _v_last: float = 0.0


_RECORD_ATTRS = {
    "P_motor": "p_motor",
    "P_motor_elec": "p_motor_elec",
    "P_engine": "p_engine",
    "P_generator": "p_gen",
    "P_fc": "p_fc",
    "P_fc_ref": "p_fc_ref",
    "P_storage": "p_store",
    "P_brake": "p_brake",
    "P_unmet": "p_unmet",
    "P_fuel": "p_fuel",
    "P_loss": "p_loss",
    "omega_motor": "w_motor",
    "omega_engine": "w_engine",
    "engine_on": "engine_on",
}


def _terminal(v_oc: float, r: float, power: float, v_floor: float) -> tuple[float, float]:
    """Current and terminal voltage drawing `power` from v_oc behind resistance r.

    Solves r*I^2 - v_oc*I + power = 0 for the smaller root; past the maximum-power point the
    current is held at the matched-load value v_oc/(2r).
    """
    if r <= 0.0:
        i = power / max(v_oc, v_floor)
        return i, v_oc
    disc = v_oc * v_oc - 4.0 * r * power
    i = (v_oc - math.sqrt(disc)) / (2.0 * r) if disc > 0.0 else v_oc / (2.0 * r)
    return i, v_oc - r * i


__all__ = ["KINDS", "Feedback", "VehicleSim"]
