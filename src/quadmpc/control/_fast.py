"""Compiled attitude-rate step of the cascade (numba), for real-time speed (issue 5).

The same arithmetic as the Python chain that :meth:`MPCController.update
<quadmpc.control.controllers.MPCController.update>` runs at 200 Hz, one stage per
function, and all of it fused in :func:`attitude_step`:

1. :func:`plan_eval`: :meth:`Plan.evaluate <quadmpc.control.mpc.Plan.evaluate>`, the
   exact quartic of the MPC plan between samples (Eqs. 9-10);
2. :func:`flat_to_attitude_nb`: :func:`~quadmpc.control.flatness.flat_to_attitude`,
   Sec. 3.3, Eqs. (35)-(42), with its regularisation, upright clamp and branch continuity;
3. :func:`attitude_torque_nb`: :meth:`AttitudeLaw.torque
   <quadmpc.control.attitude.AttitudeLaw.torque>`, Sec. 3.2, Eq. (27) with the log map of
   Eq. (28) as :func:`~quadmpc.so3.log_so3` (series near 0, columns of (R_e + I)/2 near pi);
4. :func:`allocate_nb`: :meth:`Allocator.solve <quadmpc.control.allocation.Allocator.solve>`,
   Sec. 3.4, Eq. (43), the same primal active-set iteration on the same precomputed face
   pseudo-inverses (same tie-breaking: first index wins);
5. :func:`motor_lead_nb`: :meth:`MotorLead.command <quadmpc.control.controllers.MotorLead.command>`.

Each stage evaluates the same formulas as its Python reference, in IEEE double with no
reassociation and no fused multiply-add, every sum left to right. The Python chain's numpy
products (``@``, ``dot``) go through whatever BLAS kernel numpy meets, with its own
summation order and FMA use, so the two agree to round-off, not bit for bit; the tests
(``tests/test_fast_kernels.py``) judge the agreement against round-off bounds derived from
each quantity's conditioning at the input (``tests/roundoff.py``), which grow near the
singular branches: the regularised 1 / cos(theta) of Eqs. (38) and (42), arccos of Eq. (25)
near theta_e = 0 and pi, a demand on a motor limit in Eq. (43). Nothing here imitates a
particular BLAS's summation order.

Inside, 3- and 4-vectors are numba tuples (registers, no heap); the public functions
take plain float64 arrays and scalars and write into caller-provided ``out`` arrays, so
no call allocates. Parameters that Python keeps as defaults or module constants
(flatness epsilons, the allocator's multiplier tolerance and iteration cap) are passed in
as arguments, read from the Python objects by the helpers below: numba freezes globals
at compile time and ``cache=True`` would not notice a change in another module.

Python behaviour reproduced as it is, not corrected here (reported with issue 5):
``flat_to_attitude`` at exactly zero thrust with ``y_prev`` takes z_b = (y_prev x e3) x
y_prev, which is not normalised (R^d is then not a rotation; zero if y_prev = e3);
``log_so3`` near pi reads the axis from (R + I)/2, which still holds the antisymmetric
part, so its error is O(pi - theta) (about 2e-3 rad just inside the 1e-3 switch);
``rotation_angle`` maps a NaN matrix to pi (Python's ``max(-1.0, nan)`` is -1.0).

Python helpers (not compiled) build the argument groups from the Python objects:
:func:`plan_arrays`, :func:`flat_params`, :func:`law_params`, :func:`allocator_arrays`,
:func:`lead_params` and :func:`step_constants` (all constants of :func:`attitude_step`
for an :class:`~quadmpc.control.controllers.MPCController`, in argument order)::

    k = step_constants(ctrl)
    pa = plan_arrays(ctrl.plan_)                  # once per MPC solve
    thrust, saturated = attitude_step(t, meas.R, meas.w, ref.yaw, ref.yaw_rate, ref.yaw_acc,
                                      0.0, 0.0, 0.0, *pa, have_prev, y_prev, rpm_pred,
                                      rpm_rate, rpm, torque, R_des, w_des, dw_des,
                                      p_des, v_des, a_des, *k)
"""
from __future__ import annotations

import inspect
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .allocation import _MAX_ITER, _MULT_RTOL, AllocationError
from .flatness import flat_to_attitude

__all__ = ["plan_eval", "flat_to_attitude_nb", "attitude_torque_nb", "allocate_nb",
           "motor_lead_nb", "attitude_step", "PlanArrays", "FlatParams", "LawParams",
           "AllocatorArrays", "LeadParams", "StepConstants", "plan_arrays", "flat_params",
           "law_params", "allocator_arrays", "lead_params", "step_constants"]

_NB = dict(cache=True, fastmath=False)  # IEEE arithmetic: no reassociation, no FMA contraction


# ---------------------------------------------------------------------------
# Small vector helpers on tuples (Python's evaluation order, numpy's formulas)
# ---------------------------------------------------------------------------
@njit(**_NB)
def _pymax(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a`` (so a NaN ``a`` stays)."""
    return b if b > a else a


@njit(**_NB)
def _pymin(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@njit(**_NB)
def _npclip(x, lo, hi):
    """``np.clip`` of a float (NaN propagates)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@njit(**_NB)
def _vec3(v):
    return (v[0], v[1], v[2])


@njit(**_NB)
def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@njit(**_NB)
def _norm(u):
    return math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])


@njit(**_NB)
def _cross(u, v):
    # numpy's np.cross: (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0)
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


@njit(**_NB)
def _mat_cols_vec(c0, c1, c2, v):
    """``R @ v`` for ``R`` given by its columns ``c0, c1, c2``."""
    return (c0[0] * v[0] + c1[0] * v[1] + c2[0] * v[2],
            c0[1] * v[0] + c1[1] * v[1] + c2[1] * v[2],
            c0[2] * v[0] + c1[2] * v[1] + c2[2] * v[2])


