"""Differential flatness up to angular acceleration (Sec. 3.3, Eqs. 34-42).

From the flat outputs' derivatives (a, j, s and yaw, yaw rate, yaw acceleration) to
the thrust and its first two derivatives and to the desired attitude R^d, body rates
w^d and body angular acceleration dw^d that feed the attitude law of Eq. (27).

Singular places and how they are handled (docs/design.md "Flatness singularities"):

* Eq. (35) divides by |z_b x x_c|, which vanishes when the thrust is horizontal along
  x_c (the acrobatic loop of Eq. 47 at pitch 90 degrees), and the sign of
  z_b x x_c flips there, so Eq. (35) as printed turns R^d by 180 degrees about z_b
  mid-loop. We keep the branch continuous: y_b takes the sign that agrees with the
  previous y_b (``y_prev``); within ``eps_axis`` of the singular direction y_b is the
  previous y_b projected onto the plane normal to z_b.
* Eqs. (38) and (42) are evaluated as the first and second time derivatives of the
  yaw constraint x_c . y_b = 0 that Eq. (35) imposes; in Z-X-Y angles they are Eqs.
  (38) and (42) exactly, but written with dot products they lose the spurious
  singularity at roll 90 degrees (Z-X-Y gimbal lock, reached when the thrust is
  horizontal across x_c). They still divide by x_c . x_b = cos(theta), zero at pitch
  90 degrees (z_b parallel to x_c, the genuine singularity). The division is
  regularised, ``x / c -> x c / (c^2 + eps_cos^2)``, exact to relative eps^2/c^2
  elsewhere. Along a planar loop both numerators vanish there, so the result is exact.
* The thrust magnitude T enters Eq. (36) as 1/T. It is floored at ``m * c_min``.
* In acrobatic (inverted) flight the yaw constraint itself is dropped and the heading is
  transported with the thrust (:func:`flat_to_attitude_transported`): at pitch 90 degrees
  the regularised Eq. (38) still turned any out-of-plane component of the plan into a yaw
  spike that took the vehicle out of the loop's plane (docs/design.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..vehicle import G

__all__ = ["FlatState", "flat_to_attitude", "flat_to_attitude_transported"]

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class FlatState:
    """Desired inputs of the attitude loop.

    Attributes
    ----------
    thrust, thrust_rate, thrust_acc : float
        T (N), dT/dt (N/s), d^2T/dt^2 (N/s^2).
    R : (3, 3)
        Desired attitude R^d (body to world), Eq. (35).
    w : (3,)
        Desired body rates w^d, rad/s (Eqs. 36 and 38).
    dw : (3,)
        Desired body angular acceleration dw^d, rad/s^2 (Eqs. 39-42).
    euler : (3,)
        Z-X-Y angles (phi, theta, psi) of R^d used in Eqs. (37)-(42).
    """

    thrust: float
    thrust_rate: float
    thrust_acc: float
    R: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    euler: np.ndarray


def _reg_div(num, c, eps):
    return num * c / (c * c + eps * eps)


def flat_to_attitude_transported(a, j, s, mass, y_prev, g=G, c_min=1e-3):
    """Thrust, R^d, w^d and dw^d for acrobatic flight, with the heading transported.

    Eq. (35) fixes the heading by the yaw constraint x_c . y_b = 0, which is ill-posed where
    the thrust is horizontal along x_c (pitch 90 degrees): Eqs. (38) and (42) divide by
    cos(theta) there, and any out-of-plane component of the plan turns into a yaw spike.
    Through a loop the heading is instead carried along with the thrust direction (parallel
    transport): y_b is the previous y_b made orthogonal to the new z_b, and the body does not
    rotate about its own z axis, w_z^d = dw_z^d = 0. Eqs. (35)-(37) and (39)-(41) are
    unchanged; on a planar loop with constant yaw this is the same attitude as Eq. (35).
    """
    a, j, s = np.asarray(a, float), np.asarray(j, float), np.asarray(s, float)
    c = a + g * _E3
    c_norm = float(np.linalg.norm(c))
    T = mass * max(c_norm, c_min)
    z_b = c / c_norm if c_norm > 0.0 else np.cross(np.cross(y_prev, _E3), y_prev)
    z_b = z_b / np.linalg.norm(z_b)
    y_b = y_prev - (y_prev @ z_b) * z_b
    n = float(np.linalg.norm(y_b))
    if n < 1e-9:  # y_prev along the thrust: any y_b orthogonal to z_b continues
        y_b = np.cross(z_b, np.array([1.0, 0.0, 0.0]))
        n = float(np.linalg.norm(y_b))
    y_b = y_b / n
    x_b = np.cross(y_b, z_b)
    R = np.column_stack((x_b, y_b, z_b))
    T_dot = mass * (z_b @ j)                                     # Eq. (36)
    h = (mass / T) * (j - (z_b @ j) * z_b)
    w_B = np.array([-(h @ y_b), h @ x_b, 0.0])
    w_W = R @ w_B
    T_ddot = h @ (mass * j) + z_b @ (mass * s)                   # Eq. (40)
    zeta = (mass * s - T_ddot * z_b - 2.0 * T_dot * h - T * np.cross(w_W, h)) / T
    dw = np.array([-(zeta @ y_b), zeta @ x_b, 0.0])              # Eq. (41), no turn about z_b
    euler = np.array([np.arcsin(min(1.0, max(-1.0, R[2, 1]))), np.arctan2(-R[2, 0], R[2, 2]),
                      np.arctan2(-R[0, 1], R[1, 1])])
    return FlatState(T, T_dot, T_ddot, R, w_B, dw, euler)


def flat_to_attitude(a, j, s, yaw, yaw_rate, yaw_acc, mass, g=G, y_prev=None,
                     eps_axis=1e-6, eps_cos=1e-4, c_min=1e-3):
    """Map flat-output derivatives to thrust, R^d, w^d and dw^d.

    Parameters
    ----------
    a, j, s : (3,)
        Desired acceleration (m/s^2), jerk (m/s^3), snap (m/s^4), world frame.
    yaw, yaw_rate, yaw_acc : float
        psi (rad), its rate (rad/s) and acceleration (rad/s^2).
    mass : float, kg
    y_prev : (3,), optional
        The previous desired y_b. Given, R^d stays on the branch continuous with it
        (inverted flight, Eq. 47); omitted, Eq. (35) is used as printed, on its
        upright branch, with the vertical thrust component kept >= ``c_min``.

    Returns
    -------
    FlatState
    """
    a, j, s = np.asarray(a, float), np.asarray(j, float), np.asarray(s, float)
    c = a + g * _E3
    if y_prev is None and c[2] < c_min:
        # Upright flight: Eq. (35) as printed, whose branch flips if the thrust dips below
        # the horizon; keep it just above (only a between-samples dip of a plan does this).
        c[2] = c_min
    c_norm = float(np.linalg.norm(c))
    T = mass * max(c_norm, c_min)
    if c_norm > 0.0:
        z_b = c / c_norm                                          # Eq. (35)
    else:
        z_b = _E3.copy() if y_prev is None else np.cross(np.cross(y_prev, _E3), y_prev)
    cy, sy = np.cos(yaw), np.sin(yaw)
    x_c = np.array([cy, sy, 0.0])
    n = np.cross(z_b, x_c)
    n_norm = float(np.linalg.norm(n))
    if n_norm > eps_axis:
        y_b = n / n_norm                                          # Eq. (35)
        if y_prev is not None and y_b @ y_prev < 0.0:
            y_b = -y_b                                            # stay on the continuous branch
    else:
        ref = y_prev if y_prev is not None else np.array([-sy, cy, 0.0])
        y_b = ref - (ref @ z_b) * z_b
        y_b /= np.linalg.norm(y_b)
    x_b = np.cross(y_b, z_b)
    R = np.column_stack((x_b, y_b, z_b))

    # Eq. (38) is the derivative of the yaw constraint of Eq. (35), x_c . y_b = 0, written
    # with Z-X-Y angles (y_c . y_b = cos(phi), x_c . z_b = sin(theta), x_c . x_b = cos(theta)).
    # We use those dot products directly: the same equation, without the spurious
    # singularity of the Euler-angle form at roll 90 degrees (docs/design.md).
    y_c = np.array([-sy, cy, 0.0])
    xc_xb, xc_zb, yc_yb = x_c @ x_b, x_c @ z_b, y_c @ y_b

    # Eq. (36): first derivative
    T_dot = mass * (z_b @ j)
    h = (mass / T) * (j - (z_b @ j) * z_b)                       # h = w_W x z_b
    w_x, w_y = -(h @ y_b), h @ x_b
    w_z = _reg_div(yaw_rate * yc_yb + w_x * xc_zb, xc_xb, eps_cos)  # Eq. (38)
    w_B = np.array([w_x, w_y, w_z])
    w_W = R @ w_B

    # Eqs. (39)-(41): second derivative
    T_ddot = h @ (mass * j) + z_b @ (mass * s)                   # Eq. (40)
    zeta = (mass * s - T_ddot * z_b - 2.0 * T_dot * h - T * np.cross(w_W, h)) / T
    dw_x, dw_y = -(zeta @ y_b), zeta @ x_b                       # Eq. (41)

    # Eq. (42): second derivative of x_c . y_b = 0, with dy_b = R (w x e_y) and
    # ddy_b = R (w x (w x e_y)) + R (dw x e_y).
    w_x_ey = np.array([-w_z, 0.0, w_x])
    dy_b = R @ w_x_ey
    ddx_c = yaw_acc * y_c - yaw_rate * yaw_rate * x_c
    num = (ddx_c @ y_b + 2.0 * yaw_rate * (y_c @ dy_b) + x_c @ (R @ np.cross(w_B, w_x_ey))
           + dw_x * xc_zb)
    dw_z = _reg_div(num, xc_xb, eps_cos)                         # Eq. (42)
    euler = np.array([np.arcsin(min(1.0, max(-1.0, R[2, 1]))), np.arctan2(-R[2, 0], R[2, 2]),
                      np.arctan2(-R[0, 1], R[1, 1])])
    return FlatState(T, T_dot, T_ddot, R, w_B, np.array([dw_x, dw_y, dw_z]), euler)
