"""``indi``: differential-flatness control with incremental nonlinear dynamic inversion.

A peer of the paper's controller, after Tal and Karaman, "Accurate Tracking of Aggressive
Quadrotor Trajectories Using Incremental Nonlinear Dynamic Inversion and Differential
Flatness", IEEE TCST 2021 (arXiv 1809.04048); docs/design/indi.md gives the reading of that
paper and every decision below. All of it runs at the attitude rate (200 Hz), no slow part::

    a_c   = a_ref + k_p (p_ref - p) + k_v (v_ref - v) + k_a (a_ref - a_f)        # outer loop
    c     = f_f / m + (a_c - a_f)                  # thrust per mass: the INDI increment on the
                                                   # filtered specific force (accelerometer)
    T, R^d, w^d, dw^d = flatness(c - g e3, j_ref, s_ref, yaw_ref ...)   # jerk, snap feed-forward
    alpha_c = k_R log(R^T R^d) + k_w (R_e w^d - w) + R_e dw^d             # attitude, body frame
    tau_c = tau_f + J (alpha_c - alpha_f)          # the INDI increment on the filtered gyro
                                                   # derivative and the rotor speeds' torque
    rotor speeds = Eq. (43) allocation of (tau_c, T), then the motor lead

``f_f`` (N, world) and ``tau_f`` (N m, body) are the thrust vector and the torque of the
rotor speeds, ``a_f`` the measured acceleration, ``alpha_f`` the derivative of the measured
body rate: all four through the same second-order low-pass filter (:class:`IndiFilter`), each
taken as its mean over the last step, so that the increments compare signals of the same age
(Tal and Karaman's synchronisation).
The rotor speeds are the motor model's (the first-order lag of Table 1 driven by the
controller's own commands, :class:`~quadmpc.control.controllers.MotorLead`): the world shows
no rotor-speed measurement, and an error of that model (a weak motor, a wrong k_f) enters
``tau_f`` and ``a_f`` alike and is taken out by the increment like any other disturbance
(docs/design/indi.md "Rotor speeds: modelled, not measured").

The controller reads only the :class:`~quadmpc.interfaces.Measurement` (position, velocity,
acceleration, attitude, rate; through the measurement guard). Its compiled step
(:func:`indi_step`) is its only form: ``compiled=False`` calls the same kernel from Python.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.linalg import expm

from .._nbvec import NB, NB_LOOP, mat_vec, vec3, write3, write_cols
from ..interfaces import KERNEL_OK, CompiledStep
from ..so3 import angle_log_nb, rotation_error_nb
from ..vehicle import G
from .controllers import HAVE_PREV, AttitudeOnlyController, CascadeState, LeadParams, _CascadeBase, finish_nb
from .allocation import AllocatorArrays
from .flatness import FlatParams, flat_core, flat_params
from .guard import GuardParams, GuardSettings, guard_nb
from .pid import PositionPIDParams, _number, _vec3, clamp_nb

__all__ = ["IndiGains", "IndiController", "IndiFilter", "IndiParams", "IndiState", "IndiConstants",
           "indi_step", "outer_accel_nb", "thrust_increment_nb", "attitude_accel_nb", "torque_increment_nb",
           "filter_update_nb", "filtered_mean_nb", "filtered_rate_nb", "make_indi", "IndiAttitudeLaw", "IndiAttitudeOnly", "make_indi_attitude_only", "INDI_GAINS"]

W_ROWS, TAU_ROWS, F_ROWS, A_ROWS = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
"""Rows of :attr:`IndiState.filt`: body rate (rad/s), rotor torque (N m, body), thrust vector
(N, world), measured acceleration (m/s^2, world)."""
N_FILTERED = 12


@dataclass(frozen=True)
class IndiGains:
    """Gains and filter of ``indi`` (per axis [x, y, z] where three numbers).

    Attributes
    ----------
    k_p : (3,) 1/s^2. Acceleration per m of position error.
    k_v : (3,) 1/s. Acceleration per m/s of velocity error.
    k_a : (3,) dimensionless. Acceleration per m/s^2 of error between the reference's and
        the filtered measured acceleration.
    k_R : (3,) 1/s^2. Angular acceleration per rad of attitude error log(R^T R^d).
    k_w : (3,) 1/s. Angular acceleration per rad/s of rate error.
    f_cut : float, Hz. Natural frequency of the second-order low-pass filter applied to every
        signal of the increments.
    zeta : float. Its damping ratio.
    thrust_fraction : float in (0, 1]. |c| <= thrust_fraction T_max / m (as ``pid-ff``).
    max_tilt_deg : float, degrees. Largest angle between c and z_w (upright flight).
    c_z_min : float, m/s^2. Smallest vertical component of c (upright flight).
    """

    k_p: tuple = (16.0, 16.0, 16.0)
    k_v: tuple = (8.0, 8.0, 8.0)
    k_a: tuple = (0.0, 0.0, 0.0)
    k_R: tuple = (170.0, 170.0, 60.0)
    k_w: tuple = (26.0, 26.0, 16.0)
    f_cut: float = 25.0
    zeta: float = 0.7071
    thrust_fraction: float = 0.9
    max_tilt_deg: float = 60.0
    c_z_min: float = 1.0

    def __post_init__(self):
        for name in ("k_p", "k_v", "k_R", "k_w"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name), positive=True))
        object.__setattr__(self, "k_a", _vec3("k_a", self.k_a))
        object.__setattr__(self, "f_cut", _number("f_cut", self.f_cut))
        object.__setattr__(self, "zeta", _number("zeta", self.zeta, hi=5.0))
        object.__setattr__(self, "thrust_fraction", _number("thrust_fraction", self.thrust_fraction, hi=1.0))
        object.__setattr__(self, "max_tilt_deg", _number("max_tilt_deg", self.max_tilt_deg, hi=89.0))
        object.__setattr__(self, "c_z_min", _number("c_z_min", self.c_z_min))


INDI_GAINS = IndiGains()
"""The registered gains: the start of benchmarks/tune_indi.py (poles placed at Tal and Karaman's
bandwidths); the search's best point is not adopted (docs/design/indi.md "Tuning")."""