@njit(**_NB)
def _mat_vec(M, v):
    """``M @ v`` for a (3, 3) array ``M``."""
    return (M[0, 0] * v[0] + M[0, 1] * v[1] + M[0, 2] * v[2],
            M[1, 0] * v[0] + M[1, 1] * v[1] + M[1, 2] * v[2],
            M[2, 0] * v[0] + M[2, 1] * v[1] + M[2, 2] * v[2])


@njit(**_NB)
def _set4(t, i, v):
    """The 4-tuple ``t`` with entry ``i`` replaced by ``v``."""
    return (v if i == 0 else t[0], v if i == 1 else t[1], v if i == 2 else t[2],
            v if i == 3 else t[3])


@njit(**_NB)
def _write3(out, v):
    out[0] = v[0]
    out[1] = v[1]
    out[2] = v[2]


@njit(**_NB)
def _write_cols(out, c0, c1, c2):
    for i in range(3):
        out[i, 0] = c0[i]
        out[i, 1] = c1[i]
        out[i, 2] = c2[i]


# ---------------------------------------------------------------------------
# 1. Plan evaluation (Plan.evaluate)
# ---------------------------------------------------------------------------
@njit(**_NB)
def _plan_core(t, t0, Ts, states, snaps):
    """(p, v, a, j, s) of the plan at ``t``, each a 3-tuple (world frame)."""
    N = snaps.shape[0]
    # a time within round-off of a sample belongs to the interval it starts
    kf = math.floor((t - t0) / Ts + 1e-9)
    if not kf >= 0.0:   # also NaN: numpy's int cast gives INT_MIN there, clipped to 0
        kf = 0.0
    if kf > N:
        kf = float(N)
    k = int(kf)
    tau = t - (t0 + k * Ts)
    ks = min(k, N - 1)
    px, vx, ax, jx, sx = _axis(states, snaps, k, ks, 0, tau)
    py, vy, ay, jy, sy = _axis(states, snaps, k, ks, 1, tau)
    pz, vz, az, jz, sz = _axis(states, snaps, k, ks, 2, tau)
    return (px, py, pz), (vx, vy, vz), (ax, ay, az), (jx, jy, jz), (sx, sy, sz)


@njit(**_NB)
def _axis(states, snaps, k, ks, i, tau):
    """One axis of Plan.evaluate: exactly its Horner forms."""
    p0, v0, a0, j0 = states[k, i, 0], states[k, i, 1], states[k, i, 2], states[k, i, 3]
    s = snaps[ks, i]
    p = p0 + tau * (v0 + tau * (a0 / 2.0 + tau * (j0 / 6.0 + tau * s / 24.0)))
    v = v0 + tau * (a0 + tau * (j0 / 2.0 + tau * s / 6.0))
    a = a0 + tau * (j0 + tau * s / 2.0)
    j = j0 + tau * s
    return p, v, a, j, s


@njit(**_NB)
def plan_eval(t, t0, Ts, states, snaps, out_p, out_v, out_a, out_j, out_s):
    """Position, velocity, acceleration, jerk and snap of a plan at ``t``: Plan.evaluate.

    Parameters
    ----------
    t : float
        Time, s.
    t0, Ts : float
        The plan's start time and sample interval, s.
    states : ndarray, shape (N+1, 3, 4)
        Per sample k and axis (x, y, z): [p, v, a, j] at t0 + k Ts (``Plan.states()``).
    snaps : ndarray, shape (N, 3)
        Snap over [t0 + k Ts, t0 + (k+1) Ts), m/s^4 (``Plan.snaps``).
    out_p, out_v, out_a, out_j, out_s : ndarray, shape (3,)
        Written: m, m/s, m/s^2, m/s^3, m/s^4 (world frame).
    """
    p, v, a, j, s = _plan_core(t, t0, Ts, states, snaps)
    _write3(out_p, p)
    _write3(out_v, v)
    _write3(out_a, a)
    _write3(out_j, j)
    _write3(out_s, s)


# ---------------------------------------------------------------------------
# 2. Flatness (flat_to_attitude, Eqs. 35-42)
# ---------------------------------------------------------------------------
@njit(**_NB)
def _reg_div(num, c, eps):
    return num * c / (c * c + eps * eps)


@njit(**_NB)
def _first_derivative(z_b, j, mass, T):
    """Eq. (36): T_dot and h = (m / T) (j - (z_b . j) z_b), the rate of z_b (w x z_b)."""
    zj = _dot(z_b, j)
    mT = mass / T
    h = (mT * (j[0] - zj * z_b[0]), mT * (j[1] - zj * z_b[1]), mT * (j[2] - zj * z_b[2]))
    return mass * zj, h


@njit(**_NB)
def _second_derivative(z_b, h, j, s, mass, T, T_dot, w_W):
    """Eqs. (39)-(40): T_ddot and zeta, the part of d^2 z_b / dt^2 that dw x z_b makes."""
    mj = (mass * j[0], mass * j[1], mass * j[2])
    ms = (mass * s[0], mass * s[1], mass * s[2])
    T_ddot = _dot(h, mj) + _dot(z_b, ms)                             # Eq. (40)
    wh = _cross(w_W, h)
    tT = 2.0 * T_dot
    zeta = ((ms[0] - T_ddot * z_b[0] - tT * h[0] - T * wh[0]) / T,
            (ms[1] - T_ddot * z_b[1] - tT * h[1] - T * wh[1]) / T,
            (ms[2] - T_ddot * z_b[2] - tT * h[2] - T * wh[2]) / T)
    return T_ddot, zeta


