"""The simulated quadrotor of Sec. 2: rigid body on SO(3), motors and disturbances.

State vector layout (named views below, never bare indices elsewhere)::

    p  (3)  position, world frame, m          P = slice(0, 3)
    v  (3)  velocity, world frame, m/s        V = slice(3, 6)
    q  (4)  attitude, unit quaternion [w, x, y, z], body to world   Q = slice(6, 10)
    w  (3)  body rates in the body frame, rad/s                      W = slice(10, 13)
    rpm(4)  motor speeds, RPM                                         RPM = slice(13, 17)

Dynamics, with T and tau from the actual motor speeds through D (Eqs. 3-4)::

    p' = v
    m v' = -m g z_w + T R z_b + f_ext_W                   # Eq. (5) plus the disturbance
    q' = q (x) [0, w] / 2
    J w' = tau + tau_ext_B - w x J w                      # Eqs. (6) and (22)
    rpm' = k_m (clip(rpm_cmd) - rpm)                      # Eq. (1) read as first order

Eq. (1) writes a second derivative; see docs/design.md "Motor model" for why the
first-order reading is used. The plant is a pure function; time is the simulator's.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .so3 import quat_to_rot, rot_to_quat
from .vehicle import G

__all__ = ["P", "V", "Q", "W", "RPM", "STATE_SIZE", "Disturbance", "NO_DISTURBANCE",
           "make_state", "state_derivative", "rk4_step", "Plant", "PLANT_BACKENDS", "constant_force_window"]

P, V, Q, W, RPM = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)
STATE_SIZE = 17
_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class Disturbance:
    """External disturbances as functions of time.

    Attributes
    ----------
    force_W : callable or None
        ``t -> (3,)`` force on the centre of mass, world frame, N.
    torque_B : callable or None
        ``t -> (3,)`` torque, body frame, N m (``tau_dis`` of Eq. 22).
    """

    force_W: Callable[[float], np.ndarray] | None = None
    torque_B: Callable[[float], np.ndarray] | None = None

    def force(self, t):
        return _ZERO3 if self.force_W is None else np.asarray(self.force_W(t), dtype=float)

    def torque(self, t):
        return _ZERO3 if self.torque_B is None else np.asarray(self.torque_B(t), dtype=float)


NO_DISTURBANCE = Disturbance()


def constant_force_window(force_W, t_on, t_off):
    """A constant world-frame force applied for ``t_on <= t < t_off`` (Sec. 4.2.4)."""
    f = np.asarray(force_W, dtype=float)

    def force(t):
        return f if t_on <= t < t_off else _ZERO3
    return force


def make_state(p=(0, 0, 0), v=(0, 0, 0), R=None, q=None, w=(0, 0, 0), rpm=None, vehicle=None):
    """A state vector; motors default to hover speed of ``vehicle`` (or 0 without one)."""
    x = np.zeros(STATE_SIZE)
    x[P], x[V], x[W] = p, v, w
    if q is not None:
        x[Q] = np.asarray(q, float) / np.linalg.norm(q)
    elif R is not None:
        x[Q] = rot_to_quat(np.asarray(R, float))
    else:
        x[Q] = (1.0, 0.0, 0.0, 0.0)
    if rpm is not None:
        x[RPM] = rpm
    elif vehicle is not None:
        x[RPM] = vehicle.hover_rpm
    return x


def state_derivative(t, x, rpm_cmd, vehicle, disturbance=NO_DISTURBANCE):
    """Time derivative of the state ``x`` under motor commands ``rpm_cmd`` (RPM)."""
    q, w, rpm = x[Q], x[W], x[RPM]
    wrench = vehicle.mixer @ (rpm * rpm)                     # Eq. (3): [tau_x, tau_y, tau_z, T]
    R = quat_to_rot(q)
    J = vehicle.inertia
    dx = np.empty(STATE_SIZE)
    dx[P] = x[V]
    dx[V] = (wrench[3] * R[:, 2] + disturbance.force(t)) / vehicle.mass
    dx[5] -= G                                              # Eq. (5)
    qw, qx, qy, qz = q
    wx, wy, wz = w
    dx[Q] = 0.5 * np.array([-qx * wx - qy * wy - qz * wz,
                            qw * wx + qy * wz - qz * wy,
                            qw * wy - qx * wz + qz * wx,
                            qw * wz + qx * wy - qy * wx])
    dx[W] = vehicle.inertia_inv @ (wrench[:3] + disturbance.torque(t) - np.cross(w, J @ w))  # Eq. (22)
    cmd = np.clip(rpm_cmd, vehicle.omega_min, vehicle.omega_max)  # Eq. (2)
    dx[RPM] = vehicle.k_m * (cmd - rpm)                     # Eq. (1), first order
    return dx


def rk4_step(t, x, rpm_cmd, dt, vehicle, disturbance=NO_DISTURBANCE):
    """One classical Runge-Kutta step; the quaternion is re-normalised onto S^3 (so R on SO(3))."""
    k1 = state_derivative(t, x, rpm_cmd, vehicle, disturbance)
    k2 = state_derivative(t + 0.5 * dt, x + 0.5 * dt * k1, rpm_cmd, vehicle, disturbance)
    k3 = state_derivative(t + 0.5 * dt, x + 0.5 * dt * k2, rpm_cmd, vehicle, disturbance)
    k4 = state_derivative(t + dt, x + dt * k3, rpm_cmd, vehicle, disturbance)
    xn = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    xn[Q] /= np.linalg.norm(xn[Q])
    np.clip(xn[RPM], vehicle.omega_min, vehicle.omega_max, out=xn[RPM])
    return xn


PLANT_BACKENDS = ("numba", "numpy")


class Plant:
    """The vehicle, its disturbances and a fixed-step RK4 integrator.

    Parameters
    ----------
    vehicle : Vehicle
    dt : float
        Physics step, s (1 ms by default).
    disturbance : Disturbance
    backend : "numba" (compiled, :mod:`quadmpc._plant_kernel`) or "numpy"
        (:func:`rk4_step`, the readable reference). Both integrate the same equations
        with the disturbance evaluated at the same stage times.
    """

    def __init__(self, vehicle, dt=1e-3, disturbance=NO_DISTURBANCE, backend="numba"):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive number, got {dt}")
        if backend not in PLANT_BACKENDS:
            raise ValueError(f"plant backend: expected one of {PLANT_BACKENDS}, got {backend!r}")
        self.vehicle, self.dt, self.disturbance = vehicle, float(dt), disturbance
        self.backend = backend
        v = vehicle
        self._consts = (v.mass, G, np.ascontiguousarray(v.inertia), np.ascontiguousarray(v.inertia_inv),
                        np.ascontiguousarray(v.mixer), float(v.k_m), float(v.omega_min), float(v.omega_max))
        self._quiet = disturbance.force_W is None and disturbance.torque_B is None
        self._zeros = {}

    def _disturbance_samples(self, t, n):
        """Force and torque at the RK4 stage times t + i dt / 2, i = 0..2n."""
        if self._quiet:
            z = self._zeros.get(n)
            if z is None:
                z = self._zeros[n] = np.zeros((2 * n + 1, 3))
            return z, z
        d, h = self.disturbance, 0.5 * self.dt
        ts = [t + i * h for i in range(2 * n + 1)]
        return (np.array([d.force(s) for s in ts], dtype=float),
                np.array([d.torque(s) for s in ts], dtype=float))

    def advance(self, t, x, rpm_cmd, n):
        """``n`` physics steps from ``(t, x)`` with the motor command held."""
        if self.backend == "numpy":
            for i in range(n):
                x = rk4_step(t + i * self.dt, x, rpm_cmd, self.dt, self.vehicle, self.disturbance)
            return x
        from ._plant_kernel import rk4_steps
        f, tau = self._disturbance_samples(t, n)
        return rk4_steps(np.asarray(x, dtype=float), np.asarray(rpm_cmd, dtype=float), self.dt, n,
                         f, tau, *self._consts)

    def derivative(self, t, x, rpm_cmd):
        return state_derivative(t, x, rpm_cmd, self.vehicle, self.disturbance)

    def step(self, t, x, rpm_cmd):
        return self.advance(t, x, rpm_cmd, 1)

    def acceleration(self, t, x):
        """World-frame kinematic acceleration v' at ``(t, x)`` (independent of the command):
        Eq. (5), T R z_b / m - g z_w plus the external force."""
        v = self.vehicle
        rpm = x[RPM]
        T = float(v.mixer[3] @ (rpm * rpm))
        qw, qx, qy, qz = x[Q]
        zb = np.array([2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)])
        a = (T * zb + self.disturbance.force(t)) / v.mass
        a[2] -= G
        return a