class IndiFilter(NamedTuple):
    """The second-order low-pass y'' = w_n^2 (u - y) - 2 zeta w_n y', exactly discretised for
    an input held over the step (zero-order hold): [y, y']_{k+1} = Ad [y, y']_k + Bd u_k.

    The filtered gyro derivative alpha_f is the derivative of the filtered rate (its mean over
    the last step, :func:`filtered_rate_nb`): the same filter and the same delay as every other
    filtered signal (:func:`filtered_mean_nb`)."""

    Ad: np.ndarray
    Bd: np.ndarray

    @classmethod
    def design(cls, f_cut, zeta, dt):
        """The filter of natural frequency ``f_cut`` (Hz) and damping ``zeta`` for the step ``dt`` (s)."""
        wn = 2.0 * math.pi * float(f_cut)
        A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
        M = np.zeros((3, 3))
        M[:2, :2], M[1, 2] = A * dt, wn * wn * dt
        E = expm(M)                                  # [[Ad, Bd], [0, 1]]
        return cls(np.ascontiguousarray(E[:2, :2]), np.ascontiguousarray(E[:2, 2]))


class IndiParams(NamedTuple):
    """Constants of the INDI laws: gains (3,) ``k_p``, ``k_v``, ``k_a``, ``k_R``, ``k_w``, the
    inertia ``J`` (3, 3), the mixer ``D`` (4, 4) and the :class:`IndiFilter` matrices."""

    k_p: np.ndarray
    k_v: np.ndarray
    k_a: np.ndarray
    k_R: np.ndarray
    k_w: np.ndarray
    J: np.ndarray
    D: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray


class IndiState(NamedTuple):
    """The filters' state: ``filt`` (12, 3), per filtered signal (rows :data:`W_ROWS` ...)
    its value, its derivative and its value a step before; ``flags[0]`` 1 once the filters
    hold a value."""

    filt: np.ndarray
    flags: np.ndarray


class IndiConstants(NamedTuple):
    flat: FlatParams
    indi: IndiParams
    pos: PositionPIDParams
    alloc: AllocatorArrays
    lead: LeadParams
    continuous_branch: bool
    guard: GuardParams