@njit(**_NB)
def _euler(x_b, y_b, z_b):
    """Z-X-Y Euler angles (roll, pitch, yaw) of the frame, Sec. 2."""
    return (math.asin(_pymin(1.0, _pymax(-1.0, y_b[2]))), math.atan2(-x_b[2], z_b[2]),
            math.atan2(-y_b[0], y_b[1]))


@njit(**_NB)
def _flat_transported(z_b, j, s, mass, T, y_prev):
    """flatness.flat_to_attitude_transported after z_b and T: the heading carried along."""
    nz = _norm(z_b)
    z_b = (z_b[0] / nz, z_b[1] / nz, z_b[2] / nz)
    pz = _dot(y_prev, z_b)
    yb = (y_prev[0] - pz * z_b[0], y_prev[1] - pz * z_b[1], y_prev[2] - pz * z_b[2])
    n = _norm(yb)
    if n < 1e-9:
        yb = _cross(z_b, (1.0, 0.0, 0.0))
        n = _norm(yb)
    y_b = (yb[0] / n, yb[1] / n, yb[2] / n)
    x_b = _cross(y_b, z_b)
    T_dot, h = _first_derivative(z_b, j, mass, T)                    # Eq. (36)
    w_B = (-_dot(h, y_b), _dot(h, x_b), 0.0)
    w_W = _mat_cols_vec(x_b, y_b, z_b, w_B)
    T_ddot, zeta = _second_derivative(z_b, h, j, s, mass, T, T_dot, w_W)
    dw_B = (-_dot(zeta, y_b), _dot(zeta, x_b), 0.0)                 # Eq. (41)
    return T, T_dot, T_ddot, x_b, y_b, z_b, w_B, dw_B, _euler(x_b, y_b, z_b)


@njit(**_NB)
def _flat_core(a, j, s, yaw, yaw_rate, yaw_acc, mass, g, y_prev, use_prev,
               eps_axis, eps_cos, c_min, transport=False):
    """flat_to_attitude on tuples; returns (T, T_dot, T_ddot, x_b, y_b, z_b, w_B, dw_B, euler).
    With ``transport`` (and ``use_prev``) flat_to_attitude_transported instead."""
    cx, cy, cz = a[0] + 0.0, a[1] + 0.0, a[2] + g      # c = a + g e3
    if not use_prev and cz < c_min:
        cz = c_min                                      # the upright clamp
    c_norm = math.sqrt(cx * cx + cy * cy + cz * cz)
    T = mass * _pymax(c_norm, c_min)
    if c_norm > 0.0:
        z_b = (cx / c_norm, cy / c_norm, cz / c_norm)   # Eq. (35)
    elif not use_prev:
        z_b = (0.0, 0.0, 1.0)
    else:
        z_b = _cross(_cross(y_prev, (0.0, 0.0, 1.0)), y_prev)
    if transport and use_prev:  # acrobatic flight: flatness.flat_to_attitude_transported
        return _flat_transported(z_b, j, s, mass, T, y_prev)
    cyaw, syaw = math.cos(yaw), math.sin(yaw)
    x_c = (cyaw, syaw, 0.0)
    n = _cross(z_b, x_c)
    n_norm = _norm(n)
    if n_norm > eps_axis:
        y_b = (n[0] / n_norm, n[1] / n_norm, n[2] / n_norm)   # Eq. (35)
        if use_prev and _dot(y_b, y_prev) < 0.0:
            y_b = (-y_b[0], -y_b[1], -y_b[2])           # stay on the continuous branch
    else:
        ref = y_prev if use_prev else (-syaw, cyaw, 0.0)
        rz = _dot(ref, z_b)
        yb = (ref[0] - rz * z_b[0], ref[1] - rz * z_b[1], ref[2] - rz * z_b[2])
        nb = _norm(yb)
        y_b = (yb[0] / nb, yb[1] / nb, yb[2] / nb)
    x_b = _cross(y_b, z_b)

    y_c = (-syaw, cyaw, 0.0)
    xc_xb, xc_zb, yc_yb = _dot(x_c, x_b), _dot(x_c, z_b), _dot(y_c, y_b)

    # Eq. (36): first derivative
    T_dot, h = _first_derivative(z_b, j, mass, T)
    w_x, w_y = -_dot(h, y_b), _dot(h, x_b)
    w_z = _reg_div(yaw_rate * yc_yb + w_x * xc_zb, xc_xb, eps_cos)   # Eq. (38)
    w_B = (w_x, w_y, w_z)
    w_W = _mat_cols_vec(x_b, y_b, z_b, w_B)

    # Eqs. (39)-(41): second derivative
    T_ddot, zeta = _second_derivative(z_b, h, j, s, mass, T, T_dot, w_W)
    dw_x, dw_y = -_dot(zeta, y_b), _dot(zeta, x_b)                   # Eq. (41)

    # Eq. (42): second derivative of x_c . y_b = 0
    w_x_ey = (-w_z, 0.0, w_x)
    dy_b = _mat_cols_vec(x_b, y_b, z_b, w_x_ey)
    r2 = yaw_rate * yaw_rate
    ddx_c = (yaw_acc * y_c[0] - r2 * x_c[0], yaw_acc * y_c[1] - r2 * x_c[1],
             yaw_acc * y_c[2] - r2 * x_c[2])
    num = (_dot(ddx_c, y_b) + 2.0 * yaw_rate * _dot(y_c, dy_b)
           + _dot(x_c, _mat_cols_vec(x_b, y_b, z_b, _cross(w_B, w_x_ey))) + dw_x * xc_zb)
    dw_z = _reg_div(num, xc_xb, eps_cos)                             # Eq. (42)
    return T, T_dot, T_ddot, x_b, y_b, z_b, w_B, (dw_x, dw_y, dw_z), _euler(x_b, y_b, z_b)


