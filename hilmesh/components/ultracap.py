"""Ultracapacitor pack: thesis Eq. 4.2 (R and C constant), V_max per cell (erratum 8).

    dV_OC/dt = -I / C
    V        =  n_cells * (V_OC - I * R),  saturated at +-n_cells * V_max

Positive I discharges (erratum 7: discharge lowers V_OC). V_max is a cell value so that the
groups of Tables 4-2/4-3 hold (erratum 8) and the pack saturates at n_cells * V_max. The cell
cannot store charge beyond its rated voltage, so V_OC is held within +-V_max (which also
keeps the state finite under any input); observe() reports when that bound was hit. The
current is held within +-1e12 * V_max / R (|pi4| <= 1e12), a bound on a pi-group, so the pack
voltage cannot overflow and similar packs stay similar.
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
from hilmesh.components.tables import value
from hilmesh.similitude.spec import Rating, Spec


@dataclass(frozen=True, slots=True)
class UltracapState:
    """Cell open-circuit voltage V_OC (V); `clamped`: the last step hit +-V_max."""

    V_OC: float
    clamped: bool = False


class UltracapModel(ModelBase):
    """Eq. 4.2 for one rating."""

    kind = "ultracap"

    #: Default initial V_OC as a fraction of V_max: the middle of the usual V_max/2..V_max
    #: window, leaving room to both charge and discharge.
    DEFAULT_FRACTION = 0.75
    GUARD = 1.0e12  # largest |pi4| = |I * R / V_max| the model accepts as is

    def __init__(self, rating: Rating, spec: Spec | None = None) -> None:
        super().__init__(rating, spec)
        self.C = value(rating, "C")
        self.R = value(rating, "R")
        self.V_max = value(rating, "V_max")
        self.n_cells = value(rating, "n_cells")
        self._V_pack_max = self.n_cells * self.V_max
        self._I_guard = self.GUARD * self.V_max / self.R

    def initial(self, **conditions: float) -> UltracapState:
        no_conditions(self.kind, conditions, ("V_OC",))
        v = conditions.get("V_OC", self.DEFAULT_FRACTION * self.V_max)
        return UltracapState(condition(self.kind, "V_OC", v, -self.V_max, self.V_max))

    def step(
        self, state: UltracapState, inputs: Any, dt: float
    ) -> tuple[UltracapState, dict[str, float]]:
        current = storage_current(self.kind, inputs, dt, self._I_guard)
        v_oc = state.V_OC
        voltage = self.n_cells * (v_oc - current * self.R)
        vmax = self._V_pack_max
        if voltage > vmax:
            voltage = vmax
        elif voltage < -vmax:
            voltage = -vmax
        v_oc -= current * dt / self.C
        clamped = False
        if v_oc > self.V_max:
            v_oc, clamped = self.V_max, True
        elif v_oc < -self.V_max:
            v_oc, clamped = -self.V_max, True
        return UltracapState(v_oc, clamped), {"V": voltage}

    def observe(self, state: UltracapState) -> dict[str, float]:
        return {"V_OC": state.V_OC, "V_OC_clamped": 1.0 if state.clamped else 0.0}

    def correct(self, state: UltracapState, commanded: Any, measured: Any, dt: float) -> Any:
        """Charge counting of the measured current instead of the commanded one."""
        if "I" not in measured:
            return state
        d_i = measured["I"] - commanded["I"]
        if d_i == 0.0 or not math.isfinite(d_i):
            return state
        v_oc = min(self.V_max, max(-self.V_max, state.V_OC - d_i * dt / self.C))
        return dataclasses.replace(state, V_OC=v_oc)

    def align_to_rest(self, state: UltracapState, rest: Any) -> Any:
        """V_OC from the rest voltage (no current, so no drop across R)."""
        v = rest.get("V")
        if v is None or not math.isfinite(v):
            return state
        return dataclasses.replace(state, V_OC=min(self.V_max, max(-self.V_max, v / self.n_cells)))