class IndiStepState(NamedTuple):
    cascade: CascadeState
    indi: IndiState


class IndiController(_CascadeBase):
    """``indi`` behind the :class:`~quadmpc.interfaces.Controller` interface (module docstring).

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle the controller believes it flies (mass, inertia, mixer, motor lag).
    gains : IndiGains
    dt_attitude : float, s
    name : str
    compiled : bool
        Fly in the compiled loop (True) or call the same kernel from a Python loop.
    continuous_branch : bool
        Inverted flight: flatness's continuous branch (the heading transported, as ``pid-ff``'s)
        and only |c| clamped.
    """

    name = "indi"
    reads_acceleration = True
    """Its thrust increment needs the vehicle's true acceleration (every force in it): a loop
    that has no accelerometer gives it the velocity's difference, not a thrust model's value
    (:func:`quadmpc.integrations.rotorpy.measurement_from_rotorpy`)."""
    guard_settings = GuardSettings(uses=(True, True, True, True, True), motor_stop_share=math.inf)
    """The measurement guard (docs/design/guard-and-faults.md "The guard"): it reads every channel, the
    acceleration too; the increments take a weak motor's missing torque and thrust as a
    disturbance, so no motor share is a reason to stop."""

    def __init__(self, vehicle, gains=INDI_GAINS, dt_attitude=5e-3, name="indi", compiled=True,
                 continuous_branch=False, **kw):
        super().__init__(vehicle, None, dt_attitude=dt_attitude, **kw)
        self.gains, self.name, self.compiled = gains, name, bool(compiled)
        self.continuous_branch = bool(continuous_branch)
        self.c_max = gains.thrust_fraction * vehicle.thrust_max / vehicle.mass
        if self.c_max <= G:
            raise ValueError(f"thrust_fraction: {gains.thrust_fraction:g} of {vehicle.name}'s thrust gives at most "
                             f"{self.c_max:.3g} m/s^2, below g: indi could not hold the vehicle up")
        self.filter = IndiFilter.design(gains.f_cut, gains.zeta, self.dt)
        self.indi_state = IndiState(np.zeros((N_FILTERED, 3)), np.zeros(1))
        g = gains
        self.params = IndiParams(np.array(g.k_p), np.array(g.k_v), np.array(g.k_a), np.array(g.k_R),
                                 np.array(g.k_w), np.array(vehicle.inertia), np.array(vehicle.mixer),
                                 self.filter.Ad, self.filter.Bd)
        self._step = None
        self.reset()

    def reset(self):
        super().reset()
        self.indi_state.filt[:] = 0.0
        self.indi_state.flags[0] = 0.0

    def update(self, t, meas, reference):
        return self._run_compiled(t, meas, reference)

    def compiled_step(self):
        """The :class:`~quadmpc.interfaces.CompiledStep` of ``indi`` (no slow-rate part)."""
        if self._step is None:
            g = self.gains
            pos = PositionPIDParams(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), float(self.c_max),
                                    float(g.c_z_min), float(math.tan(math.radians(g.max_tilt_deg))), float(self.dt))
            consts = IndiConstants(flat_params(self.vehicle.mass), self.params, pos, self.allocator.arrays,
                                   self.motors.params, self.continuous_branch, self.guard.params)
            self._step = CompiledStep(indi_step, consts, IndiStepState(self.state, self.indi_state), None, None,
                                      self.dt)
        return self._step


