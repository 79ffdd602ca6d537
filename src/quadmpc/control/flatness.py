"""Differential flatness up to angular acceleration (Sec. 3.3, Eqs. 34-42).

From the flat outputs' derivatives (a, j, s and yaw, yaw rate, yaw acceleration) to
the thrust and its first two derivatives and to the desired attitude R^d, body rates
w^d and body angular acceleration dw^d that feed the attitude law of Eq. (27).

Singular places and how they are handled (docs/design/flatness-and-attitude.md "Flatness singularities"):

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
  spike that took the vehicle out of the loop's plane (docs/design/flatness-and-attitude.md
  "Flatness through the loop").
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from .._nbvec import NB, cross, dot, mat_cols_vec, norm, pymax, pymin, vec3, write3, write_cols
from ..vehicle import G

__all__ = ["FlatState", "flat_to_attitude", "flat_to_attitude_transported", "FlatParams", "flat_params",
           "flat_core", "flat_to_attitude_nb"]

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


def flat_to_attitude(a, j, s, yaw, yaw_rate, yaw_acc, mass, g=G, *, y_prev=None,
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
    # singularity of the Euler-angle form at roll 90 degrees (docs/design/flatness-and-attitude.md
    # "Flatness singularities").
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


# ---------------------------------------------------------------------------------------
# Compiled form (numba): the same formulas on tuples, for the controllers' kernels.
# flat_core is flat_to_attitude (and, with ``transport``, flat_to_attitude_transported);
# tests/test_flatness.py compares them with round-off bounds derived at each input.
# ---------------------------------------------------------------------------------------
class FlatParams(NamedTuple):
    """Flatness constants: ``mass`` (kg) and flat_to_attitude's ``g`` (m/s^2),
    ``eps_axis`` (-), ``eps_cos`` (-) and ``c_min`` (m/s^2)."""

    mass: float
    g: float
    eps_axis: float
    eps_cos: float
    c_min: float


def flat_params(mass, **overrides):
    """:class:`FlatParams` with flat_to_attitude's own defaults (read from its signature,
    so they cannot drift), optionally overridden by keyword."""
    sig = inspect.signature(flat_to_attitude).parameters
    vals = {k: float(overrides.pop(k, sig[k].default)) for k in ("g", "eps_axis", "eps_cos", "c_min")}
    if overrides:
        raise TypeError(f"flat_params: unknown parameter(s) {', '.join(overrides)}")
    return FlatParams(float(mass), **vals)


@njit(**NB)
def reg_div_nb(num, c, eps):
    return num * c / (c * c + eps * eps)


@njit(**NB)
def first_derivative_nb(z_b, j, mass, T):
    """Eq. (36): T_dot and h = (m / T) (j - (z_b . j) z_b), the rate of z_b (w x z_b)."""
    zj = dot(z_b, j)
    mT = mass / T
    h = (mT * (j[0] - zj * z_b[0]), mT * (j[1] - zj * z_b[1]), mT * (j[2] - zj * z_b[2]))
    return mass * zj, h


@njit(**NB)
def second_derivative_nb(z_b, h, j, s, mass, T, T_dot, w_W):
    """Eqs. (39)-(40): T_ddot and zeta, the part of d^2 z_b / dt^2 that dw x z_b makes."""
    mj = (mass * j[0], mass * j[1], mass * j[2])
    ms = (mass * s[0], mass * s[1], mass * s[2])
    T_ddot = dot(h, mj) + dot(z_b, ms)                             # Eq. (40)
    wh = cross(w_W, h)
    tT = 2.0 * T_dot
    zeta = ((ms[0] - T_ddot * z_b[0] - tT * h[0] - T * wh[0]) / T,
            (ms[1] - T_ddot * z_b[1] - tT * h[1] - T * wh[1]) / T,
            (ms[2] - T_ddot * z_b[2] - tT * h[2] - T * wh[2]) / T)
    return T_ddot, zeta


@njit(**NB)
def frame_euler_nb(x_b, y_b, z_b):
    """Z-X-Y Euler angles (roll, pitch, yaw) of the frame, Sec. 2."""
    return (math.asin(pymin(1.0, pymax(-1.0, y_b[2]))), math.atan2(-x_b[2], z_b[2]),
            math.atan2(-y_b[0], y_b[1]))


@njit(**NB)
def flat_transported_nb(z_b, j, s, mass, T, y_prev):
    """flatness.flat_to_attitude_transported after z_b and T: the heading carried along."""
    nz = norm(z_b)
    z_b = (z_b[0] / nz, z_b[1] / nz, z_b[2] / nz)
    pz = dot(y_prev, z_b)
    yb = (y_prev[0] - pz * z_b[0], y_prev[1] - pz * z_b[1], y_prev[2] - pz * z_b[2])
    n = norm(yb)
    if n < 1e-9:
        yb = cross(z_b, (1.0, 0.0, 0.0))
        n = norm(yb)
    y_b = (yb[0] / n, yb[1] / n, yb[2] / n)
    x_b = cross(y_b, z_b)
    T_dot, h = first_derivative_nb(z_b, j, mass, T)                    # Eq. (36)
    w_B = (-dot(h, y_b), dot(h, x_b), 0.0)
    w_W = mat_cols_vec(x_b, y_b, z_b, w_B)
    T_ddot, zeta = second_derivative_nb(z_b, h, j, s, mass, T, T_dot, w_W)
    dw_B = (-dot(zeta, y_b), dot(zeta, x_b), 0.0)                 # Eq. (41)
    return T, T_dot, T_ddot, x_b, y_b, z_b, w_B, dw_B, frame_euler_nb(x_b, y_b, z_b)


@njit(**NB)
def flat_core(a, j, s, yaw, yaw_rate, yaw_acc, mass, g, y_prev, use_prev,
               eps_axis, eps_cos, c_min, transport=False):
    """flat_to_attitude on tuples; returns (T, T_dot, T_ddot, x_b, y_b, z_b, w_B, dw_B, euler).
    With ``transport`` (and ``use_prev``) flat_to_attitude_transported instead."""
    cx, cy, cz = a[0] + 0.0, a[1] + 0.0, a[2] + g      # c = a + g e3
    if not use_prev and cz < c_min:
        cz = c_min                                      # the upright clamp
    c_norm = math.sqrt(cx * cx + cy * cy + cz * cz)
    T = mass * pymax(c_norm, c_min)
    if c_norm > 0.0:
        z_b = (cx / c_norm, cy / c_norm, cz / c_norm)   # Eq. (35)
    elif not use_prev:
        z_b = (0.0, 0.0, 1.0)
    else:
        z_b = cross(cross(y_prev, (0.0, 0.0, 1.0)), y_prev)
    if transport and use_prev:  # acrobatic flight: flatness.flat_to_attitude_transported
        return flat_transported_nb(z_b, j, s, mass, T, y_prev)
    cyaw, syaw = math.cos(yaw), math.sin(yaw)
    x_c = (cyaw, syaw, 0.0)
    n = cross(z_b, x_c)
    n_norm = norm(n)
    if n_norm > eps_axis:
        y_b = (n[0] / n_norm, n[1] / n_norm, n[2] / n_norm)   # Eq. (35)
        if use_prev and dot(y_b, y_prev) < 0.0:
            y_b = (-y_b[0], -y_b[1], -y_b[2])           # stay on the continuous branch
    else:
        ref = y_prev if use_prev else (-syaw, cyaw, 0.0)
        rz = dot(ref, z_b)
        yb = (ref[0] - rz * z_b[0], ref[1] - rz * z_b[1], ref[2] - rz * z_b[2])
        nb = norm(yb)
        y_b = (yb[0] / nb, yb[1] / nb, yb[2] / nb)
    x_b = cross(y_b, z_b)

    y_c = (-syaw, cyaw, 0.0)
    xc_xb, xc_zb, yc_yb = dot(x_c, x_b), dot(x_c, z_b), dot(y_c, y_b)

    # Eq. (36): first derivative
    T_dot, h = first_derivative_nb(z_b, j, mass, T)
    w_x, w_y = -dot(h, y_b), dot(h, x_b)
    w_z = reg_div_nb(yaw_rate * yc_yb + w_x * xc_zb, xc_xb, eps_cos)   # Eq. (38)
    w_B = (w_x, w_y, w_z)
    w_W = mat_cols_vec(x_b, y_b, z_b, w_B)

    # Eqs. (39)-(41): second derivative
    T_ddot, zeta = second_derivative_nb(z_b, h, j, s, mass, T, T_dot, w_W)
    dw_x, dw_y = -dot(zeta, y_b), dot(zeta, x_b)                   # Eq. (41)

    # Eq. (42): second derivative of x_c . y_b = 0
    w_x_ey = (-w_z, 0.0, w_x)
    dy_b = mat_cols_vec(x_b, y_b, z_b, w_x_ey)
    r2 = yaw_rate * yaw_rate
    ddx_c = (yaw_acc * y_c[0] - r2 * x_c[0], yaw_acc * y_c[1] - r2 * x_c[1],
             yaw_acc * y_c[2] - r2 * x_c[2])
    num = (dot(ddx_c, y_b) + 2.0 * yaw_rate * dot(y_c, dy_b)
           + dot(x_c, mat_cols_vec(x_b, y_b, z_b, cross(w_B, w_x_ey))) + dw_x * xc_zb)
    dw_z = reg_div_nb(num, xc_xb, eps_cos)                             # Eq. (42)
    return T, T_dot, T_ddot, x_b, y_b, z_b, w_B, (dw_x, dw_y, dw_z), frame_euler_nb(x_b, y_b, z_b)


@njit(**NB)
def flat_to_attitude_nb(a, j, s, yaw, yaw_rate, yaw_acc, mass, y_prev, use_prev,
                        out_R, out_w, out_dw, out_euler, g, eps_axis, eps_cos, c_min):
    """Thrust, R^d, w^d and dw^d from the flat outputs: flat_to_attitude (Eqs. 35-42).

    Parameters
    ----------
    a, j, s : ndarray, shape (3,)
        Desired acceleration (m/s^2), jerk (m/s^3), snap (m/s^4), world frame.
    yaw, yaw_rate, yaw_acc : float
        rad, rad/s, rad/s^2.
    mass : float
        kg.
    y_prev : ndarray, shape (3,)
        Previous desired y_b; read only if ``use_prev`` (Python's ``y_prev=None`` is
        ``use_prev=False``). Copied before any output is written, so it may be a view
        of ``out_R`` (``out_R[:, 1]``).
    use_prev : bool
    out_R : ndarray, shape (3, 3)
        Written: R^d, body to world (FlatState.R).
    out_w, out_dw, out_euler : ndarray, shape (3,)
        Written: w^d (rad/s), dw^d (rad/s^2), Z-X-Y angles (rad), as in FlatState.
    g, eps_axis, eps_cos, c_min : float
        flat_to_attitude's keyword arguments (:func:`flat_params` gives its defaults).

    Returns
    -------
    thrust, thrust_rate, thrust_acc : float
        N, N/s, N/s^2.
    """
    yp = (y_prev[0], y_prev[1], y_prev[2])
    T, T_dot, T_ddot, x_b, y_b, z_b, w_B, dw_B, euler = flat_core(
        vec3(a), vec3(j), vec3(s), yaw, yaw_rate, yaw_acc, mass, g, yp, use_prev,
        eps_axis, eps_cos, c_min)
    write_cols(out_R, x_b, y_b, z_b)
    write3(out_w, w_B)
    write3(out_dw, dw_B)
    write3(out_euler, euler)
    return T, T_dot, T_ddot
