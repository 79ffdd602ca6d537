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

On a vehicle with aerodynamic coefficients (:attr:`Vehicle.has_aero
<quadmpc.vehicle.Vehicle.has_aero>`), the body also feels the aerodynamic wrench of
:func:`aero_wrench_B` (RotorPy 3.0.0's ``Multirotor`` terms: parasitic drag, rotor drag,
translational lift, blade flapping) from the air-relative velocity ``v - wind``::

    m v' = ... + R F_aero_B,        J w' = ... + M_aero_B

Without them the plant's arithmetic is the rigid-body one above, bit for bit, and the wind
has no effect (docs/design/aerodynamics-and-wind.md "Aerodynamics and wind").

Eq. (1) writes a second derivative; see docs/design/plant-and-vehicle.md "Motor model" for why the
first-order reading is used. The plant is a pure function; time is the simulator's.

A motor fault (:mod:`quadmpc.faults`: ``weak``, ``off``) scales that motor's thrust and drag
coefficients, i.e. its column of D: the wrench is D diag(s) omega^2 with s_i the share the
motor keeps (:meth:`Plant.set_motor_scale`; the controller's model is not changed).
"""
from __future__ import annotations

import math
import warnings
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
           "motor_mixer_nb", "aero_wrench_B", "aero_force_W", "AeroConstants", "aero_constants",
           "derivative_nb"]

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


def aero_wrench_B(vehicle, v_air_B, w_B, rpm):
    """The aerodynamic force and moment on the body, body frame, as RotorPy 3.0.0 models them
    (``Multirotor.compute_body_wrench``; docs/design/aerodynamics-and-wind.md "Aerodynamics and wind").

    Parameters
    ----------
    vehicle : Vehicle
        Its coefficients ``c_Dx, c_Dy, c_Dz, k_d, k_z, k_h, k_flap`` and rotor positions.
    v_air_B : (3,) array
        Airspeed of the centre of mass in the body frame, ``R^T (v - wind)``, m/s.
    w_B : (3,) array
        Body rates, rad/s.
    rpm : (4,) array
        Rotor speeds, RPM.

    Returns
    -------
    F_B, M_B : (3,) arrays
        N and N m about the centre of mass: parasitic drag ``-|v_a| C_D v_a``; at each hub, with
        the hub's airspeed ``u_i = v_a + w x r_i``, the rotor drag ``H_i = -omega_i K u_i``
        (``K = diag(k_d, k_d, k_z)``) and the translational lift ``k_h (u_ix^2 + u_iy^2) z_b``,
        with their moments ``r_i x (H_i + lift_i)``; the flapping moments
        ``-k_flap omega_i (u_i x z_b)``. The thrust ``k_f omega^2`` and the drag torque are not
        included (they are the mixer's, Eq. 3).
    """
    v_a = np.asarray(v_air_B, dtype=float)
    w = np.asarray(w_B, dtype=float)
    rpm = np.asarray(rpm, dtype=float)
    C = np.array([vehicle.c_Dx, vehicle.c_Dy, vehicle.c_Dz])
    K = np.array([vehicle.k_d, vehicle.k_d, vehicle.k_z])
    F = -np.linalg.norm(v_a) * C * v_a               # parasitic drag at the centre of mass
    M = np.zeros(3)
    for r_i, om in zip(np.asarray(vehicle.rotor_positions), rpm):
        u = v_a + np.cross(w, r_i)                     # the hub's airspeed
        f_i = -om * K * u                              # rotor drag (H force)
        f_i[2] += vehicle.k_h * (u[0] * u[0] + u[1] * u[1])   # translational lift
        F += f_i
        M += np.cross(r_i, f_i) - vehicle.k_flap * om * np.array([u[1], -u[0], 0.0])   # u x z_b
    return F, M


def aero_force_W(x, vehicle, wind=None):
    """The aerodynamic force on the vehicle in state ``x``, world frame, N (0 on a vehicle
    without aerodynamic coefficients): ``R F_aero_B`` of :func:`aero_wrench_B` with the
    airspeed from ``v - wind`` (``wind`` (3,) m/s, world frame; None is still air)."""
    if not vehicle.has_aero:
        return np.zeros(3)
    R = quat_to_rot(x[Q])
    v_rel = x[V] if wind is None else x[V] - np.asarray(wind, dtype=float)
    F, _ = aero_wrench_B(vehicle, R.T @ v_rel, x[W], x[RPM])
    return R @ F


def state_derivative(t, x, rpm_cmd, vehicle, disturbance=NO_DISTURBANCE, mixer=None, wind=None):
    """Time derivative of the state ``x`` under motor commands ``rpm_cmd`` (RPM); ``mixer``
    replaces the vehicle's D (a motor fault's). ``wind`` is the wind at the vehicle, (3,)
    m/s, world frame (None: still air); it acts only through the aerodynamic terms
    (:func:`aero_wrench_B`), so not at all on a vehicle without aerodynamic coefficients."""
    q, w, rpm = x[Q], x[W], x[RPM]
    D = vehicle.mixer if mixer is None else mixer
    wrench = D @ (rpm * rpm)                                 # Eq. (3): [tau_x, tau_y, tau_z, T]
    R = quat_to_rot(q)
    J = vehicle.inertia
    dx = np.empty(STATE_SIZE)
    dx[P] = x[V]
    if vehicle.has_aero:
        v_rel = x[V] if wind is None else x[V] - np.asarray(wind, dtype=float)
        F_aero, M_aero = aero_wrench_B(vehicle, R.T @ v_rel, w, rpm)
        dx[V] = (wrench[3] * R[:, 2] + R @ F_aero + disturbance.force(t)) / vehicle.mass
        wrench[:3] += M_aero
    else:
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


def rk4_step(t, x, rpm_cmd, dt, vehicle, disturbance=NO_DISTURBANCE, mixer=None, wind=None):
    """One classical Runge-Kutta step; the quaternion is re-normalised onto S^3 (so R on SO(3)).
    ``wind`` is None (still air) or a callable ``t -> (3,)`` m/s, world frame, evaluated at
    the stage times."""
    wa = wb = wc = None
    if wind is not None:
        wa, wb, wc = wind(t), wind(t + 0.5 * dt), wind(t + dt)
    k1 = state_derivative(t, x, rpm_cmd, vehicle, disturbance, mixer, wa)
    k2 = state_derivative(t + 0.5 * dt, x + 0.5 * dt * k1, rpm_cmd, vehicle, disturbance, mixer, wb)
    k3 = state_derivative(t + 0.5 * dt, x + 0.5 * dt * k2, rpm_cmd, vehicle, disturbance, mixer, wb)
    k4 = state_derivative(t + dt, x + dt * k3, rpm_cmd, vehicle, disturbance, mixer, wc)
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
    wind : callable or None
        ``t -> (3,)`` wind velocity at the vehicle, world frame, m/s (:mod:`quadmpc.wind`);
        None is still air. It acts through the aerodynamic terms only: on a vehicle without
        aerodynamic coefficients it has no effect, and a warning says so.
    """

    def __init__(self, vehicle, dt=1e-3, disturbance=NO_DISTURBANCE, backend="numba", wind=None):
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
        if wind is not None and not callable(wind):
            raise ValueError(f"wind: expected a callable t -> (3,) m/s or None, got {type(wind).__name__}")
        if wind is not None and not vehicle.has_aero:
            warnings.warn(f"vehicle {vehicle.name!r} has no aerodynamic coefficients: the wind has no effect",
                          stacklevel=2)
        self.wind = wind if vehicle.has_aero else None
        self.aero = aero_constants(vehicle)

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

    def winds(self, ts):
        """The wind at the times of the array ``ts``, shape ``ts.shape + (3,)``, m/s, world frame
        (zeros in still air): one vectorised call for a wind that offers ``many(ts)``
        (:mod:`quadmpc.wind`), else one call per time."""
        ts = np.asarray(ts, dtype=float)
        if self.wind is None:
            return np.zeros(ts.shape + (3,))
        many = getattr(self.wind, "many", None)
        if many is not None:
            return np.asarray(many(ts), dtype=float).reshape(ts.shape + (3,))
        return np.array([np.asarray(self.wind(float(s)), dtype=float) for s in ts.ravel()]).reshape(ts.shape + (3,))

    def wind_samples(self, t, n):
        """The wind (2 n + 1, 3), m/s, world frame, at the RK4 stage times t + i dt / 2."""
        return self.winds(t + 0.5 * self.dt * np.arange(2 * n + 1))

    def wind_at(self, t):
        """The wind at time ``t``, (3,) m/s, world frame (zeros in still air)."""
        return _ZERO3 if self.wind is None else np.asarray(self.wind(t), dtype=float)

    def advance(self, t, x, rpm_cmd, n):
        """``n`` physics steps from ``(t, x)`` with the motor command held."""
        if self.backend == "numpy":
            for i in range(n):
                x = rk4_step(t + i * self.dt, x, rpm_cmd, self.dt, self.vehicle, self.disturbance, self.mixer,
                             self.wind)
            return x
        f, tau = self.disturbance_samples(t, n)
        if self.aero is None:
            return rk4_steps(np.asarray(x, dtype=float), np.asarray(rpm_cmd, dtype=float), self.dt, n,
                             f, tau, self.constants)
        return rk4_steps(np.asarray(x, dtype=float), np.asarray(rpm_cmd, dtype=float), self.dt, n,
                         f, tau, self.constants, self.wind_samples(t, n), self.aero)

    def derivative(self, t, x, rpm_cmd):
        wind = None if self.wind is None else self.wind(t)
        return state_derivative(t, x, rpm_cmd, self.vehicle, self.disturbance, self.mixer, wind)

    def aero_force(self, t, x):
        """The aerodynamic force at ``(t, x)``, world frame, N (:func:`aero_force_W` in the
        plant's wind; zeros on a vehicle without aerodynamics)."""
        return aero_force_W(x, self.vehicle, self.wind_at(t))

    def step(self, t, x, rpm_cmd):
        return self.advance(t, x, rpm_cmd, 1)

    def acceleration(self, t, x):
        """World-frame kinematic acceleration v' at ``(t, x)`` (independent of the command):
        Eq. (5), T R z_b / m - g z_w plus the external and the aerodynamic force."""
        v = self.vehicle
        rpm = x[RPM]
        T = float(self.mixer[3] @ (rpm * rpm))
        qw, qx, qy, qz = x[Q]
        zb = np.array([2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)])
        if v.has_aero:
            a = (T * zb + aero_force_W(x, v, self.wind_at(t)) + self.disturbance.force(t)) / v.mass
        else:
            a = (T * zb + self.disturbance.force(t)) / v.mass
        a[2] -= G
        return a


