"""The dimensionless curves of a traction motor: its torque-speed envelope and its losses.

In the pi-variables of thesis Table 2-2 (tau = T/T_max, w = Omega*T_max/P_max, so the corner
speed is w = 1) a motor type has its own curves; two machines of one type and one set of shape
groups are the same machine at two sizes. The curves are physical models, not fits:

- Envelope, tau_max(w) = min(1, 1/w, field(w; chi), k_bd/w^2):
  * 1 and 1/w: the current limit and the drive's power limit P_max (thesis Eq. 2.2);
  * field(w; chi): a non-salient PM synchronous machine with voltage and current limits,
    stator resistance neglected (Soong and Miller's field-weakening analysis), chi = its
    characteristic current psi_m/L_d over the rated current. chi <= 1: the flux can be weakened
    to any speed and power never falls below rated (the power limit binds); chi > 1: torque falls
    to zero at w = sqrt(1 + chi^2)/(chi - 1);
  * k_bd/w^2: an induction machine above its corner speed is voltage-limited, and its
    breakdown (pull-out) torque falls as (V/omega)^2; k_bd is the breakdown torque at the corner
    over T_max, so constant power holds up to w = k_bd and torque falls as 1/w^2 beyond.
- Losses over P_max, p = k_cu*tau^2 + k_fe*|w| (the copper loss of the torque-making current and
  the speed-proportional iron loss of the classic motor loss model, P = k_c T^2 + k_i omega + C,
  windage and the constant term left out): a PM machine has little copper loss for its torque
  (no magnetising current, no rotor bars) but its magnets' iron loss at any speed, torque or not;
  an induction machine the reverse (its slip and magnetising losses are copper losses, and at
  light load it lowers its flux).
Pure functions of floats: the model calls them once per step.
"""

from __future__ import annotations

import math


def field_weakening(w: float, chi: float) -> float:
    """Peak torque over rated of the non-salient PM machine at speed w (w >= 0, corner = 1)."""
    if w <= 1.0:
        return 1.0
    norm = math.sqrt(1.0 + chi * chi)
    psi, ind = chi / norm, 1.0 / norm  # per unit: psi^2 + L^2 = 1 puts the corner at w = 1
    top_q = 1.0 / (w * ind)  # highest point of the voltage circle, at i_d = -chi
    if chi * chi + top_q * top_q <= 1.0:
        return top_q  # voltage limit alone (inside the current limit)
    i_d = (1.0 / (w * w) - 1.0) / (2.0 * psi * ind)  # both limits meet
    if chi <= 1.0:  # power never below rated (exactly; kept so where 1/w^2 rounds away)
        return max(math.sqrt(max(0.0, 1.0 - i_d * i_d)), 1.0 / w)
    if i_d <= -1.0:
        return 0.0
    return math.sqrt(1.0 - i_d * i_d)


def envelope(w: float, chi: float, k_bd: float) -> float:
    """tau_max(w): the largest |T|/T_max the machine gives at |w| (see the module docstring)."""
    w = abs(w)
    if w <= 1.0:
        return 1.0
    return min(1.0 / w, k_bd / w / w, field_weakening(w, chi))


def top_speed(chi: float, k_bd: float) -> float:
    """The w where the envelope reaches zero (inf: never; only a PM machine with chi > 1 does)."""
    if chi <= 1.0:
        return math.inf
    return math.sqrt(1.0 + chi * chi) / (chi - 1.0)


def loss(tau: float, w: float, k_cu: float, k_fe: float) -> float:
    """Losses over P_max at tau = T/T_max and speed w."""
    return k_cu * tau * tau + k_fe * abs(w)


def efficiency(tau: float, w: float, k_cu: float, k_fe: float) -> float:
    """Shaft power over electrical power, motoring (tau, w > 0): tau*w / (tau*w + losses)."""
    p = tau * w
    if p <= 0.0:
        return 0.0
    return p / (p + loss(tau, w, k_cu, k_fe))
