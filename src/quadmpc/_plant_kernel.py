"""Compiled RK4 for the plant of :mod:`quadmpc.plant` (numba).

The same equations as :func:`quadmpc.plant.state_derivative` and
:func:`quadmpc.plant.rk4_step`, written out in scalars so numba compiles them to
straight-line code: Eq. (3) wrench from the mixer, Eq. (5) translation, the
quaternion kinematics, Eq. (22) rotation and the first-order motors of Eq. (1).
``tests/test_plant.py`` checks that both agree to round-off on random states.

Disturbances stay Python callables; the caller evaluates them at the RK4 stage
times (t, t + dt/2, t + dt of every step) and passes them in as arrays, so any
function of time is integrated exactly as the plain-numpy path integrates it.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["rk4_steps"]


@njit(cache=True, fastmath=False)
def _deriv(x, cmd, f, tau, mass, g, J, Jinv, D, k_m, out):
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    s0 = x[13] * x[13]
    s1 = x[14] * x[14]
    s2 = x[15] * x[15]
    s3 = x[16] * x[16]
    tx = D[0, 0] * s0 + D[0, 1] * s1 + D[0, 2] * s2 + D[0, 3] * s3
    ty = D[1, 0] * s0 + D[1, 1] * s1 + D[1, 2] * s2 + D[1, 3] * s3
    tz = D[2, 0] * s0 + D[2, 1] * s1 + D[2, 2] * s2 + D[2, 3] * s3
    T = D[3, 0] * s0 + D[3, 1] * s1 + D[3, 2] * s2 + D[3, 3] * s3
    # third column of R(q): the body z axis in the world frame
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = (T * zx + f[0]) / mass
    out[4] = (T * zy + f[1]) / mass
    out[5] = (T * zz + f[2]) / mass - g
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    hx = J[0, 0] * wx + J[0, 1] * wy + J[0, 2] * wz
    hy = J[1, 0] * wx + J[1, 1] * wy + J[1, 2] * wz
    hz = J[2, 0] * wx + J[2, 1] * wy + J[2, 2] * wz
    mx = tx + tau[0] - (wy * hz - wz * hy)
    my = ty + tau[1] - (wz * hx - wx * hz)
    mz = tz + tau[2] - (wx * hy - wy * hx)
    out[10] = Jinv[0, 0] * mx + Jinv[0, 1] * my + Jinv[0, 2] * mz
    out[11] = Jinv[1, 0] * mx + Jinv[1, 1] * my + Jinv[1, 2] * mz
    out[12] = Jinv[2, 0] * mx + Jinv[2, 1] * my + Jinv[2, 2] * mz
    for i in range(4):
        out[13 + i] = k_m * (cmd[i] - x[13 + i])


@njit(cache=True, fastmath=False)
def rk4_steps(x0, rpm_cmd, dt, n, forces, torques, mass, g, J, Jinv, D, k_m, w_min, w_max):
    """``n`` RK4 steps of length ``dt`` from ``x0`` under a held motor command.

    ``forces`` and ``torques`` are (2 n + 1, 3): the disturbance at t0 + i dt / 2.
    Returns the new state (quaternion re-normalised, motor speeds clipped each step).
    """
    cmd = np.empty(4)
    for i in range(4):
        cmd[i] = min(max(rpm_cmd[i], w_min), w_max)  # Eq. (2)
    x = x0.copy()
    k1 = np.empty(17)
    k2 = np.empty(17)
    k3 = np.empty(17)
    k4 = np.empty(17)
    y = np.empty(17)
    h = 0.5 * dt
    for s in range(n):
        a, b, c = forces[2 * s], forces[2 * s + 1], forces[2 * s + 2]
        ta, tb, tc = torques[2 * s], torques[2 * s + 1], torques[2 * s + 2]
        _deriv(x, cmd, a, ta, mass, g, J, Jinv, D, k_m, k1)
        for i in range(17):
            y[i] = x[i] + h * k1[i]
        _deriv(y, cmd, b, tb, mass, g, J, Jinv, D, k_m, k2)
        for i in range(17):
            y[i] = x[i] + h * k2[i]
        _deriv(y, cmd, b, tb, mass, g, J, Jinv, D, k_m, k3)
        for i in range(17):
            y[i] = x[i] + dt * k3[i]
        _deriv(y, cmd, c, tc, mass, g, J, Jinv, D, k_m, k4)
        for i in range(17):
            x[i] = x[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        nq = np.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        for i in range(6, 10):
            x[i] /= nq
        for i in range(13, 17):
            x[i] = min(max(x[i], w_min), w_max)
    return x