@njit(**_NB)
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
    T, T_dot, T_ddot, x_b, y_b, z_b, w_B, dw_B, euler = _flat_core(
        _vec3(a), _vec3(j), _vec3(s), yaw, yaw_rate, yaw_acc, mass, g, yp, use_prev,
        eps_axis, eps_cos, c_min)
    _write_cols(out_R, x_b, y_b, z_b)
    _write3(out_w, w_B)
    _write3(out_dw, dw_B)
    _write3(out_euler, euler)
    return T, T_dot, T_ddot


# ---------------------------------------------------------------------------
# 3. Attitude law (AttitudeLaw.torque, Eq. 27, with so3.rotation_angle and log_so3)
# ---------------------------------------------------------------------------
@njit(**_NB)
def _torque_core(R, w, d0, d1, d2, w_d, dw_d, J, K1, K2, K_R, h_max, boundary, w_reg):
    """Eq. (27); ``R`` (3, 3) array, ``d0, d1, d2`` the columns of R^d, vectors as tuples."""
    # R_e = R^T R^d (Eq. 24): e_ij = (column i of R) . (column j of R^d)
    e00 = R[0, 0] * d0[0] + R[1, 0] * d0[1] + R[2, 0] * d0[2]
    e01 = R[0, 0] * d1[0] + R[1, 0] * d1[1] + R[2, 0] * d1[2]
    e02 = R[0, 0] * d2[0] + R[1, 0] * d2[1] + R[2, 0] * d2[2]
    e10 = R[0, 1] * d0[0] + R[1, 1] * d0[1] + R[2, 1] * d0[2]
    e11 = R[0, 1] * d1[0] + R[1, 1] * d1[1] + R[2, 1] * d1[2]
    e12 = R[0, 1] * d2[0] + R[1, 1] * d2[1] + R[2, 1] * d2[2]
    e20 = R[0, 2] * d0[0] + R[1, 2] * d0[1] + R[2, 2] * d0[2]
    e21 = R[0, 2] * d1[0] + R[1, 2] * d1[1] + R[2, 2] * d1[2]
    e22 = R[0, 2] * d2[0] + R[1, 2] * d2[1] + R[2, 2] * d2[2]
    # Eq. (25), rotation_angle: arccos of the clipped (tr - 1) / 2
    ct = 0.5 * (e00 + e11 + e22 - 1.0)
    theta = math.acos(_pymin(1.0, _pymax(-1.0, ct)))
    # Eq. (28), log_so3
    sw = (0.5 * (e21 - e12), 0.5 * (e02 - e20), 0.5 * (e10 - e01))   # sin(theta) n
    if theta < 1e-4:
        f = 1.0 + theta * theta / 6.0
        log_Re = (f * sw[0], f * sw[1], f * sw[2])
    elif math.pi - theta > 1e-3:
        f = theta / math.sin(theta)
        log_Re = (f * sw[0], f * sw[1], f * sw[2])
    else:
        # near pi: the axis from the largest column of n n^T = (sym(R_e) - cos I) / (1 - cos)
        cc = _pymin(1.0, _pymax(-1.0, ct))
        den = 1.0 - cc
        b00, b11, b22 = (e00 - cc) / den, (e11 - cc) / den, (e22 - cc) / den
        k, best = 0, b00                     # np.argmax: first maximum, first NaN
        if best == best:
            if b11 > best or b11 != b11:
                k, best = 1, b11
            if best == best and (b22 > best or b22 != b22):
                k, best = 2, b22
        s01, s02, s12 = 0.5 * (e01 + e10) / den, 0.5 * (e02 + e20) / den, 0.5 * (e12 + e21) / den
        if k == 0:
            col = (b00, s01, s02)
        elif k == 1:
            col = (s01, b11, s12)
        else:
            col = (s02, s12, b22)
        r = math.sqrt(_pymax(best, 1e-300))
        n = (col[0] / r, col[1] / r, col[2] / r)
        nn = _norm(n)
        n = (n[0] / nn, n[1] / nn, n[2] / nn)
        if _dot(n, sw) < 0.0:
            n = (-n[0], -n[1], -n[2])
        log_Re = (theta * n[0], theta * n[1], theta * n[2])
    w_e = (w_d[0] - w[0], w_d[1] - w[1], w_d[2] - w[2])               # Eq. (26)
    Jw = _mat_vec(J, w)
    cr = _cross(w, Jw)
    zeta_J = (-cr[0], -cr[1], -cr[2])                                # J zeta, Eq. (23)
    robust = (theta * _norm(w_d) + K2 * theta * theta) / (_dot(w_e, w_e) + w_reg * w_reg)
    dw_cmd = (dw_d[0] + h_max * math.tanh(w_e[0] / boundary) + K1 * w_e[0] + robust * w_e[0]
              + K_R * log_Re[0],
              dw_d[1] + h_max * math.tanh(w_e[1] / boundary) + K1 * w_e[1] + robust * w_e[1]
              + K_R * log_Re[1],
              dw_d[2] + h_max * math.tanh(w_e[2] / boundary) + K1 * w_e[2] + robust * w_e[2]
              + K_R * log_Re[2])                                     # Eq. (27)
    Jd = _mat_vec(J, dw_cmd)
    return (Jd[0] - zeta_J[0], Jd[1] - zeta_J[1], Jd[2] - zeta_J[2])