class IndiAttitudeLaw:
    """``indi``'s attitude law and torque increment with the
    :class:`~quadmpc.control.attitude.AttitudeLaw` call ``torque(R, w, R_des, w_des, dw_des)``,
    for the attitude-only test of Sec. 4.1 (:class:`IndiAttitudeOnly`): the rate and rotor-torque
    filters and increments of :func:`indi_step`, through the same compiled functions. ``rpm``
    is the motor model's prediction it reads (the cascade's ``MotorLead.rpm``)."""

    def __init__(self, params, rpm, dt):
        self.params, self.rpm, self.dt = params, rpm, float(dt)
        self.filt, self.started = np.zeros((6, 3)), False

    def reset(self):
        self.filt[:] = 0.0
        self.started = False

    def torque(self, R, w, R_des, w_des, dw_des):
        p = self.params
        tau_rotors = (p.D @ (self.rpm * self.rpm))[:3]
        u = np.concatenate([w, tau_rotors])
        if not self.started:
            self.filt[:, 0] = self.filt[:, 2] = u
            self.started = True
        for r in range(6):
            filter_update_nb(self.filt, r, float(u[r]), p.Ad, p.Bd)
        alpha_f = tuple(filtered_rate_nb(self.filt, r, self.dt) for r in range(3))
        tau_f = tuple(filtered_mean_nb(self.filt, r) for r in range(3, 6))
        R_des = np.asarray(R_des, dtype=float)
        alpha_c = attitude_accel_nb(np.ascontiguousarray(R, dtype=float), tuple(w), tuple(R_des[:, 0]),
                                    tuple(R_des[:, 1]), tuple(R_des[:, 2]), tuple(w_des), tuple(dw_des), p)
        return np.array(torque_increment_nb(tau_f, alpha_f, alpha_c, p.J))


class IndiAttitudeOnly(AttitudeOnlyController):
    """Sec. 4.1's attitude-only test (Eq. 44) flown by ``indi``'s attitude level: hover thrust
    as :class:`~quadmpc.control.controllers.AttitudeOnlyController`'s, :class:`IndiAttitudeLaw`
    for the torque. Python only, as that test is."""

    guard_settings = IndiController.guard_settings

    def __init__(self, vehicle, gains=INDI_GAINS, name="indi", dt_attitude=5e-3, **kw):
        ctrl = IndiController(vehicle, gains, dt_attitude=dt_attitude)
        _CascadeBase.__init__(self, vehicle, None, dt_attitude=dt_attitude, **kw)
        self.attitude = IndiAttitudeLaw(ctrl.params, self.motors.rpm, dt_attitude)
        self.name = name

    def reset(self):
        super().reset()
        self.attitude.reset()


def make_indi_attitude_only(vehicle, **kw):
    """``indi`` on an attitude scenario (:class:`IndiAttitudeOnly`)."""
    return IndiAttitudeOnly(vehicle, **kw)


def make_indi(vehicle, mpc_overrides=None, gains=None, dt_attitude=5e-3, **kw):
    """``indi`` with the registered gains (or ``gains``). ``mpc_overrides`` has no MPC to act
    on and is ignored, except ``inverted``: a scenario that plans inverted flight gets the
    continuous flatness branch."""
    inverted = bool((mpc_overrides or {}).get("inverted", False))
    return IndiController(vehicle, gains if gains is not None else INDI_GAINS, dt_attitude=dt_attitude,
                          continuous_branch=inverted, **kw)


# ---------------------------------------------------------------------------------------
# The laws (numba; each is callable from Python, the tests call them on the plant's values)
# ---------------------------------------------------------------------------------------
@njit(**NB)
def filter_update_nb(filt, row, u, Ad, Bd):
    """One step of the low-pass of row ``row`` of ``filt`` with the input ``u`` held; the
    value before the step goes to column 2."""
    y, dy = filt[row, 0], filt[row, 1]
    filt[row, 2] = y
    filt[row, 0] = Ad[0, 0] * y + Ad[0, 1] * dy + Bd[0] * u
    filt[row, 1] = Ad[1, 0] * y + Ad[1, 1] * dy + Bd[1] * u


@njit(**NB)
def filtered_mean_nb(filt, row):
    """The filtered signal's mean over the last step (trapezoid of its two ends)."""
    return 0.5 * (filt[row, 0] + filt[row, 2])


@njit(**NB)
def filtered_rate_nb(filt, row, dt):
    """The filtered signal's derivative's mean over the last step, exactly (y_k - y_k-1) / dt:
    the same instant as :func:`filtered_mean_nb` (the middle of the step). The filter's own
    derivative state at the sample is not used: with the input held over the step it lags a
    ramp's slope (by 5 % at 25 Hz and 5 ms, docs/design/indi.md "Filters and synchronisation")."""
    return (filt[row, 0] - filt[row, 2]) / dt