# ---------------------------------------------------------------------------------------
# Compiled form (numba): the same equations as state_derivative and rk4_step, written in
# scalars. Disturbances stay Python callables; the caller evaluates them at the RK4 stage
# times (Plant.disturbance_samples) and passes them in as arrays, so any function of time is
# integrated exactly as the numpy path integrates it. tests/test_plant.py checks both agree.
# ---------------------------------------------------------------------------------------
class AeroConstants(NamedTuple):
    """A vehicle's aerodynamic coefficients as the compiled plant reads them (the fields of
    :class:`~quadmpc.vehicle.Vehicle`, same units; ``r`` (4, 3) the rotor positions, m, body frame)."""

    c_Dx: float
    c_Dy: float
    c_Dz: float
    k_d: float
    k_z: float
    k_h: float
    k_flap: float
    r: np.ndarray


def aero_constants(vehicle):
    """:class:`AeroConstants` of a vehicle, or None for one without aerodynamic coefficients
    (the compiled plant then runs the rigid-body arithmetic alone)."""
    if not vehicle.has_aero:
        return None
    v = vehicle
    return AeroConstants(float(v.c_Dx), float(v.c_Dy), float(v.c_Dz), float(v.k_d), float(v.k_z),
                         float(v.k_h), float(v.k_flap), np.array(v.rotor_positions, dtype=float))