@njit(**_NB)
def attitude_torque_nb(R, w, R_d, w_d, dw_d, J, K1, K2, K_R, h_max, boundary, w_reg, out):
    """Body torque of Eq. (27): AttitudeLaw.torque.

    Parameters
    ----------
    R, R_d : ndarray, shape (3, 3)
        Measured and desired attitude, body to world.
    w, w_d, dw_d : ndarray, shape (3,)
        Measured and desired body rates (rad/s), desired body angular acceleration (rad/s^2).
    J : ndarray, shape (3, 3)
        Inertia, kg m^2.
    K1, K2, K_R, h_max, boundary, w_reg : float
        AttitudeGains (``boundary`` is ``sign_boundary``); :func:`law_params`.
    out : ndarray, shape (3,)
        Written: the torque, N m, body frame.
    """
    d0 = (R_d[0, 0], R_d[1, 0], R_d[2, 0])
    d1 = (R_d[0, 1], R_d[1, 1], R_d[2, 1])
    d2 = (R_d[0, 2], R_d[1, 2], R_d[2, 2])
    tq = _torque_core(R, _vec3(w), d0, d1, d2, _vec3(w_d), _vec3(dw_d), J, K1, K2, K_R,
                      h_max, boundary, w_reg)
    _write3(out, tq)


# ---------------------------------------------------------------------------
# 4. Allocation (Allocator.solve, Eq. 43)
# ---------------------------------------------------------------------------
@njit(**_NB)
def _mat4_vec(M, v):
    """``M @ v`` for a (4, 4) array, each row summed left to right."""
    return (M[0, 0] * v[0] + M[0, 1] * v[1] + M[0, 2] * v[2] + M[0, 3] * v[3],
            M[1, 0] * v[0] + M[1, 1] * v[1] + M[1, 2] * v[2] + M[1, 3] * v[3],
            M[2, 0] * v[0] + M[2, 1] * v[1] + M[2, 2] * v[2] + M[2, 3] * v[3],
            M[3, 0] * v[0] + M[3, 1] * v[1] + M[3, 2] * v[2] + M[3, 3] * v[3])


@njit(**_NB)
def _active_set(c, A, A_inv, faces, lo, hi, norm_A, mult_rtol, max_iter):
    """Allocator._active_set on tuples: min 0.5 ||A x - c||^2 over x in [lo, hi] (4-tuples).

    Returns ``x`` and ``state`` (-1 at the lower bound, +1 at the upper, 0 free).
    """
    c_norm = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3])
    tol = mult_rtol * norm_A * (norm_A + c_norm)

    # feasible start: the unconstrained minimiser clipped to the box
    x = _mat4_vec(A_inv, c)
    state = (0, 0, 0, 0)
    for i in range(4):
        if x[i] <= lo[i]:
            x = _set4(x, i, lo[i])
            state = _set4(state, i, -1)
        elif x[i] >= hi[i]:
            x = _set4(x, i, hi[i])
            state = _set4(state, i, 1)

    for _ in range(max_iter):
        mask = 0
        for i in range(4):
            if state[i] == 0:
                mask |= 1 << i
        if mask:
            M = faces[mask]
            # minimiser on the face, x_new (indexed by variable; rows of M by free rank)
            x_new = (0.0, 0.0, 0.0, 0.0)
            k = 0
            for i in range(4):
                if state[i] == 0:
                    val = (M[k, 0] * c[0] + M[k, 1] * c[1] + M[k, 2] * c[2] + M[k, 3] * c[3]
                           + M[k, 4] * x[0] + M[k, 5] * x[1] + M[k, 6] * x[2] + M[k, 7] * x[3])
                    x_new = _set4(x_new, i, val)
                    k += 1
            alpha, block, side = 1.0, -1, 0
            for i in range(4):                 # ratio test against the bounds
                if state[i] != 0:
                    continue
                if x_new[i] < lo[i]:
                    a, sd = (lo[i] - x[i]) / (x_new[i] - x[i]), -1
                elif x_new[i] > hi[i]:
                    a, sd = (hi[i] - x[i]) / (x_new[i] - x[i]), 1
                else:
                    continue
                a = _pymax(a, 0.0)             # x_i may sit a rounding outside
                if a < alpha:
                    alpha, block, side = a, i, sd
            if block >= 0:                     # step to the first bound hit
                for i in range(4):
                    if state[i] == 0:
                        x = _set4(x, i, x[i] + alpha * (x_new[i] - x[i]))
                x = _set4(x, block, lo[block] if side < 0 else hi[block])
                state = _set4(state, block, side)
                continue
            for i in range(4):
                if state[i] == 0:
                    x = _set4(x, i, x_new[i])
        # at the minimiser of the face: the bounds' multipliers (KKT)
        Ax = _mat4_vec(A, x)
        r = (Ax[0] - c[0], Ax[1] - c[1], Ax[2] - c[2], Ax[3] - c[3])
        jj, worst = -1, -tol
        for i in range(4):
            grad_i = A[0, i] * r[0] + A[1, i] * r[1] + A[2, i] * r[2] + A[3, i] * r[3]
            lam = float(state[i]) * -grad_i    # lower: grad_i >= 0, upper: grad_i <= 0
            if state[i] != 0 and lam < worst:
                jj, worst = i, lam
        if jj < 0:
            return x, state
        state = _set4(state, jj, 0)            # release the most violated bound
    raise AllocationError("active-set allocation did not terminate; please report this")