@njit(**NB)
def outer_accel_nb(p, v, a_f, D, k):
    """a_c = a_ref + k_p (p_ref - p) + k_v (v_ref - v) + k_a (a_ref - a_f), world frame;
    ``D`` the reference's (5, 3) [p, v, a, j, s]."""
    return (D[2, 0] + k.k_p[0] * (D[0, 0] - p[0]) + k.k_v[0] * (D[1, 0] - v[0]) + k.k_a[0] * (D[2, 0] - a_f[0]),
            D[2, 1] + k.k_p[1] * (D[0, 1] - p[1]) + k.k_v[1] * (D[1, 1] - v[1]) + k.k_a[1] * (D[2, 1] - a_f[1]),
            D[2, 2] + k.k_p[2] * (D[0, 2] - p[2]) + k.k_v[2] * (D[1, 2] - v[2]) + k.k_a[2] * (D[2, 2] - a_f[2]))


@njit(**NB)
def thrust_increment_nb(a_c, a_f, f_f, mass):
    """The thrust per mass the vehicle needs, world frame: c = f_f / m + (a_c - a_f).

    With a = f / m + F_ext / m - g e3, ``a_f`` measured and ``f_f`` the thrust vector (N) of the
    same instant, c = a_c + g e3 - F_ext / m: the thrust that gives a_c whatever the unmodelled
    force, without a model of that force."""
    return (f_f[0] / mass + a_c[0] - a_f[0], f_f[1] / mass + a_c[1] - a_f[1], f_f[2] / mass + a_c[2] - a_f[2])


@njit(**NB)
def attitude_accel_nb(R, w, x_b, y_b, z_b, w_d, dw_d, k):
    """alpha_c = k_R log(R^T R^d) + k_w (R_e w^d - w) + R_e dw^d (rad/s^2, body frame): the
    desired rates and angular acceleration, given in the desired body frame, carried into the
    current one by R_e = R^T R^d."""
    e = rotation_error_nb(R, x_b, y_b, z_b)
    _, lg = angle_log_nb(e)
    ew = (e[0] * w_d[0] + e[1] * w_d[1] + e[2] * w_d[2], e[3] * w_d[0] + e[4] * w_d[1] + e[5] * w_d[2],
          e[6] * w_d[0] + e[7] * w_d[1] + e[8] * w_d[2])
    edw = (e[0] * dw_d[0] + e[1] * dw_d[1] + e[2] * dw_d[2], e[3] * dw_d[0] + e[4] * dw_d[1] + e[5] * dw_d[2],
           e[6] * dw_d[0] + e[7] * dw_d[1] + e[8] * dw_d[2])
    return (k.k_R[0] * lg[0] + k.k_w[0] * (ew[0] - w[0]) + edw[0],
            k.k_R[1] * lg[1] + k.k_w[1] * (ew[1] - w[1]) + edw[1],
            k.k_R[2] * lg[2] + k.k_w[2] * (ew[2] - w[2]) + edw[2])


@njit(**NB)
def torque_increment_nb(tau_f, alpha_f, alpha_c, J):
    """tau_c = tau_f + J (alpha_c - alpha_f), N m, body frame: the torque that changes the
    angular acceleration from alpha_f to alpha_c, whatever the gyroscopic and unmodelled
    torques (they are in alpha_f)."""
    d = mat_vec(J, (alpha_c[0] - alpha_f[0], alpha_c[1] - alpha_f[1], alpha_c[2] - alpha_f[2]))
    return (tau_f[0] + d[0], tau_f[1] + d[1], tau_f[2] + d[2])


