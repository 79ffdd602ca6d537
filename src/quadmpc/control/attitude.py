"""The robust attitude law on SO(3) (Sec. 3.2, Eqs. 22-33).

Eq. (27)::

    u = J [ dw^d - zeta + h_max sgn(w_e) + K1 w_e
            + (|theta_e| |w^d| + K2 theta_e^2) / |w_e|^2 w_e + K_R log(R_e) ]

with R_e = R^T R^d (Eq. 24), theta_e from Eq. (25), w_e = w^d - w (Eq. 26),
zeta = J^-1 (-w x J w) (Eq. 23) and log(R_e) from Eq. (28).

Departures from the printed law, each in docs/design/flatness-and-attitude.md "Attitude law":

* ``K_R``: the printed law has a unit gain on log(R_e), which with K1 = 10 leaves a
  slow pole near -0.1 1/s. ``K_R`` keeps the Lyapunov argument of Eq. (33) with
  V = K_R theta_e^2 / 2 + |w_e|^2 / 2; ``paper-literal`` uses K_R = 1.
* The term divided by |w_e|^2 is unbounded as w_e -> 0 with theta_e != 0; it is
  regularised to ``/ (|w_e|^2 + w_reg^2)``.
* ``sgn`` is replaced by ``tanh(w_e / sign_boundary)`` (a boundary layer), and
  h_max, which the paper does not give, bounds |J^-1 tau_dis|.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numba import njit

from .._nbvec import NB, cross, dot, mat_vec, vec3, write3
from ..so3 import angle_log_nb, log_so3, rotation_angle, rotation_error_nb

__all__ = ["AttitudeGains", "PROPOSED_GAINS", "PAPER_LITERAL_GAINS", "AttitudeLaw", "lyapunov", "LawParams",
           "torque_core", "eq27_core", "attitude_torque_nb"]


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


class LawParams(NamedTuple):
    """Eq. (27) constants as the compiled law reads them: inertia ``J`` (3, 3) kg m^2 and the
    :class:`AttitudeGains` (K1 1/s, K2, K_R 1/s^2, h_max rad/s^2, sign_boundary rad/s, w_reg rad/s)."""

    J: np.ndarray
    K1: float
    K2: float
    K_R: float
    h_max: float
    sign_boundary: float
    w_reg: float


class AttitudeLaw:
    """Eq. (27) for a vehicle with inertia ``J``."""

    def __init__(self, J, gains=PROPOSED_GAINS):
        self.J = np.asarray(J, dtype=float)
        self.gains = gains

    @property
    def params(self):
        """:class:`LawParams` of this law, for :func:`torque_core`."""
        g = self.gains
        return LawParams(np.array(self.J, dtype=float), float(g.K1), float(g.K2), float(g.K_R), float(g.h_max),
                         float(g.sign_boundary), float(g.w_reg))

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


# ---------------------------------------------------------------------------------------
# Compiled form (numba): Eq. (27) on tuples, for the controllers' kernels.
# ---------------------------------------------------------------------------------------
@njit(**NB)
def torque_core(R, w, d0, d1, d2, w_d, dw_d, law):
    """Eq. (27): the body torque (N m) as a 3-tuple. ``R`` the measured attitude (3, 3);
    ``d0, d1, d2`` the columns of R^d, ``w`` the measured rates, ``w_d``, ``dw_d`` as tuples;
    ``law`` a :class:`LawParams`."""
    theta, log_Re = angle_log_nb(rotation_error_nb(R, d0, d1, d2))   # Eqs. (24), (25), (28)
    return eq27_core(theta, log_Re, w, w_d, dw_d, law)


@njit(**NB)
def eq27_core(theta, xi, w, w_d, dw_d, law):
    """Eq. (27) from the attitude error: ``theta`` its angle (rad), ``xi`` the vector in the
    K_R term (log(R_e) in Eq. (28); a controller may give another error vector), ``w`` the
    measured rates, ``w_d``, ``dw_d`` the desired ones (body frame, tuples); ``law`` a
    :class:`LawParams`. The body torque (N m) as a 3-tuple."""
    w_e = (w_d[0] - w[0], w_d[1] - w[1], w_d[2] - w[2])               # Eq. (26)
    J = law.J
    cr = cross(w, mat_vec(J, w))
    zeta_J = (-cr[0], -cr[1], -cr[2])                                 # J zeta, Eq. (23)
    robust = (theta * math.sqrt(dot(w_d, w_d)) + law.K2 * theta * theta) / (dot(w_e, w_e) + law.w_reg * law.w_reg)
    hb, K1, K_R = law.h_max, law.K1, law.K_R
    b = law.sign_boundary
    dw_cmd = (dw_d[0] + hb * math.tanh(w_e[0] / b) + K1 * w_e[0] + robust * w_e[0] + K_R * xi[0],
              dw_d[1] + hb * math.tanh(w_e[1] / b) + K1 * w_e[1] + robust * w_e[1] + K_R * xi[1],
              dw_d[2] + hb * math.tanh(w_e[2] / b) + K1 * w_e[2] + robust * w_e[2] + K_R * xi[2])
    Jd = mat_vec(J, dw_cmd)                                           # Eq. (27)
    return (Jd[0] - zeta_J[0], Jd[1] - zeta_J[1], Jd[2] - zeta_J[2])


@njit(**NB)
def attitude_torque_nb(R, w, R_d, w_d, dw_d, law, out):
    """:meth:`AttitudeLaw.torque` into ``out`` (3,), N m: arrays in, ``law`` a :class:`LawParams`."""
    d0 = (R_d[0, 0], R_d[1, 0], R_d[2, 0])
    d1 = (R_d[0, 1], R_d[1, 1], R_d[2, 1])
    d2 = (R_d[0, 2], R_d[1, 2], R_d[2, 2])
    write3(out, torque_core(R, vec3(w), d0, d1, d2, vec3(w_d), vec3(dw_d), law))