@njit(**_NB)
def _allocate_core(tau, thrust, D_inv, A, A_inv, w_sqrt, faces, u_lo, u_hi, scale, norm_A,
                   mult_rtol, max_iter):
    """Allocator.solve on tuples, ``u_lo``, ``u_hi`` the per-motor bounds (4-tuples, RPM^2);
    returns (omega 4-tuple, saturated)."""
    if not (math.isfinite(tau[0]) and math.isfinite(tau[1]) and math.isfinite(tau[2])
            and math.isfinite(thrust)):
        raise ValueError("allocation: torque_B and thrust must be finite")
    b = (tau[0], tau[1], tau[2], thrust)
    u = _mat4_vec(D_inv, b)                                     # Eq. (3) inverted
    inside = True
    for i in range(4):
        if not (u[i] > u_lo[i] and u[i] < u_hi[i]):  # strict: a speed on a limit is saturated
            inside = False
    saturated = False
    if not inside:
        c = (w_sqrt[0] * b[0], w_sqrt[1] * b[1], w_sqrt[2] * b[2], w_sqrt[3] * b[3])
        lo = (u_lo[0] / scale, u_lo[1] / scale, u_lo[2] / scale, u_lo[3] / scale)
        hi = (u_hi[0] / scale, u_hi[1] / scale, u_hi[2] / scale, u_hi[3] / scale)
        x, state = _active_set(c, A, A_inv, faces, lo, hi, norm_A, mult_rtol, max_iter)
        for i in range(4):
            if state[i] < 0:
                ui = u_lo[i]                                    # bound values exactly
            elif state[i] > 0:
                ui = u_hi[i]
            else:
                ui = _npclip(x[i] * scale, u_lo[i], u_hi[i])    # rounding of free ones
            u = _set4(u, i, ui)
            if state[i] != 0:
                saturated = True
    return (math.sqrt(u[0]), math.sqrt(u[1]), math.sqrt(u[2]), math.sqrt(u[3])), saturated


@njit(**_NB)
def allocate_nb(torque, thrust, D_inv, A, A_inv, w_sqrt, faces, u_lo, u_hi, scale, norm_A,
                mult_rtol, max_iter, out_omega):
    """Motor speeds of Eq. (43): Allocator.solve, the same active-set iteration.

    Parameters
    ----------
    torque : ndarray, shape (3,)
        Desired body torque, N m.
    thrust : float
        Desired collective thrust, N.
    D_inv, A, A_inv, w_sqrt, faces, u_lo, u_hi, scale, norm_A, mult_rtol, max_iter
        The allocator's precomputed data, :class:`AllocatorArrays` (from
        :func:`allocator_arrays`).
    out_omega : ndarray, shape (4,)
        Written: motor speeds, RPM.

    Returns
    -------
    saturated : bool
        A bound is active (Allocator.solve's ``saturated``).

    Raises
    ------
    ValueError
        Non-finite demand (as Allocator.solve).
    AllocationError
        The iteration did not terminate within ``max_iter``.
    """
    om, sat = _allocate_core((torque[0], torque[1], torque[2]), thrust, D_inv, A, A_inv, w_sqrt,
                             faces, (u_lo, u_lo, u_lo, u_lo), (u_hi, u_hi, u_hi, u_hi), scale,
                             norm_A, mult_rtol, max_iter)
    for i in range(4):
        out_omega[i] = om[i]
    return sat


# ---------------------------------------------------------------------------
# 5. Motor lead (MotorLead.reachable, MotorLead.command)
# ---------------------------------------------------------------------------
@njit(**_NB)
def _reachable_core(rpm_pred, decay, enabled, w_min, w_max):
    """MotorLead.reachable: per-motor bounds (lo, hi) on the squared speeds, RPM^2."""
    if not enabled:
        lo2, hi2 = w_min * w_min, w_max * w_max
        return (lo2, lo2, lo2, lo2), (hi2, hi2, hi2, hi2)
    lo, hi = (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)
    for i in range(4):
        base = rpm_pred[i] * decay
        a = _npclip(base + w_min * (1.0 - decay), w_min, w_max)
        b = _npclip(base + w_max * (1.0 - decay), w_min, w_max)
        lo, hi = _set4(lo, i, a * a), _set4(hi, i, b * b)
    return lo, hi


@njit(**_NB)
def _lead_core(rpm_des, rpm_pred, rpm_rate, decay, enabled, w_min, w_max, dt):
    """MotorLead.command; updates ``rpm_pred`` and ``rpm_rate`` in place, returns the command."""
    cmd = (0.0, 0.0, 0.0, 0.0)
    for i in range(4):
        if enabled:
            ci = (rpm_des[i] - rpm_pred[i] * decay) / (1.0 - decay)
        else:
            ci = rpm_des[i]
        ci = _npclip(ci, w_min, w_max)
        new = ci + (rpm_pred[i] - ci) * decay
        rpm_rate[i] = (new - rpm_pred[i]) / dt
        rpm_pred[i] = new
        cmd = _set4(cmd, i, ci)
    return cmd


@njit(**_NB)
def motor_lead_nb(rpm_des, rpm_pred, rpm_rate, decay, enabled, w_min, w_max, dt, out_cmd):
    """Motor-lag compensation: MotorLead.command.

    Parameters
    ----------
    rpm_des : ndarray, shape (4,)
        Allocated speeds, RPM.
    rpm_pred, rpm_rate : ndarray, shape (4,)
        The lead's state (``MotorLead.rpm``, RPM, and ``MotorLead.rate``, RPM/s), updated.
    decay : float
        exp(-k_m dt).
    enabled : bool
    w_min, w_max : float
        Motor limits, RPM.
    dt : float
        Attitude step, s.
    out_cmd : ndarray, shape (4,)
        Written: the command, RPM. May be ``rpm_des`` itself.
    """
    cmd = _lead_core(rpm_des, rpm_pred, rpm_rate, decay, enabled, w_min, w_max, dt)
    for i in range(4):
        out_cmd[i] = cmd[i]