@njit(**NB_LOOP)
def indi_step(t, meas, ref, k, s, out):
    """One attitude step of ``indi`` (the CompiledStep calling convention), after the
    measurement guard: filters -> outer loop -> thrust increment -> flatness -> attitude ->
    torque increment -> Eq. (43) -> motor lead."""
    cs, fs, p = s.cascade, s.indi, k.indi
    code = guard_nb(t, meas, k.guard, cs.guard, cs.rpm_pred, out.scalars)
    if code != KERNEL_OK:
        return code
    m = cs.guard.meas
    R = m.R_WB
    # the rotor speeds' wrench (motor model), its thrust as a world-frame vector
    u0, u1, u2, u3 = (cs.rpm_pred[0] ** 2, cs.rpm_pred[1] ** 2, cs.rpm_pred[2] ** 2, cs.rpm_pred[3] ** 2)
    Dm = p.D
    thrust = Dm[3, 0] * u0 + Dm[3, 1] * u1 + Dm[3, 2] * u2 + Dm[3, 3] * u3
    if fs.flags[0] == 0.0:                      # start the filters at rest on the first values
        for i in range(3):
            fs.filt[i, 0] = m.w_B[i]
            fs.filt[3 + i, 0] = Dm[i, 0] * u0 + Dm[i, 1] * u1 + Dm[i, 2] * u2 + Dm[i, 3] * u3
            fs.filt[6 + i, 0] = thrust * R[i, 2]
            fs.filt[9 + i, 0] = m.a_W[i]
        for r in range(N_FILTERED):
            fs.filt[r, 1] = 0.0
            fs.filt[r, 2] = fs.filt[r, 0]
        fs.flags[0] = 1.0
    for i in range(3):
        filter_update_nb(fs.filt, i, m.w_B[i], p.Ad, p.Bd)
        filter_update_nb(fs.filt, 3 + i, Dm[i, 0] * u0 + Dm[i, 1] * u1 + Dm[i, 2] * u2 + Dm[i, 3] * u3, p.Ad, p.Bd)
        filter_update_nb(fs.filt, 6 + i, thrust * R[i, 2], p.Ad, p.Bd)
        filter_update_nb(fs.filt, 9 + i, m.a_W[i], p.Ad, p.Bd)
    F = fs.filt
    r0 = np.int64(0)   # int64 rows: one compiled form of each (not one per literal)
    a_f = (filtered_mean_nb(F, r0 + 9), filtered_mean_nb(F, r0 + 10), filtered_mean_nb(F, r0 + 11))
    f_f = (filtered_mean_nb(F, r0 + 6), filtered_mean_nb(F, r0 + 7), filtered_mean_nb(F, r0 + 8))
    tau_f = (filtered_mean_nb(F, r0 + 3), filtered_mean_nb(F, r0 + 4), filtered_mean_nb(F, r0 + 5))
    dt = k.lead.dt
    alpha_f = (filtered_rate_nb(F, r0, dt), filtered_rate_nb(F, r0 + 1, dt), filtered_rate_nb(F, r0 + 2, dt))
    D = ref.D
    a_c = outer_accel_nb(m.p_W, m.v_W, a_f, D, p)
    f = k.flat
    c = thrust_increment_nb(a_c, a_f, f_f, f.mass)
    a_thr = clamp_nb((c[0], c[1], c[2] - f.g), k.pos, k.continuous_branch, f.g)
    j_ref = (D[3, 0], D[3, 1], D[3, 2])
    s_ref = (D[4, 0], D[4, 1], D[4, 2])
    T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = flat_core(
        a_thr, j_ref, s_ref, ref.Y[0], ref.Y[1], ref.Y[2], f.mass, f.g, vec3(cs.y_prev),
        k.continuous_branch and cs.flags[HAVE_PREV] != 0.0, f.eps_axis, f.eps_cos, f.c_min, True)
    write_cols(out.R_WB_des, x_b, y_b, z_b)
    write3(out.w_B_des, w_d)
    write3(out.dw_B_des, dw_d)
    write3(cs.y_prev, y_b)
    cs.flags[HAVE_PREV] = 1.0
    for i in range(3):
        out.p_W_des[i], out.v_W_des[i], out.a_W_des[i] = D[0, i], D[1, i], a_c[i]
    alpha_c = attitude_accel_nb(R, vec3(m.w_B), x_b, y_b, z_b, w_d, dw_d, p)
    tq = torque_increment_nb(tau_f, alpha_f, alpha_c, p.J)
    return finish_nb(tq, T, k.alloc, k.lead, cs.rpm_pred, cs.rpm_rate, out)