@njit(inline="always", **NB)
def _aero_core(R, x, wind, ac):
    """:func:`aero_wrench_B` in scalars at state ``x`` (its rotation ``R``, row-major as a 9-tuple
    r00 ... r22, given: the caller's) in the wind ``wind`` (3,) m/s, world: the force, world frame (R F_aero_B), N, and
    the moment, body frame, N m, as a 6-tuple.

    The four rotors' terms are summed before the coefficients multiply them: with the hub
    airspeed ``u_i = v_a + w x r_i`` and ``S = sum_i omega_i u_i``, the rotor drag is
    ``-diag(k_d, k_d, k_z) S``, the flapping moment ``-k_flap (S_y, -S_x, 0)``, and only the
    hub forces' moments ``r_i x f_i`` and the lift need each rotor (one pass, no array written)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    wx, wy, wz = x[10], x[11], x[12]
    ex, ey, ez = x[3] - wind[0], x[4] - wind[1], x[5] - wind[2]
    vx = r00 * ex + r10 * ey + r20 * ez       # R^T (v - wind)
    vy = r01 * ex + r11 * ey + r21 * ez
    vz = r02 * ex + r12 * ey + r22 * ez
    sp = math.sqrt(vx * vx + vy * vy + vz * vz)
    kd, kz, kh = ac.k_d, ac.k_z, ac.k_h
    Sx = Sy = Sz = 0.0                  # sum omega_i u_i
    Lz = 0.0                            # the lift, sum k_h (u_x^2 + u_y^2)
    Ax = Ay = 0.0                       # sum r_i,y f_i,z and sum r_i,x f_i,z
    Bx = By = 0.0                       # sum r_i,z omega_i u_i,y and sum r_i,z omega_i u_i,x
    C = 0.0                             # sum omega_i (r_i,x u_i,y - r_i,y u_i,x)
    r = ac.r
    for i in range(4):
        rx, ry, rz = r[i, 0], r[i, 1], r[i, 2]
        ux = vx + (wy * rz - wz * ry)
        uy = vy + (wz * rx - wx * rz)
        uz = vz + (wx * ry - wy * rx)
        om = x[13 + i]
        oux, ouy, ouz = om * ux, om * uy, om * uz
        lift = kh * (ux * ux + uy * uy)
        fz = lift - kz * ouz
        Sx += oux
        Sy += ouy
        Sz += ouz
        Lz += lift
        Ax += ry * fz
        Ay += rx * fz
        Bx += rz * ouy
        By += rz * oux
        C += rx * ouy - ry * oux
    Fx = -sp * ac.c_Dx * vx - kd * Sx
    Fy = -sp * ac.c_Dy * vy - kd * Sy
    Fz = -sp * ac.c_Dz * vz - kz * Sz + Lz
    Mx = Ax + kd * Bx - ac.k_flap * Sy     # r x f: ry fz - rz fy, fy = -k_d omega u_y
    My = -kd * By - Ay + ac.k_flap * Sx    # rz fx - rx fz
    Mz = -kd * C                           # rx fy - ry fx
    return (r00 * Fx + r01 * Fy + r02 * Fz, r10 * Fx + r11 * Fy + r12 * Fz, r20 * Fx + r21 * Fy + r22 * Fz,
            Mx, My, Mz)


@njit(inline="always", **NB)
def _rotation(qw, qx, qy, qz):
    """R(q), row-major as a 9-tuple."""
    return (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy),
            2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx),
            2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))


@njit(**NB)
def _aero_nb(x, wind, ac, fm):
    """:func:`aero_wrench_B` in scalars, at state ``x`` in the wind ``wind`` (3,) m/s, world:
    ``fm[0:3]`` the force, world frame (R F_aero_B), N; ``fm[3:6]`` the moment, body frame, N m."""
    fm[0], fm[1], fm[2], fm[3], fm[4], fm[5] = _aero_core(_rotation(x[6], x[7], x[8], x[9]), x, wind, ac)


@njit(inline="always", **NB)   # inlined in the RK4 stages: a call passes AeroConstants' array by reference count
def _deriv(x, cmd, f, tau, pc, out, wind=None, ac=None):
    """The state derivative into ``out`` with the constants ``pc`` (:class:`PlantConstants`);
    with ``ac`` (:class:`AeroConstants`) and ``wind`` (3,), the aerodynamic wrench is added
    (without, numba compiles the rigid-body arithmetic alone)."""
    mass, g, J, Jinv, D, k_m = pc.mass, pc.g, pc.J, pc.J_inv, pc.D, pc.k_m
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
    if ac is None:
        out[3] = (T * zx + f[0]) / mass
        out[4] = (T * zy + f[1]) / mass
        out[5] = (T * zz + f[2]) / mass - g
    else:   # the rotation once, shared with the aerodynamics (its third column is z_b above)
        ax_, ay_, az_, mx_, my_, mz_ = _aero_core(_rotation(qw, qx, qy, qz), x, wind, ac)
        out[3] = (T * zx + ax_ + f[0]) / mass
        out[4] = (T * zy + ay_ + f[1]) / mass
        out[5] = (T * zz + az_ + f[2]) / mass - g
        tx += mx_
        ty += my_
        tz += mz_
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
def derivative_nb(x, cmd, f, tau, pc, out, wind=None, ac=None):
    """The compiled state derivative (the RK4 stages' function) into ``out``, for tests: the
    command ``cmd`` as given (unclipped); ``pc``, ``ac``, ``wind`` as :func:`_deriv`."""
    _deriv(x, cmd, f, tau, pc, out, wind, ac)


@njit(**NB)
def rk4_steps(x0, rpm_cmd, dt, n, forces, torques, pc, winds=None, ac=None):
    """``n`` RK4 steps of length ``dt`` from ``x0`` under a held motor command, with the
    constants ``pc`` (:class:`PlantConstants`, its mixer ``D`` the one flown: a motor fault's).

    ``forces`` and ``torques`` are (2 n + 1, 3): the disturbance at t0 + i dt / 2; so are
    ``winds`` (m/s, world frame), read only with ``ac`` (:class:`AeroConstants`, the
    aerodynamics; None: none).
    Returns the new state (quaternion re-normalised, motor speeds clipped each step).
    """
    x = x0.copy()
    if ac is None:
        rk4_inplace(x, rpm_cmd, dt, n, forces, torques, pc, np.empty((6, 17)))
    else:
        rk4_inplace(x, rpm_cmd, dt, n, forces, torques, pc, np.empty((6, 17)), winds, ac)
    return x


@njit(**NB)
def rk4_inplace(x, rpm_cmd, dt, n, forces, torques, pc, work, winds=None, ac=None):
    """:func:`rk4_steps` on ``x`` in place, ``work`` (6, 17) its scratch (no allocation: the
    compiled loop's form). With ``ac`` (:class:`AeroConstants`), the aerodynamics in the winds
    ``winds`` (2 n + 1, 3), m/s, world frame, at the RK4 stage times; without (a vehicle without
    aerodynamics), numba compiles the rigid-body arithmetic alone."""
    cmd, k1, k2, k3, k4, y = work[0, :4], work[1], work[2], work[3], work[4], work[5]
    w_min, w_max = pc.omega_min, pc.omega_max
    for i in range(4):
        cmd[i] = min(max(rpm_cmd[i], w_min), w_max)  # Eq. (2)
    h = 0.5 * dt
    for s in range(n):
        a, b, c = forces[2 * s], forces[2 * s + 1], forces[2 * s + 2]
        ta, tb, tc = torques[2 * s], torques[2 * s + 1], torques[2 * s + 2]
        if ac is None:
            _deriv(x, cmd, a, ta, pc, k1)
        else:
            _deriv(x, cmd, a, ta, pc, k1, winds[2 * s], ac)
        for i in range(17):
            y[i] = x[i] + h * k1[i]
        if ac is None:
            _deriv(y, cmd, b, tb, pc, k2)
        else:
            _deriv(y, cmd, b, tb, pc, k2, winds[2 * s + 1], ac)
        for i in range(17):
            y[i] = x[i] + h * k2[i]
        if ac is None:
            _deriv(y, cmd, b, tb, pc, k3)
        else:
            _deriv(y, cmd, b, tb, pc, k3, winds[2 * s + 1], ac)
        for i in range(17):
            y[i] = x[i] + dt * k3[i]
        if ac is None:
            _deriv(y, cmd, c, tc, pc, k4)
        else:
            _deriv(y, cmd, c, tc, pc, k4, winds[2 * s + 2], ac)
        for i in range(17):
            x[i] = x[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        nq = np.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        for i in range(6, 10):
            x[i] /= nq
        for i in range(13, 17):
            x[i] = min(max(x[i], w_min), w_max)


@njit(**NB)
def acceleration_nb(x, f, mass, D, g, out, wind=None, ac=None, fm=None):
    """:meth:`Plant.acceleration` into ``out``: Eq. (5), T R z_b / m - g z_w plus the external
    force ``f`` (3,), N, world frame; with ``ac`` (:class:`AeroConstants`), ``wind`` (3,) and
    ``fm`` (6,) scratch, plus the aerodynamic force."""
    T = (D[3, 0] * (x[13] * x[13]) + D[3, 1] * (x[14] * x[14])
         + D[3, 2] * (x[15] * x[15]) + D[3, 3] * (x[16] * x[16]))
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    if ac is None:
        out[0] = (T * (2.0 * (qx * qz + qw * qy)) + f[0]) / mass
        out[1] = (T * (2.0 * (qy * qz - qw * qx)) + f[1]) / mass
        out[2] = (T * (1.0 - 2.0 * (qx * qx + qy * qy)) + f[2]) / mass - g
    else:
        _aero_nb(x, wind, ac, fm)
        out[0] = (T * (2.0 * (qx * qz + qw * qy)) + fm[0] + f[0]) / mass
        out[1] = (T * (2.0 * (qy * qz - qw * qx)) + fm[1] + f[1]) / mass
        out[2] = (T * (1.0 - 2.0 * (qx * qx + qy * qy)) + fm[2] + f[2]) / mass - g


@njit(**NB)
def motor_mixer_nb(D, scale, out):
    """:func:`motor_mixer` into ``out`` (4, 4)."""
    for i in range(4):
        for j in range(4):
            out[i, j] = D[i, j] * scale[j]