# ---------------------------------------------------------------------------
# The fused attitude-rate step
# ---------------------------------------------------------------------------
@njit(**_NB)
def attitude_step(t, R_WB, w_B, yaw, yaw_rate, yaw_acc, yaw_lead, yaw_rate_lead, yaw_acc_lead,
                  t0, Ts, states, snaps,
                  have_prev, y_prev, rpm_pred, rpm_rate,
                  out_rpm, out_torque, out_R_des, out_w_des, out_dw_des, out_p_des, out_v_des,
                  out_a_des,
                  lead_time, continuous_branch,
                  mass, g, eps_axis, eps_cos, c_min,
                  J, K1, K2, K_R, h_max, sign_boundary, w_reg,
                  D_inv, A, A_inv, w_sqrt, faces, u_lo, u_hi, scale, norm_A, mult_rtol, max_iter,
                  decay, lead_enabled, omega_min, omega_max, dt, reachable):
    """One attitude-rate step of MPCController.update: plan -> flatness -> Eq. (27) ->
    Eq. (43) -> motor lead, in one call.

    Parameters
    ----------
    t : float
        Time, s.
    R_WB : ndarray, shape (3, 3)
        Measured attitude, body to world (``meas.R``).
    w_B : ndarray, shape (3,)
        Measured body rates, rad/s (``meas.w``).
    yaw, yaw_rate, yaw_acc : float
        The reference's yaw at ``t`` (rad, rad/s, rad/s^2).
    yaw_lead, yaw_rate_lead, yaw_acc_lead : float
        The reference's yaw at ``t + lead_time``; unused when ``lead_time == 0``.
    t0, Ts, states, snaps
        The current plan, :class:`PlanArrays` (from :func:`plan_arrays`).
    have_prev : bool
        Whether ``y_prev`` holds a previous y_b (False right after ``reset``: Python's
        ``_y_prev is None``).
    y_prev : ndarray, shape (3,)
        In: the previous desired y_b (read if ``continuous_branch and have_prev``).
        Out: the y_b of the last flatness evaluation (``_CascadeBase._y_prev``), always
        written, so ``have_prev`` is True after the call.
    rpm_pred, rpm_rate : ndarray, shape (4,)
        The motor lead's predicted speeds (RPM) and rates (RPM/s), updated in place
        (``MotorLead.rpm``, ``MotorLead.rate``).
    out_rpm : ndarray, shape (4,)
        Written: ``Command.rpm``, RPM.
    out_torque : ndarray, shape (3,)
        Written: ``Command.torque``, N m.
    out_R_des : ndarray, shape (3, 3)
        Written: ``Command.R_des`` (the desired state at ``t``, also with lead).
    out_w_des, out_dw_des : ndarray, shape (3,)
        Written: ``Command.w_des`` (rad/s), ``Command.dw_des`` (rad/s^2).
    out_p_des, out_v_des, out_a_des : ndarray, shape (3,)
        Written: the plan at ``t`` (m, m/s, m/s^2), ``Command.p_des`` ... ``a_des``.
    lead_time ... dt
        Constants, :class:`StepConstants` (from :func:`step_constants`), in its order:
        ``lead_time`` (s, ``MPCController.lead_time``), ``continuous_branch``,
        :class:`FlatParams`, :class:`LawParams`, :class:`AllocatorArrays`, :class:`LeadParams`.

    Returns
    -------
    thrust : float
        ``Command.thrust``, N.
    saturated : bool
        ``Command.saturated``.

    Raises
    ------
    FloatingPointError
        Non-finite torque or thrust (as ``_CascadeBase._finish``; ``y_prev`` is already
        updated then, the motor state is not).
    AllocationError
        See :func:`allocate_nb`.
    """
    p, v, a, j, s = _plan_core(t, t0, Ts, states, snaps)
    yp = (y_prev[0], y_prev[1], y_prev[2])
    T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = _flat_core(
        a, j, s, yaw, yaw_rate, yaw_acc, mass, g, yp, continuous_branch and have_prev,
        eps_axis, eps_cos, c_min, True)
    _write_cols(out_R_des, x_b, y_b, z_b)     # the logged desired state, at t
    _write3(out_w_des, w_d)
    _write3(out_dw_des, dw_d)
    if lead_time:  # control aims ahead (MPCController.update with lead=True)
        _, _, a_e, j_e, s_e = _plan_core(t + lead_time, t0, Ts, states, snaps)
        T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = _flat_core(
            a_e, j_e, s_e, yaw_lead, yaw_rate_lead, yaw_acc_lead, mass, g, y_b,
            continuous_branch, eps_axis, eps_cos, c_min, True)
    _write3(y_prev, y_b)
    tq = _torque_core(R_WB, (w_B[0], w_B[1], w_B[2]), x_b, y_b, z_b, w_d, dw_d, J, K1, K2, K_R,
                      h_max, sign_boundary, w_reg)
    if not (math.isfinite(tq[0]) and math.isfinite(tq[1]) and math.isfinite(tq[2])
            and math.isfinite(T)):
        raise FloatingPointError("attitude law produced a non-finite torque or thrust")
    if reachable:  # the speeds the motors can reach by the next step (MotorLead.reachable)
        lo4, hi4 = _reachable_core(rpm_pred, decay, lead_enabled, omega_min, omega_max)
    else:
        lo4, hi4 = (u_lo, u_lo, u_lo, u_lo), (u_hi, u_hi, u_hi, u_hi)
    omega, saturated = _allocate_core(tq, T, D_inv, A, A_inv, w_sqrt, faces, lo4, hi4, scale,
                                      norm_A, mult_rtol, max_iter)
    cmd = _lead_core(omega, rpm_pred, rpm_rate, decay, lead_enabled, omega_min, omega_max, dt)
    for i in range(4):
        out_rpm[i] = cmd[i]
    _write3(out_torque, tq)
    _write3(out_p_des, p)
    _write3(out_v_des, v)
    _write3(out_a_des, a)
    return T, saturated


# ---------------------------------------------------------------------------
# Python helpers: argument groups from the Python objects
# ---------------------------------------------------------------------------
def _f64(x):
    return np.array(x, dtype=np.float64, order="C")  # a writable C-contiguous copy


