"""Battery pack: the first-order PSAT model of thesis Eq. 3.1, with errata 3, 14 and 15.

    dSOC/dt = -I / Q                                   (Q per cell in A*s, erratum 15)
    dV_c/dt = -V_c / tau - R_c * n_cells * I / tau     (sign per erratum 14)
    V       =  V_c + n_cells * (V_OC(SOC) - I * R_int)

Positive I discharges. With erratum 14 the polarisation voltage V_c goes negative under
discharge and lowers the terminal voltage, as measured (thesis Fig. 5-4); the dimensionless
form (Eq. 3.5, erratum 3: SOC' = -pi5/pi1) and therefore every gain are unchanged.

V_c is advanced with the exact solution over dt for the input held during the step and
V_OC, R_c, tau taken at the step's starting SOC, so two dynamically similar packs stepped with
dt_H = dt_P * tau_H/tau_P produce the same dimensionless trace to rounding.

No finite input may overflow the state: the current is held within +-GUARD * V_nom / R_int,
i.e. |pi5| <= 1e12 (a million million times the cell's short-circuit scale). The bound is on a
pi-group, so it is the same point for similar packs and similarity is kept even there.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from hilmesh.components.common import (
    ModelBase,
    condition,
    no_conditions,
    storage_current,
)
from hilmesh.components.tables import curve, value
from hilmesh.similitude.spec import Rating, Spec


@dataclass(frozen=True, slots=True)
class BatteryState:
    """SOC (1) and polarisation voltage V_c (V, pack) at one instant.

    `clamped` records that the last step tried to drive SOC beyond [0, 1] (an empty or full
    pack); the state is held at the bound and observe() reports it.
    """

    SOC: float
    V_c: float = 0.0
    clamped: bool = False


class BatteryModel(ModelBase):
    """Eq. 3.1 for one rating (prototype pack or hardware battery)."""

    kind = "battery"
    GUARD = 1.0e12  # largest |pi5| = |I * R_int / V_nom| the model accepts as is

    def __init__(self, rating: Rating, spec: Spec | None = None) -> None:
        super().__init__(rating, spec)
        self.Q = value(rating, "Q")
        self.R_int = value(rating, "R_int")
        self.V_nom = value(rating, "V_nom")
        self.n_cells = value(rating, "n_cells")
        self.V_OC = curve(rating, "V_OC", "SOC")
        self.R_c = curve(rating, "R_c", "SOC")
        self.tau = curve(rating, "tau", "SOC")
        # Pack-level constants folded once for the step.
        self._nR_int = self.n_cells * self.R_int
        self._I_guard = self.GUARD * self.V_nom / self.R_int

    def initial(self, **conditions: float) -> BatteryState:
        no_conditions(self.kind, conditions, ("SOC", "V_c"))
        soc = condition(self.kind, "SOC", conditions.get("SOC", 0.5), 0.0, 1.0)
        v_c = condition(self.kind, "V_c", conditions.get("V_c", 0.0), -math.inf, math.inf)
        return BatteryState(soc, v_c)

    def step(
        self, state: BatteryState, inputs: Any, dt: float
    ) -> tuple[BatteryState, dict[str, float]]:
        current = storage_current(self.kind, inputs, dt, self._I_guard)
        soc = state.SOC
        v_c = state.V_c
        n = self.n_cells
        voltage = v_c + n * self.V_OC(soc) - current * self._nR_int
        tau = self.tau(soc)
        v_inf = -self.R_c(soc) * n * current  # V_c settles here under constant I
        v_c = v_inf + (v_c - v_inf) * math.exp(-dt / tau)
        soc -= current * dt / self.Q
        clamped = False
        if soc < 0.0:
            soc, clamped = 0.0, True
        elif soc > 1.0:
            soc, clamped = 1.0, True
        return BatteryState(soc, v_c, clamped), {"V": voltage}

    def observe(self, state: BatteryState) -> dict[str, float]:
        return {
            "SOC": state.SOC,
            "V_c": state.V_c,
            "SOC_clamped": 1.0 if state.clamped else 0.0,
        }

    def correct(self, state: BatteryState, commanded: Any, measured: Any, dt: float) -> Any:
        """Coulomb counting of the measured current instead of the commanded one."""
        if "I" not in measured:
            return state
        d_i = measured["I"] - commanded["I"]
        if d_i == 0.0 or not math.isfinite(d_i):
            return state
        soc = min(1.0, max(0.0, state.SOC - d_i * dt / self.Q))
        return dataclasses.replace(state, SOC=soc)

    def align_to_rest(self, state: BatteryState, rest: Any) -> Any:
        """SOC from the rest voltage less the polarisation the state carries, through
        V_OC(SOC). One step at rest does not relax the polarisation (tau is tens of seconds):
        a pack that just worked rests below (or above) its open-circuit voltage, and taking
        that voltage as V_OC would move the SOC at every on-line sequence of a run."""
        v = rest.get("V")
        if v is None or not math.isfinite(v):
            return state
        soc = self.soc_at((v - state.V_c) / self.n_cells)
        return dataclasses.replace(state, SOC=soc, clamped=False)

    def soc_at(self, v_cell: float) -> float:
        """Invert the (monotonic) V_OC(SOC) curve by bisection; held at the ends."""
        curve = self.V_OC
        lo, hi = 0.0, 1.0
        if v_cell <= curve(lo):
            return lo
        if v_cell >= curve(hi):
            return hi
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            if curve(mid) < v_cell:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)
