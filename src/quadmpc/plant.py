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

A motor fault (:mod:`quadmpc.faults`: ``weak``, ``off``) scales that motor's thrust and drag
coefficients, i.e. its column of D: the wrench is D diag(s) omega^2 with s_i the share the
motor keeps (:meth:`Plant.set_motor_scale`; the controller's model is not changed).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from numba import njit

from ._nbvec import NB
from .so3 import quat_to_rot, rot_to_quat
from .vehicle import G

__all__ = ["P", "V", "Q", "W", "RPM", "STATE_SIZE", "Disturbance", "NO_DISTURBANCE",
           "make_state", "state_derivative", "rk4_step", "Plant", "PLANT_BACKENDS", "constant_force_window",
           "PlantConstants", "plant_constants", "rk4_steps", "acceleration_nb", "ForceWindow", "motor_mixer",
           "motor_mixer_nb"]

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

    def samples(self, ts):
        """(force, torque), each of shape ``ts.shape + (3,)``, at the times of the array ``ts``
        (s): ``force(t)`` and ``torque(t)`` elementwise, in one vectorised call for a callable
        that offers ``many(ts)`` (:class:`ForceWindow`, ``SampledTorqueNoise``)."""
        ts = np.asarray(ts, dtype=float)
        return self._many(self.force_W, ts), self._many(self.torque_B, ts)

    @staticmethod
    def _many(fn, ts):
        if fn is None:
            return np.zeros(ts.shape + (3,))
        many = getattr(fn, "many", None)
        if many is not None:
            return np.asarray(many(ts), dtype=float)
        return np.array([np.asarray(fn(float(t)), dtype=float) for t in ts.ravel()]).reshape(ts.shape + (3,))


NO_DISTURBANCE = Disturbance()


class ForceWindow:
    """A constant world-frame force applied for ``t_on <= t < t_off`` (Sec. 4.2.4): a callable
    ``t -> (3,)`` N, and :meth:`many` for an array of times."""

    def __init__(self, force_W, t_on, t_off):
        self.f = np.asarray(force_W, dtype=float)
        self.t_on, self.t_off = float(t_on), float(t_off)

    def __call__(self, t):
        return self.f if self.t_on <= t < self.t_off else _ZERO3

    def many(self, ts):
        """The force at each time of the array ``ts``, shape ``ts.shape + (3,)``."""
        ts = np.asarray(ts, dtype=float)
        on = (self.t_on <= ts) & (ts < self.t_off)
        return np.where(on[..., None], self.f, 0.0)


def constant_force_window(force_W, t_on, t_off):
    """A constant world-frame force applied for ``t_on <= t < t_off`` (Sec. 4.2.4)."""
    return ForceWindow(force_W, t_on, t_off)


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


def state_derivative(t, x, rpm_cmd, vehicle, disturbance=NO_DISTURBANCE, mixer=None):
    """Time derivative of the state ``x`` under motor commands ``rpm_cmd`` (RPM); ``mixer``
    replaces the vehicle's D (a motor fault's)."""
    q, w, rpm = x[Q], x[W], x[RPM]
    D = vehicle.mixer if mixer is None else mixer
    wrench = D @ (rpm * rpm)                                 # Eq. (3): [tau_x, tau_y, tau_z, T]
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


def rk4_step(t, x, rpm_cmd, dt, vehicle, disturbance=NO_DISTURBANCE, mixer=None):
    """One classical Runge-Kutta step; the quaternion is re-normalised onto S^3 (so R on SO(3))."""
    k1 = state_derivative(t, x, rpm_cmd, vehicle, disturbance, mixer)
    k2 = state_derivative(t + 0.5 * dt, x + 0.5 * dt * k1, rpm_cmd, vehicle, disturbance, mixer)
    k3 = state_derivative(t + 0.5 * dt, x + 0.5 * dt * k2, rpm_cmd, vehicle, disturbance, mixer)
    k4 = state_derivative(t + dt, x + dt * k3, rpm_cmd, vehicle, disturbance, mixer)
    xn = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    xn[Q] /= np.linalg.norm(xn[Q])
    np.clip(xn[RPM], vehicle.omega_min, vehicle.omega_max, out=xn[RPM])
    return xn


PLANT_BACKENDS = ("numba", "numpy")


def motor_mixer(D, scale):
    """D with column i scaled by ``scale[i]`` (a motor keeping that share of its thrust and drag)."""
    return np.asarray(D, dtype=float) * np.asarray(scale, dtype=float)[None, :]


class PlantConstants(NamedTuple):
    """The vehicle's constants as the compiled plant reads them (:func:`rk4_steps`).

    Attributes
    ----------
    mass : float, kg
    g : float, m/s^2
    J, J_inv : ndarray, shape (3, 3), kg m^2 and its inverse
    D : ndarray, shape (4, 4), the mixer of Eq. (3), RPM^2 -> [N m, N m, N m, N]
    k_m : float, 1/s, motor response rate
    omega_min, omega_max : float, RPM
    """

    mass: float
    g: float
    J: np.ndarray
    J_inv: np.ndarray
    D: np.ndarray
    k_m: float
    omega_min: float
    omega_max: float


def plant_constants(vehicle):
    """:class:`PlantConstants` of a :class:`~quadmpc.vehicle.Vehicle`."""
    v = vehicle
    return PlantConstants(float(v.mass), float(G), np.array(v.inertia, dtype=float),
                          np.array(v.inertia_inv, dtype=float), np.array(v.mixer, dtype=float),
                          float(v.k_m), float(v.omega_min), float(v.omega_max))


class Plant:
    """The vehicle, its disturbances and a fixed-step RK4 integrator.

    Parameters
    ----------
    vehicle : Vehicle
    dt : float
        Physics step, s (1 ms by default).
    disturbance : Disturbance
    backend : "numba" (compiled, :func:`rk4_steps`) or "numpy"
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
        self.constants = plant_constants(vehicle)
        self._nominal = self.constants
        self._quiet = disturbance.force_W is None and disturbance.torque_B is None
        self._zeros = {}
        self.motor_scale = np.ones(4)

    def set_motor_scale(self, scale):
        """Each motor's share of its thrust and drag coefficients from now on (4,), 1 = healthy
        (a motor fault, :mod:`quadmpc.faults`): the columns of D scaled."""
        scale = np.asarray(scale, dtype=float)
        if np.array_equal(scale, self.motor_scale):
            return
        self.motor_scale = scale.copy()
        self.constants = self._nominal._replace(D=motor_mixer(self._nominal.D, scale))

    @property
    def mixer(self):
        """The D of Eq. (3) the plant flies now (the vehicle's, with the motor scale)."""
        return self.constants.D

    def disturbance_samples(self, t, n):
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
                x = rk4_step(t + i * self.dt, x, rpm_cmd, self.dt, self.vehicle, self.disturbance, self.mixer)
            return x
        f, tau = self.disturbance_samples(t, n)
        return rk4_steps(np.asarray(x, dtype=float), np.asarray(rpm_cmd, dtype=float), self.dt, n,
                         f, tau, *self.constants)

    def derivative(self, t, x, rpm_cmd):
        return state_derivative(t, x, rpm_cmd, self.vehicle, self.disturbance, self.mixer)

    def step(self, t, x, rpm_cmd):
        return self.advance(t, x, rpm_cmd, 1)

    def acceleration(self, t, x):
        """World-frame kinematic acceleration v' at ``(t, x)`` (independent of the command):
        Eq. (5), T R z_b / m - g z_w plus the external force."""
        v = self.vehicle
        rpm = x[RPM]
        T = float(self.mixer[3] @ (rpm * rpm))
        qw, qx, qy, qz = x[Q]
        zb = np.array([2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)])
        a = (T * zb + self.disturbance.force(t)) / v.mass
        a[2] -= G
        return a


# ---------------------------------------------------------------------------------------
# Compiled form (numba): the same equations as state_derivative and rk4_step, written in
# scalars. Disturbances stay Python callables; the caller evaluates them at the RK4 stage
# times (Plant.disturbance_samples) and passes them in as arrays, so any function of time is
# integrated exactly as the numpy path integrates it. tests/test_plant.py checks both agree.
# ---------------------------------------------------------------------------------------
@njit(**NB)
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


@njit(**NB)
def rk4_steps(x0, rpm_cmd, dt, n, forces, torques, mass, g, J, Jinv, D, k_m, w_min, w_max):
    """``n`` RK4 steps of length ``dt`` from ``x0`` under a held motor command.

    ``forces`` and ``torques`` are (2 n + 1, 3): the disturbance at t0 + i dt / 2.
    Returns the new state (quaternion re-normalised, motor speeds clipped each step).
    """
    x = x0.copy()
    rk4_inplace(x, rpm_cmd, dt, n, forces, torques, mass, g, J, Jinv, D, k_m, w_min, w_max, np.empty((6, 17)))
    return x


@njit(**NB)
def rk4_inplace(x, rpm_cmd, dt, n, forces, torques, mass, g, J, Jinv, D, k_m, w_min, w_max, work):
    """:func:`rk4_steps` on ``x`` in place, ``work`` (6, 17) its scratch (no allocation: the
    compiled loop's form)."""
    cmd, k1, k2, k3, k4, y = work[0, :4], work[1], work[2], work[3], work[4], work[5]
    for i in range(4):
        cmd[i] = min(max(rpm_cmd[i], w_min), w_max)  # Eq. (2)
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


@njit(**NB)
def acceleration_nb(x, f, mass, D, g, out):
    """:meth:`Plant.acceleration` into ``out``: Eq. (5), T R z_b / m - g z_w plus the external
    force ``f`` (3,), N, world frame."""
    T = (D[3, 0] * (x[13] * x[13]) + D[3, 1] * (x[14] * x[14])
         + D[3, 2] * (x[15] * x[15]) + D[3, 3] * (x[16] * x[16]))
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    out[0] = (T * (2.0 * (qx * qz + qw * qy)) + f[0]) / mass
    out[1] = (T * (2.0 * (qy * qz - qw * qx)) + f[1]) / mass
    out[2] = (T * (1.0 - 2.0 * (qx * qx + qy * qy)) + f[2]) / mass - g


@njit(**NB)
def motor_mixer_nb(D, scale, out):
    """:func:`motor_mixer` into ``out`` (4, 4)."""
    for i in range(4):
        for j in range(4):
            out[i, j] = D[i, j] * scale[j]
