"""Traction motor: the steady-state PSAT model of thesis Eqs. 2.1-2.2, with its type's shape.

    T = theta * I_max * V / Omega,  |T| <= T_max * tau_max(w),  w = Omega * T_max / P_max
    I = (T * Omega + P_loss(T, Omega)) / V

tau_max(w) and P_loss are the dimensionless curves of the machine's type (PM field weakening,
induction breakdown, copper and iron losses: `motor_shape`), set by the shape parameters chi,
k_bd, k_cu and k_fe. With chi <= 1, k_bd >= w^2 and no losses this is Eqs. 2.1-2.2 exactly; a
hand-made rating without them gets those values.

Written so that no finite input yields NaN or inf:
- Below saturation and without losses I = theta * I_max exactly, also the limit V -> 0.
- Omega = 0 (stall) takes the limit Omega -> 0+: torque saturates at +-T_max with the sign
  of theta * V; the current is the copper loss over V.
- The current is held within +-I_max: a drive draws its losses inside its current rating
  (and a bus near 0 V cannot ask for more).
- theta is held within [-1, 1], its range in PSAT (torque command T_ref / T_max).
"""

from __future__ import annotations

import math
from typing import Any

from hilmesh.components import motor_shape
from hilmesh.components.common import ModelBase, bad_input, no_conditions
from hilmesh.components.tables import value
from hilmesh.similitude.spec import Rating, Spec

# The shape of Eqs. 2.1-2.2 (ideal field weakening, no breakdown, no losses).
THESIS_SHAPE = {"chi": 1.0, "k_bd": math.inf, "k_cu": 0.0, "k_fe": 0.0}


class MotorModel(ModelBase):
    """Eqs. 2.1-2.2 with the machine's envelope and losses, for one rating; stateless."""

    kind = "motor"

    def __init__(self, rating: Rating, spec: Spec | None = None) -> None:
        super().__init__(rating, spec)
        self.I_max = value(rating, "I_max")
        self.P_max = value(rating, "P_max")
        self.T_max = value(rating, "T_max")
        shape = {k: _shape(rating, k, v) for k, v in THESIS_SHAPE.items()}
        self.chi, self.k_bd = shape["chi"], shape["k_bd"]
        self.k_cu, self.k_fe = shape["k_cu"], shape["k_fe"]
        self._w_per_omega = self.T_max / self.P_max
        self._lossless = self.k_cu == 0.0 and self.k_fe == 0.0

    def initial(self, **conditions: float) -> None:
        no_conditions(self.kind, conditions, ())
        return None

    def step(self, state: None, inputs: Any, dt: float) -> tuple[None, dict[str, float]]:
        return None, self.outputs(inputs["V"], inputs["Omega"], inputs["theta"])

    def torque_limit(self, omega: float) -> float:
        """The envelope T_max * tau_max(w) at shaft speed omega (rad/s, either sign)."""
        speed = abs(omega)
        w = speed * self._w_per_omega
        if w <= 1.0:
            return self.T_max
        shape = min(self.k_bd / w / w, motor_shape.field_weakening(w, self.chi))
        return min(self.P_max / speed, self.T_max * shape)

    def loss(self, torque: float, omega: float) -> float:
        """Losses (W) at one operating point."""
        tau = torque / self.T_max
        w = min(abs(omega) * self._w_per_omega, 1e12)
        return self.P_max * motor_shape.loss(tau, w, self.k_cu, self.k_fe)

    def outputs(self, voltage: float, omega: float, theta: float) -> dict[str, float]:
        """I and T for one operating point (the whole model; dt plays no part)."""
        for name, v in (("V", voltage), ("Omega", omega), ("theta", theta)):
            if not -math.inf < v < math.inf:
                raise bad_input(self.kind, name, v)
        if theta > 1.0:
            theta = 1.0
        elif theta < -1.0:
            theta = -1.0
        i_unsat = theta * self.I_max
        p_unsat = i_unsat * voltage  # = T_unsat * Omega; may overflow to +-inf, never NaN
        if omega == 0.0:
            torque = 0.0 if p_unsat == 0.0 else math.copysign(self.T_max, p_unsat)
            return {"I": self._current(0.0, torque, 0.0, voltage), "T": torque}
        t_lim = self.torque_limit(omega)
        torque = p_unsat / omega
        if t_lim < self.T_max and t_lim * abs(omega) < self.P_max:
            # Above the corner theta is a fraction of the power the machine has at this speed
            # (theta = T_ref / T_max(Omega), Eq. 2.1's I_max*V/Omega being T_max(Omega) where the
            # machine keeps rated power): a machine past its constant-power range gives less.
            torque *= t_lim * abs(omega) / self.P_max
        if -t_lim <= torque <= t_lim:
            if self._lossless:
                return {"I": i_unsat, "T": torque}
            return {"I": self._current(p_unsat, torque, omega, voltage), "T": torque}
        torque = math.copysign(t_lim, torque)
        return {"I": self._current(torque * omega, torque, omega, voltage), "T": torque}

    def _current(self, shaft: float, torque: float, omega: float, voltage: float) -> float:
        """(shaft power + losses) / V, held within +-I_max."""
        if self._lossless:
            # Saturated: |shaft| < |theta| * I_max * |V| with V != 0, so |I| < I_max already.
            return shaft / voltage if shaft != 0.0 else 0.0
        p = shaft + self.loss(torque, omega)
        if voltage == 0.0:  # the limit V -> 0+ of p / V, held
            return 0.0 if p == 0.0 else math.copysign(self.I_max, p)
        current = p / voltage
        if current > self.I_max:
            return self.I_max
        if current < -self.I_max:
            return -self.I_max
        return current

    def observe(self, state: None) -> dict[str, float]:
        return {}


def _shape(rating: Rating, name: str, default: float) -> float:
    """A shape parameter (>= 0), or Eqs. 2.1-2.2's value for a rating that has none."""
    if name not in rating.values:
        return default
    return value(rating, name, positive=False) if name in ("k_cu", "k_fe") else value(rating, name)
