"""Engine: the PSAT torque model of thesis Eq. 4.8 with the T_max(omega) fit of Eq. 4.7.

    T = P_max/omega_Pmax * d(w) * (1.1 * theta_cmd - 0.1),  w = omega/omega_Pmax
    d(w) = P1 + P2 * w - w^2                          up to the torque peak, w <= w_p = P2/2
    d(w) = d_p - (d_p - 1) * ((w - w_p)/(1 - w_p))^2   beyond it (d_p = d(w_p) = P1 + P2^2/4)

d(w) is the engine's dimensionless full-load curve (thesis Eq. 4.13). Below its peak it is Eq. 4.7
(unit curvature about the peak, the empirical form of the thesis's ref. 25); beyond it, the parabola
from the peak to d(1) = 1, so the engine gives P_max at omega_Pmax whatever its peak (Eq. 4.7
itself does so only when P1 + P2 = 2). For P1 + P2 = 2 the two branches are one curve, Eq. 4.7
exactly (1, 1 spark ignition; 0.6, 1.4 compression). An engine's own curve comes from its published
peak torque T_p at speed omega_p: w_p = omega_p/omega_Pmax, d_p = T_p*omega_Pmax/P_max, so
P2 = 2*w_p and P1 = d_p - w_p^2 (a 4-cylinder peaks late and low, a V6 early and high).

Evaluated in the dimensionless form of Eq. 4.10 (pi1 = T*omega_Pmax/P_max, pi2 = w, erratum 9),
so similar engines give identical pi1 traces to rounding. theta_cmd is held within [0, 1], its
range in PSAT; w is held within +-1e6 only so that w^2 cannot overflow (no engine runs at a
million times its rated speed). Typical P1, P2: 1, 1 spark ignition; 0.6, 1.4 compression.
"""

from __future__ import annotations

import math
from typing import Any

from hilmesh.components.common import ModelBase, bad_input, no_conditions
from hilmesh.components.tables import value
from hilmesh.similitude.spec import Rating, Spec

_W_GUARD = 1.0e6


class EngineModel(ModelBase):
    """Eq. 4.8 for one rating; stateless (the state is None)."""

    kind = "engine"

    def __init__(self, rating: Rating, spec: Spec | None = None) -> None:
        super().__init__(rating, spec)
        self.P_max = value(rating, "P_max")
        self.omega_Pmax = value(rating, "omega_Pmax")
        self.P1 = value(rating, "P1", positive=False)
        self.P2 = value(rating, "P2", positive=False)
        self._T_base = self.P_max / self.omega_Pmax
        self.w_peak, self.d_peak = full_load_peak(self.P1, self.P2)

    def initial(self, **conditions: float) -> None:
        no_conditions(self.kind, conditions, ())
        return None

    def step(self, state: None, inputs: Any, dt: float) -> tuple[None, dict[str, float]]:
        return None, {"T": self.torque(inputs["omega"], inputs["theta_cmd"])}

    def torque(self, omega: float, theta_cmd: float) -> float:
        """Eq. 4.8 at one operating point."""
        if not -math.inf < omega < math.inf:
            raise bad_input(self.kind, "omega", omega)
        if not -math.inf < theta_cmd < math.inf:
            raise bad_input(self.kind, "theta_cmd", theta_cmd)
        if theta_cmd > 1.0:
            theta_cmd = 1.0
        elif theta_cmd < 0.0:
            theta_cmd = 0.0
        w = omega / self.omega_Pmax
        if w > _W_GUARD:
            w = _W_GUARD
        elif w < -_W_GUARD:
            w = -_W_GUARD
        return self._T_base * self.full_load(w) * (1.1 * theta_cmd - 0.1)

    def full_load(self, w: float) -> float:
        """d(w), the full-load torque over P_max/omega_Pmax at w = omega/omega_Pmax."""
        if w <= self.w_peak or self.w_peak >= 1.0:
            return self.P1 + self.P2 * w - w * w
        x = (w - self.w_peak) / (1.0 - self.w_peak)
        return self.d_peak - (self.d_peak - 1.0) * x * x

    def observe(self, state: None) -> dict[str, float]:
        return {}


def full_load_peak(p1: float, p2: float) -> tuple[float, float]:
    """The torque peak (w_p, d_p) of Eq. 4.7's branch: w_p = P2/2, d_p = P1 + P2^2/4."""
    w_p = 0.5 * p2
    return w_p, p1 + w_p * w_p