class PlanArrays(NamedTuple):
    """A :class:`~quadmpc.control.mpc.Plan` as plain arrays (arguments of :func:`plan_eval`).

    Attributes
    ----------
    t0 : float
        Time of x(k), s.
    Ts : float
        Interval of each constant snap, s.
    states : ndarray, shape (N+1, 3, 4)
        [p, v, a, j] per sample k = 0 ... N and axis (x, y, z), m ... m/s^3.
    snaps : ndarray, shape (N, 3)
        Snap per interval and axis, m/s^4.
    """

    t0: float
    Ts: float
    states: np.ndarray
    snaps: np.ndarray


def plan_arrays(plan):
    """The :class:`PlanArrays` of ``plan`` (copies; about 1 µs, once per MPC solve)."""
    return PlanArrays(float(plan.t0), float(plan.Ts), _f64(plan.states()), _f64(plan.snaps))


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


class LawParams(NamedTuple):
    """Eq. (27) constants: inertia ``J`` (3, 3) kg m^2 and the AttitudeGains
    (K1 1/s, K2, K_R 1/s^2, h_max rad/s^2, sign_boundary rad/s, w_reg rad/s)."""

    J: np.ndarray
    K1: float
    K2: float
    K_R: float
    h_max: float
    sign_boundary: float
    w_reg: float


def law_params(law):
    """:class:`LawParams` of an :class:`~quadmpc.control.attitude.AttitudeLaw`."""
    g = law.gains
    return LawParams(_f64(law.J), float(g.K1), float(g.K2), float(g.K_R), float(g.h_max),
                     float(g.sign_boundary), float(g.w_reg))


class AllocatorArrays(NamedTuple):
    """The precomputed data of an :class:`~quadmpc.control.allocation.Allocator`.

    Attributes
    ----------
    D_inv : ndarray, shape (4, 4)
        D^-1, [N m, N m, N m, N] -> RPM^2.
    A, A_inv : ndarray, shape (4, 4)
        The scaled problem's matrix sqrt(Q) D omega_max^2 and its inverse.
    w_sqrt : ndarray, shape (4,)
        sqrt of the diagonal of Q.
    faces : ndarray, shape (16, 4, 8)
        For each bit mask F of free variables, the rows (in increasing variable order,
        zero-padded to 4) of M with x_F = M @ [c, x] (mask 0 unused).
    u_lo, u_hi : float
        omega_min^2, omega_max^2, RPM^2.
    scale : float
        u = scale x (omega_max^2).
    norm_A : float
        Spectral norm of A.
    mult_rtol : float
        Relative tolerance on a negative multiplier (allocation._MULT_RTOL).
    max_iter : int
        Active-set iteration cap (allocation._MAX_ITER).
    """

    D_inv: np.ndarray
    A: np.ndarray
    A_inv: np.ndarray
    w_sqrt: np.ndarray
    faces: np.ndarray
    u_lo: float
    u_hi: float
    scale: float
    norm_A: float
    mult_rtol: float
    max_iter: int


def allocator_arrays(allocator):
    """:class:`AllocatorArrays` of ``allocator``.

    Reads the allocator's private precomputed arrays (its face pseudo-inverses in
    particular) rather than recomputing them, so the compiled iteration works on the
    very same numbers; a change of Allocator's internals fails here loudly.
    """
    faces = np.zeros((16, 4, 8))
    for mask, (free, M) in allocator._faces.items():
        if tuple(i for i in range(4) if mask >> i & 1) != tuple(free):
            raise ValueError(f"allocator face {mask}: free set {free} is not the mask's bits")
        faces[mask, :len(free)] = M
    return AllocatorArrays(_f64(allocator._D_inv), _f64(allocator._A), _f64(allocator._A_inv),
                           _f64(allocator._w), faces, float(allocator._u_lo),
                           float(allocator._u_hi), float(allocator._scale),
                           float(allocator._norm_A), float(_MULT_RTOL), int(_MAX_ITER))


class LeadParams(NamedTuple):
    """MotorLead constants: ``decay`` = exp(-k_m dt), ``enabled``, motor limits
    ``omega_min``, ``omega_max`` (RPM), the step ``dt`` (s) and ``reachable`` (allocate
    within the speeds reachable by the next step)."""

    decay: float
    enabled: bool
    omega_min: float
    omega_max: float
    dt: float
    reachable: bool


def lead_params(motors):
    """:class:`LeadParams` of a :class:`~quadmpc.control.controllers.MotorLead`."""
    v = motors.vehicle
    return LeadParams(float(motors.decay), bool(motors.enabled), float(v.omega_min),
                      float(v.omega_max), float(motors.dt), bool(motors.reachable_allocation))


StepConstants = NamedTuple("StepConstants", [
    ("lead_time", float), ("continuous_branch", bool),
    *FlatParams.__annotations__.items(), *LawParams.__annotations__.items(),
    *AllocatorArrays.__annotations__.items(),
    *(("lead_enabled" if k == "enabled" else k, t) for k, t in LeadParams.__annotations__.items())])
StepConstants.__doc__ = """All constant arguments of :func:`attitude_step`, in its order (pass as
``*consts``): ``lead_time`` (s), ``continuous_branch``, then the fields of :class:`FlatParams`,
:class:`LawParams`, :class:`AllocatorArrays` and :class:`LeadParams` (``enabled`` named
``lead_enabled``)."""


def step_constants(controller):
    """:class:`StepConstants` of an :class:`~quadmpc.control.controllers.MPCController`
    (its attitude law, allocator, motor lead, lead time and branch mode)."""
    return StepConstants(float(controller.lead_time), bool(controller.continuous_branch),
                         *flat_params(controller.vehicle.mass), *law_params(controller.attitude),
                         *allocator_arrays(controller.allocator), *lead_params(controller.motors))
