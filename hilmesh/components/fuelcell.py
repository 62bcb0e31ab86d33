"""Fuel cell: the PSAT warm-up model of thesis Eq. 4.14, with errata 10-12.

    P_ref <= (1 - T) * P_max_c + T * P_max_h
    dT/dt = (1/tau_h * (mdot_h - mdot_c)/mdot_max - 1/tau_c) * T + 1/tau_h * mdot_c/mdot_max
    dP/dt = -(P - P_ref) / tau
    mdot_c = f2(P / P_max_h),  mdot_h = f1(P / P_max_h)

T is the dimensionless temperature ratio (0 cold, 1 hot). The hydrogen flows f1 (hot) and f2
(cold) are the rating's tables `mdot_h` and `mdot_c` of P; a rating states them as fractions
of mdot_max against P/P_max_h (Eq. 4.16, errata 11-12: pi7 = mdot_c/mdot_max,
pi8 = mdot_h/mdot_max) and the loader stores them in SI (kg/s against W), so two ratings with
the same dimensionless curves are similar whatever their size.

The reference is also held >= 0: a fuel cell delivers power, it cannot absorb it.
Over a step, P and T use the exact solution of their linear ODEs with the flows (and so the
coefficients of the T equation) taken at the step's starting P; T is held within [0, 1].
Outputs are P at the start of the step and the flows at that P.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hilmesh.components.common import ModelBase, bad_dt, bad_input, condition, no_conditions
from hilmesh.components.tables import curve, value
from hilmesh.errors import ConfigError
from hilmesh.similitude.spec import Rating, Spec


@dataclass(frozen=True, slots=True)
class FuelCellState:
    """Temperature ratio T (1) and delivered power P (W)."""

    T: float = 0.0
    P: float = 0.0


class FuelCellModel(ModelBase):
    """Eq. 4.14 for one rating."""

    kind = "fuelcell"

    def __init__(self, rating: Rating, spec: Spec | None = None) -> None:
        super().__init__(rating, spec)
        self.P_max_c = value(rating, "P_max_c")
        self.P_max_h = value(rating, "P_max_h")
        self.mdot_max = value(rating, "mdot_max")
        self.tau = value(rating, "tau")
        self.tau_h = value(rating, "tau_h")
        self.tau_c = value(rating, "tau_c")
        for name in ("mdot_c", "mdot_h"):
            if name not in rating.tables:
                raise ConfigError(
                    rating.origin, "needs a table of hydrogen flow against P", f"tables.{name}"
                )
        self.mdot_c = curve(rating, "mdot_c", "P", positive=False)
        self.mdot_h = curve(rating, "mdot_h", "P", positive=False)
        if any(v < 0.0 for v in self.mdot_c.y + self.mdot_h.y):
            raise ConfigError(rating.origin, "hydrogen flows must be >= 0", "tables")

    def initial(self, **conditions: float) -> FuelCellState:
        no_conditions(self.kind, conditions, ("T", "P"))
        t = condition(self.kind, "T", conditions.get("T", 0.0), 0.0, 1.0)
        p_top = (1.0 - t) * self.P_max_c + t * self.P_max_h
        p = condition(self.kind, "P", conditions.get("P", 0.0), 0.0, p_top)
        return FuelCellState(t, p)

    def limit(self, t: float) -> float:
        """The most power the stack can deliver at temperature ratio t (Eq. 4.14 line 1)."""
        return (1.0 - t) * self.P_max_c + t * self.P_max_h

    def step(
        self, state: FuelCellState, inputs: Any, dt: float
    ) -> tuple[FuelCellState, dict[str, float]]:
        p_ref = inputs["P_ref"]
        if not -math.inf < p_ref < math.inf:
            raise bad_input(self.kind, "P_ref", p_ref)
        if not 0.0 <= dt < math.inf:
            raise bad_dt(self.kind, dt)
        t, p = state.T, state.P
        top = (1.0 - t) * self.P_max_c + t * self.P_max_h
        if p_ref > top:
            p_ref = top
        elif p_ref < 0.0:
            p_ref = 0.0
        m_c = self.mdot_c(p)
        m_h = self.mdot_h(p)
        a = (m_h - m_c) / (self.mdot_max * self.tau_h) - 1.0 / self.tau_c
        b = m_c / (self.mdot_max * self.tau_h)
        # Exact over dt for constant a, b: T(dt) = T + (a*T + b) * (e^(a dt) - 1) / a.
        x = a * dt
        growth = math.expm1(x) / a if x != 0.0 else dt
        t += (a * t + b) * growth
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        p_new = p_ref + (p - p_ref) * math.exp(-dt / self.tau)
        return FuelCellState(t, p_new), {"P": p, "mdot_c": m_c, "mdot_h": m_h}

    def observe(self, state: FuelCellState) -> dict[str, float]:
        """The Spec's state: T, the temperature ratio (unit 1: 0 at ambient, 1 hot), not a
        temperature; a stack starting cold reads 1e-6 after a few steps and ~0.02 idling for
        minutes. P, an output in W, goes out with the outputs, not as a state."""
        return {"T": state.T}
