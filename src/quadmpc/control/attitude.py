"""The robust attitude law on SO(3) (Sec. 3.2, Eqs. 22-33).

Eq. (27)::

    u = J [ dw^d - zeta + h_max sgn(w_e) + K1 w_e
            + (|theta_e| |w^d| + K2 theta_e^2) / |w_e|^2 w_e + K_R log(R_e) ]

with R_e = R^T R^d (Eq. 24), theta_e from Eq. (25), w_e = w^d - w (Eq. 26),
zeta = J^-1 (-w x J w) (Eq. 23) and log(R_e) from Eq. (28).

Departures from the printed law, each in docs/design.md "Attitude law":

* ``K_R``: the printed law has a unit gain on log(R_e), which with K1 = 10 leaves a
  slow pole near -0.1 1/s. ``K_R`` keeps the Lyapunov argument of Eq. (33) with
  V = K_R theta_e^2 / 2 + |w_e|^2 / 2; ``paper-literal`` uses K_R = 1.
* The term divided by |w_e|^2 is unbounded as w_e -> 0 with theta_e != 0; it is
  regularised to ``/ (|w_e|^2 + w_reg^2)``.
* ``sgn`` is replaced by ``tanh(w_e / sign_boundary)`` (a boundary layer), and
  h_max, which the paper does not give, bounds |J^-1 tau_dis|.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..so3 import log_so3, rotation_angle

__all__ = ["AttitudeGains", "PROPOSED_GAINS", "PAPER_LITERAL_GAINS", "AttitudeLaw", "lyapunov"]


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of Eq. (27).

    Attributes
    ----------
    K1 : float, 1/s. Rate-error gain (Table 2: 10).
    K2 : float, 1/s^2 ... as printed (Table 2: 10).
    K_R : float, 1/s^2. Gain on log(R_e); 1 is the law as printed.
    h_max : float, rad/s^2. Bound on the disturbance term h = J^-1 tau_dis (Eq. 23).
    sign_boundary : float, rad/s. Width of the tanh boundary layer replacing sgn.
    w_reg : float, rad/s. Regularisation of the 1/|w_e|^2 term.
    """

    K1: float = 10.0
    K2: float = 10.0
    K_R: float = 50.0
    h_max: float = 1.0
    sign_boundary: float = 0.1
    w_reg: float = 0.5

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"attitude gain {f.name}: must be finite and >= 0, got {v}")
        if self.sign_boundary <= 0 or self.w_reg <= 0:
            raise ValueError("attitude gains sign_boundary and w_reg must be positive")


PROPOSED_GAINS = AttitudeGains()
PAPER_LITERAL_GAINS = AttitudeGains(K_R=1.0)


def lyapunov(R, R_des, w, w_des, K_R=1.0):
    """V of Eq. (30), generalised to V = K_R theta_e^2 / 2 + |w_e|^2 / 2."""
    th = rotation_angle(R.T @ R_des)
    w_e = np.asarray(w_des) - np.asarray(w)
    return 0.5 * K_R * th * th + 0.5 * float(w_e @ w_e)


class AttitudeLaw:
    """Eq. (27) for a vehicle with inertia ``J``."""

    def __init__(self, J, gains=PROPOSED_GAINS):
        self.J = np.asarray(J, dtype=float)
        self.gains = gains

    def torque(self, R, w, R_des, w_des, dw_des):
        """Body torque (N m) from the measured attitude R and rates w (rad/s)."""
        g = self.gains
        R_e = R.T @ R_des                                   # Eq. (24)
        theta_e = rotation_angle(R_e)                       # Eq. (25)
        log_Re = log_so3(R_e)                               # Eq. (28)
        w_e = w_des - w                                     # Eq. (26)
        Jw = self.J @ w
        zeta_J = -np.cross(w, Jw)                           # J zeta, Eq. (23)
        robust = (theta_e * np.linalg.norm(w_des) + g.K2 * theta_e * theta_e) / (w_e @ w_e + g.w_reg ** 2)
        dw_cmd = (dw_des + g.h_max * np.tanh(w_e / g.sign_boundary) + g.K1 * w_e
                  + robust * w_e + g.K_R * log_Re)          # Eq. (27)
        return self.J @ dw_cmd - zeta_J
