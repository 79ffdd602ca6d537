"""``robust``: the paper's cascade made offset-free, filtered and vehicle-aware (ours, beyond the paper).

The cascade of Fig. 2 stays: the LMPC of Sec. 3.1 at 20 Hz plans snap with Sec. 3.1's
constraints, flatness (Sec. 3.3) turns the plan into a desired attitude, rates and angular
acceleration, Eq. (27) with K_R (Sec. 3.2) gives the torque, Eq. (43) the motor speeds, within
the speeds reachable by the next step, and the motor lead compensates the motor lag. What
``robust`` adds (docs/design/robust.md "The robust controller" gives each choice and its measurement):

* **State estimation** (:mod:`.estimation`): Kalman filters of the translational and rotational
  kinematics with Table 6's noise; the MPC, flatness and Eq. (27) see the estimates, not the raw
  measurements.
* **Offset-free tracking**: the filters estimate the unmodelled acceleration d (m/s^2, world)
  and angular acceleration alpha_d (rad/s^2, body) as integrating states from the measured
  kinematics. d shifts the MPC's thrust bounds (the planned kinematic acceleration is
  a = c - g z_w + d) and the thrust of Eq. (35), T z_b = m (a + g z_w - d); J alpha_d is
  subtracted from Eq. (27)'s torque. In steady state the estimate equals the true offset, so
  the realised acceleration equals the planned one: no offset from a constant force, a mass or
  a thrust-coefficient error.
* **Reference feed-forward in the MPC** (``MPCSettings(cost="reference")``): the cost penalises
  the deviation of the predicted state from the reference's own state and of the snap from the
  reference's, not the snap increments, so a feasible reference is tracked with no floor.
* **Reference shaping** (:class:`~.mpc.shaping.ReferenceShaper`): a second MPC with the same
  constraints and a bandwidth the feedback could not have flies the reference on its own model
  and hands the tracking MPC the closest trajectory the vehicle can fly; a feasible reference
  passes unchanged.
* **Vehicle-aware settings** (:func:`robust_settings`): the MPC's weights come from a position
  bandwidth relative to the vehicle's inner loops, the constraints from its thrust-to-weight
  ratio, motor bandwidth and angular-acceleration authority.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numba import njit

from .._nbvec import NB, NB_LOOP, dot, pymax, pymin, vec3, write3, write_cols
from ..so3 import exp_so3, exp_so3_tuple
from ..interfaces import (KERNEL_OK, MPC_FAILURES, PLAN_NONFINITE_BASE, SOLVE_MS, SOLVER_OK, CompiledStep,
                          Measurement)
from ..vehicle import G
from .allocation import AllocatorArrays, roll_pitch_thrust_nb
from .attitude import AttitudeGains, AttitudeLaw, LawParams, eq27_core
from .controllers import HAVE_PREV, LeadParams, MPCController, finish_nb
from .estimation import EstimatorParams, EstimatorSettings, StateEstimator, estimator_update_nb
from .flatness import FlatParams, FlatState, flat_core
from .guard import GuardParams, GuardSettings, GuardState, guard_nb
from .mpc.plan import plan_core
from .mpc import MPCSettings
from .mpc.compiled_solve import SOLVE_OK, MPCConstants, MPCSolveState, solve_mpc_full_nb
from .mpc.shaping import (ReferenceShaper, ShaperConstants, ShaperState, adopt_compiled_shaper, reset_shaper_nb,
                          shape_nb, shaper_compiled)

__all__ = ["RobustSettings", "RobustController", "robust_mpc_settings", "shaping_mpc_settings", "robust_attitude_gains",
           "robust_step", "robust_plan", "RobustPlanConstants", "RobustPlanState"]


THRUST_MODES = ("flatness", "projected", "vertical", "weighted")
"""The thrust choices of :attr:`RobustSettings.thrust`, by their code in the kernel."""

VERTICAL_MIN_COS = 0.2
"""Below this (z_b)_z (tilt beyond 78 degrees) the "vertical" thrust falls back to "projected"."""


@dataclass(frozen=True)
class RobustSettings:
    """What ``robust`` is built from; every constraint and gain follows from these and the vehicle
    (:func:`attitude_bandwidth`, :func:`position_bandwidth`, :func:`robust_mpc_settings`).

    Attributes
    ----------
    attitude_bandwidth : float or None
        omega_a (rad/s) of Eq. (27): K_R = omega_a^2, K1 = 2 zeta omega_a. None: from the motors
        and the attitude step (:func:`attitude_bandwidth`).
    attitude_damping : float
        zeta of Eq. (27)'s rate gain.
    bandwidth : float or None
        Position-loop bandwidth omega_p (rad/s) of the MPC's weights; None: from omega_a and
        the MPC's step (:func:`position_bandwidth`).
    shape : tuple of float
        (k_v, k_a, k_j): the velocity, acceleration and jerk weights are k_v g1 / omega_p^2,
        k_a g1 / omega_p^4, k_j g1 / omega_p^6 and the snap weight g1 / omega_p^8, so the
        LQR loop's characteristic polynomial D satisfies D(s) D(-s) = s^8 - k_j omega^2 s^6
        + k_a omega^4 s^4 - k_v omega^6 s^2 + omega^8: (4, 6, 4) puts the four poles at
        -omega_p (critically damped), (0, 0, 0) (default) gives the Butterworth pattern.
    horizon : int
        N, the MPC's steps (Table 2: 50). The terminal weight is the stage cost's infinite-horizon
        cost-to-go (the Riccati solution), so the unconstrained plan does not depend on N; the
        horizon only has to see the constraints coming. 25 (1.25 s): Tables 3-7 within 1 % of
        N = 50 (Table 5's 4-8 s without the reference shaping 2.1e-3 against 1.8e-3 on x), a
        quarter of the work.
    g1 : float
        Position weight, 1/m^2 (Table 2's G1); the other weights scale with it.
    g2_share : float
        G2 (on the snap increments' deviation from the reference's) as a share of Table 2's.
    thrust_fraction : float
        Largest share of thrust_max the plan may use (the thrust ball's radius); less where the
        vehicle's thrust-to-weight ratio leaves less than ``headroom`` (:func:`planned_thrust_fraction`).
    headroom : float
        Thrust kept above the plan's largest, as a share of the hover thrust (the weight): the
        motors' margin for the attitude.
    thrust_rate_share : float
        Share of the motors' largest thrust rate the plan may use (``MPCSettings.thrust_rate_share``).
    rotation_share : float
        Share of the rotors' largest roll/pitch angular acceleration the plan may use to turn
        the thrust (``MPCSettings.rotation_share``, Eq. 19's thrust-aligned box).
    thrust : str
        The collective thrust for the planned thrust acceleration c (:func:`thrust_for`):
        "flatness" (Eq. 35, T = m |c|), "projected" (m c . z_b, the body z axis the vehicle
        will have at the end of the step), "vertical" (m c_z / (z_b)_z: the vertical
        acceleration as planned whatever the tilt error; "projected" where the body z axis is
        within 12 degrees of horizontal or in inverted flight) or "weighted" (default: the
        least-squares thrust with the vertical force error weighted ``vertical_weight`` times
        the horizontal while the body z axis is within 5 degrees of the planned thrust, the
        projection beyond 10 degrees).
    vertical_weight : float
        The weight of the "weighted" thrust.
    yaw_share : float
        Share of the heading error (the rotation about the desired thrust axis) that Eq. (27)
        feeds back; the tilt error (the rotation taking the body z axis to the desired one)
        always has the full gain (:func:`tilt_yaw_error`). 1: log(R_e) as printed, up to the
        splitting.
    K2, h_max, sign_boundary, w_reg : float
        Eq. (27)'s other gains (:class:`~quadmpc.control.attitude.AttitudeGains`).
    shaping : bool
        Whether the reference is shaped to the vehicle's limits before the MPC tracks it
        (:class:`~.mpc.shaping.ReferenceShaper`).
    shaping_bandwidth : float or None
        The shaping MPC's position bandwidth (rad/s); None: the MPC's rate 1 / Ts. It has no
        feedback, so the inner loops do not limit it.
    shaping_g2_share : float
        The shaping MPC's G2 as a share of Table 2's.
    catchup_bandwidth : float or None
        The position bandwidth (rad/s) of the shaper's catch-up MPC, which starts from the
        vehicle when the first plan finds it far from a reference it could fly
        (:class:`~.mpc.shaping.ReferenceShaper`); None: the shaper always starts on the reference.
    catchup_far_share : float
        "Far": the vehicle's velocity differs from the reference's by more than this many plan
        steps of the thrust ball's acceleration.
    estimator : EstimatorSettings
    """

    attitude_bandwidth: float | None = None
    attitude_damping: float = 1.0
    bandwidth: float | None = None
    shape: tuple = (0.0, 0.0, 0.0)
    horizon: int = 25
    g1: float = 20.0
    g2_share: float = 1e-3
    thrust_fraction: float = 0.9
    headroom: float = 0.4
    thrust_rate_share: float = 0.8
    rotation_share: float = 0.25
    thrust: str = "weighted"
    vertical_weight: float = 100.0
    yaw_share: float = 1.0
    K2: float = 10.0
    h_max: float = 1.0
    sign_boundary: float = 0.1
    w_reg: float = 0.5
    shaping: bool = True
    shaping_bandwidth: float | None = None
    shaping_g2_share: float = 1e-6
    catchup_bandwidth: float | None = 5.0
    catchup_far_share: float = 2.0
    estimator: EstimatorSettings = EstimatorSettings()

    def __post_init__(self):
        if self.thrust not in THRUST_MODES:
            raise ValueError(f"robust thrust: expected one of {', '.join(THRUST_MODES)}, got {self.thrust!r}")
        for name in ("yaw_share", "thrust_rate_share", "thrust_fraction", "rotation_share"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 1.0):
                raise ValueError(f"robust {name}: must be a number in [0, 1], got {v!r}")
        names = ["g1", "g2_share", "attitude_damping", "vertical_weight", "sign_boundary", "w_reg", "headroom",
                 "shaping_g2_share", "catchup_far_share"]
        names += [n for n in ("attitude_bandwidth", "bandwidth", "shaping_bandwidth", "catchup_bandwidth")
                  if getattr(self, n) is not None]
        for name in names:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"robust {name}: must be a positive number, got {v!r}")
        for name in ("K2", "h_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"robust {name}: must be a number >= 0, got {v!r}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) or self.horizon < 2:
            raise ValueError(f"robust horizon: expected an integer >= 2, got {self.horizon!r}")
        try:
            shape = tuple(float(x) for x in self.shape)
        except (TypeError, ValueError):
            raise ValueError(f"robust shape: expected three numbers >= 0, got {self.shape!r}") from None
        if len(shape) != 3 or not all(math.isfinite(x) and x >= 0 for x in shape):
            raise ValueError(f"robust shape: expected three numbers >= 0, got {self.shape!r}")
        object.__setattr__(self, "shape", shape)


ATTITUDE_JERK_SHARE = 1.0
"""omega_a^3 = ATTITUDE_JERK_SHARE x the angular jerk the motors give from hover (:func:`attitude_bandwidth`)."""

ATTITUDE_STEP_SHARE = 0.3
"""omega_a dt <= 0.3: the attitude loop stays well below the attitude step's Nyquist rate."""

POSITION_SHARE = 0.35
"""omega_p = 0.35 min(omega_a, 1 / Ts) (:func:`position_bandwidth`)."""


def angular_jerk_authority(vehicle, dt):
    """The roll/pitch angular jerk (rad/s^3) the motors give from hover within one step ``dt``.

    From hover speed omega_h, one held command moves a motor by at most
    (omega_max - omega_h)(1 - e^{-k_m dt}) up and (omega_h - omega_min)(1 - e^{-k_m dt}) down
    (the motor lead's reachable speeds); the smaller of the two, on every motor with the sign
    of its torque row, changes the roll or pitch torque by sum_i |D_i| 2 omega_h d_omega
    (Eq. 3 linearised at hover). Divided by the inertia and dt: the rate at which the rotors can
    change the angular acceleration. It combines what limits an attitude loop: the motors'
    bandwidth k_m, the thrust-to-weight ratio (headroom above hover), the arm and the inertia.
    """
    v = vehicle
    wh = v.hover_rpm
    share = 1.0 - math.exp(-v.k_m * dt)
    dw = max(min(v.omega_max - wh, wh - v.omega_min), 0.0) * share   # 0 if the vehicle cannot hover
    dtau = np.abs(v.mixer[:2]) @ np.full(4, 2.0 * wh * dw)
    return float(np.min(dtau / np.diag(v.inertia)[:2]) / dt)


def attitude_bandwidth(vehicle, dt, settings=RobustSettings()):
    """omega_a (rad/s) of Eq. (27) for ``vehicle`` at the attitude step ``dt`` (s).

    A loop of bandwidth omega_a answers an error of 1 rad with an angular acceleration that it
    changes at about omega_a^3 rad/s^3; beyond what the motors can give
    (:func:`angular_jerk_authority`) the allocation saturates and the loop, which has then
    lost its gain, overshoots: omega_a^3 = ATTITUDE_JERK_SHARE x that authority, at most
    ATTITUDE_STEP_SHARE / dt. Measured (docs/design/robust.md "Vehicle-aware bandwidths; refusing a box that cannot hold the vehicle up"): Table 1's vehicle
    20.5 rad/s (it diverged at 30), RotorPy's Crazyflie 18.6 (ours diverged at 20 on Eq. 45's
    start), a Table 1 body with thrust-to-weight 1.95 15.4, a 1.5 kg X frame 17.9 (diverged
    at 47), RotorPy's Hummingbird 30 (capped).
    """
    if settings.attitude_bandwidth is not None:
        return float(settings.attitude_bandwidth)
    w = (ATTITUDE_JERK_SHARE * angular_jerk_authority(vehicle, dt)) ** (1.0 / 3.0)
    return float(max(min(w, ATTITUDE_STEP_SHARE / dt), 1e-3))


def position_bandwidth(vehicle, dt, Ts=0.05, settings=RobustSettings()):
    """omega_p (rad/s) of the MPC's weights: POSITION_SHARE of the slower of the attitude loop
    (:func:`attitude_bandwidth`) and the MPC's rate 1 / Ts."""
    if settings.bandwidth is not None:
        return float(settings.bandwidth)
    return float(POSITION_SHARE * min(attitude_bandwidth(vehicle, dt, settings), 1.0 / Ts))


ALLOCATION_Q = (5.0, 5.0, 0.05, 100.0)
"""Eq. (43)'s weights on (tau_x, tau_y, tau_z, T) for ``robust``: when the motors cannot give the
whole wrench, the thrust goes first, then roll and pitch, the yaw torque last (the paper's
(5, 5, 5, 10) gave up roll and pitch for yaw in the lemniscate's start, docs/design/robust.md "Vehicle-aware bandwidths; refusing a box that cannot
hold the vehicle up")."""

OWN_CONSTRAINTS = ("box", "snap_box", "rate_limit", "rotation_share")
"""MPCSettings fields ``robust`` sets itself: a scenario's overrides of them (tuned for the paper's
MPC, e.g. the acrobatic loop's adaptive box and jerk box) are not taken."""


def planned_thrust_fraction(vehicle, settings=RobustSettings()):
    """The thrust ball's radius as a share of thrust_max: ``thrust_fraction``, or less, so that
    the plan's largest thrust stays ``headroom`` x the weight below thrust_max:
    min(thrust_fraction, 1 - headroom / (thrust-to-weight)). Table 1's vehicle (6.6) keeps 0.9,
    RotorPy's Crazyflie (1.95) 0.80: at 0.9 its plan took the motors to 95 % of their speed in
    Eq. (45)'s start, the attitude lost its torque and it tumbled (docs/design/robust.md "Thrust ball and the
staged Eq. (19) box")."""
    tw = vehicle.thrust_max / (vehicle.mass * G)
    return float(min(settings.thrust_fraction, 1.0 - settings.headroom / tw))


def robust_mpc_settings(vehicle, settings=RobustSettings(), overrides=None, dt=5e-3):
    """The :class:`MPCSettings` of ``robust`` for ``vehicle`` at the attitude step ``dt`` (s):
    the reference feed-forward cost with the weights of :func:`position_bandwidth` and ``shape``,
    the thrust ball with the motors' thrust rate, and Eq. (19) per stage. ``overrides`` (a
    scenario's, e.g. ``inverted``, ``thrust_fraction``) go on top, except :data:`OWN_CONSTRAINTS`."""
    taken = {k: v for k, v in dict(overrides or {}).items() if k not in OWN_CONSTRAINTS}
    Ts = float(taken.get("Ts", MPCSettings.Ts))
    w, g1 = position_bandwidth(vehicle, dt, Ts, settings), settings.g1
    kv, ka, kj = settings.shape
    base = MPCSettings(N=settings.horizon, cost="reference", terminal="lqr", g1=g1, w_vel=kv * g1 / w ** 2, w_acc=ka * g1 / w ** 4,
                       w_jerk=kj * g1 / w ** 6, w_snap=g1 / w ** 8, g2_first=0.01 * settings.g2_share,
                       g2=0.005 * settings.g2_share, thrust_fraction=max(planned_thrust_fraction(vehicle, settings), 1e-3),
                       box="ball",
                       snap_box="staged", rotation_share=settings.rotation_share, thrust_rate_share=settings.thrust_rate_share)
    return replace(base, **taken)


def shaping_mpc_settings(vehicle, settings=RobustSettings(), overrides=None, dt=5e-3):
    """The :class:`MPCSettings` of ``robust``'s reference shaper: :func:`robust_mpc_settings`
    with the position bandwidth ``shaping_bandwidth`` (default the MPC's rate 1 / Ts) and G2
    times ``shaping_g2_share``: the same constraints, cost and horizon."""
    Ts = float(dict(overrides or {}).get("Ts", MPCSettings.Ts))
    w = settings.shaping_bandwidth if settings.shaping_bandwidth is not None else 1.0 / Ts
    return robust_mpc_settings(vehicle, replace(settings, bandwidth=float(w), g2_share=settings.shaping_g2_share),
                               overrides, dt)


def robust_attitude_gains(vehicle, dt, settings=RobustSettings()):
    """Eq. (27)'s gains for ``vehicle`` at the attitude step ``dt`` (s): K_R = omega_a^2,
    K1 = 2 zeta omega_a with omega_a of :func:`attitude_bandwidth`."""
    wa = attitude_bandwidth(vehicle, dt, settings)
    return AttitudeGains(K1=2.0 * settings.attitude_damping * wa, K2=settings.K2, K_R=wa * wa, h_max=settings.h_max,
                         sign_boundary=settings.sign_boundary, w_reg=settings.w_reg)


def tilt_yaw_error(R, R_des, yaw_share):
    """The attitude error of Eq. (27) split into tilt and heading (body frame), rad.

    R_e = R^T R^d (Eq. 24) = R_tilt R_yaw: R_tilt turns the body z axis onto the desired one,
    e = R_e e3, about e3 x e by atan2(|e3 x e|, e_z); R_yaw = R_tilt^T R_e is a rotation about
    e3 by psi_e. Returns (xi, theta): xi = log(R_tilt) + yaw_share psi_e e3, which replaces
    log(R_e) in Eq. (27), and its norm, which replaces theta_e. For small errors and
    yaw_share = 1, xi = log(R_e) to second order.
    """
    Re = R.T @ R_des
    e = Re[:, 2]
    sn, c = math.hypot(e[0], e[1]), e[2]
    alpha = math.atan2(sn, c)
    axis = np.array([-e[1], e[0], 0.0]) / sn if sn > 1e-12 else np.array([1.0 if c < 0.0 else 0.0, 0.0, 0.0])
    tilt = alpha * axis
    Ry = exp_so3(tilt).T @ Re
    psi = math.atan2(Ry[1, 0], Ry[0, 0])
    xi = tilt + yaw_share * psi * np.array([0.0, 0.0, 1.0])
    return xi, float(np.linalg.norm(xi))


class DisturbanceLaw(AttitudeLaw):
    """Eq. (27) with the attitude error of :func:`tilt_yaw_error` and w^d, dw^d taken into the
    body frame (R_e w^d, R_e dw^d, as the geometric controllers of Lee et al. do; Eq. 26 as
    printed subtracts body rates from desired-frame rates), minus the estimated disturbance
    torque J alpha_d (``alpha_d`` set per step)."""

    def __init__(self, J, gains, yaw_share=1.0):
        super().__init__(J, gains)
        self.yaw_share = float(yaw_share)
        self.alpha_d = np.zeros(3)

    def torque(self, R, w, R_des, w_des, dw_des):
        g = self.gains
        xi, theta_e = tilt_yaw_error(R, R_des, self.yaw_share)
        Re = R.T @ R_des                                    # w^d and dw^d in the body frame
        w_des, dw_des = Re @ w_des, Re @ dw_des
        w_e = w_des - w                                     # Eq. (26)
        Jw = self.J @ w
        zeta_J = -np.cross(w, Jw)                           # J zeta, Eq. (23)
        robust = (theta_e * np.linalg.norm(w_des) + g.K2 * theta_e * theta_e) / (w_e @ w_e + g.w_reg ** 2)
        dw_cmd = (dw_des + g.h_max * np.tanh(w_e / g.sign_boundary) + g.K1 * w_e
                  + robust * w_e + g.K_R * xi)              # Eq. (27), xi for log(R_e)
        return self.J @ dw_cmd - zeta_J - self.J @ self.alpha_d


class _Window(NamedTuple):
    reference: object
    t0: float
    D: np.ndarray


class RobustController(MPCController):
    """The ``robust`` controller (module docstring) for the nominal ``vehicle``.

    Its measurement guard (:mod:`.guard`) checks every channel first; a channel the guard
    rejects does not update the filters (they predict through it) instead of entering as the
    guard's prediction. The torque estimate takes a weak motor's missing torque, so a weak
    motor is not a reason to stop; a motor that is off is.

    Parameters
    ----------
    vehicle : Vehicle
    mpc_overrides : dict, optional
        :class:`MPCSettings` fields a scenario sets (``inverted`` ...), on top of
        :func:`robust_mpc_settings`.
    settings : RobustSettings
    estimator : EstimatorSettings, optional
        Replaces ``settings.estimator`` (the noise model of the measurements the caller gives).
    name, dt_attitude, compiled, **kw
        As :class:`~quadmpc.control.controllers.MPCController`.
    """

    def __init__(self, vehicle, mpc_overrides=None, settings=RobustSettings(), name="robust", dt_attitude=5e-3,
                 estimator=None, **kw):
        if estimator is not None:   # a sensor model of the caller's (RotorPy: its exact state)
            settings = replace(settings, estimator=estimator)
        self.robust_settings = settings
        fraction = dict(mpc_overrides or {}).get("thrust_fraction", planned_thrust_fraction(vehicle, settings))
        top = fraction * vehicle.thrust_max / vehicle.mass
        if top < G:   # the plan's thrust ball cannot carry the weight
            raise ValueError(f"thrust_fraction and headroom: robust's thrust_fraction {settings.thrust_fraction:g} and "
                             f"headroom {settings.headroom:g} leave {vehicle.name} (thrust-to-weight "
                             f"{vehicle.thrust_max / (vehicle.mass * G):.3g}) a thrust ball of {top:.3g} m/s^2, below g: "
                             f"it could not be held up")
        mpc_settings = robust_mpc_settings(vehicle, settings, mpc_overrides, dt_attitude)
        law = DisturbanceLaw(vehicle.inertia, robust_attitude_gains(vehicle, dt_attitude, settings), settings.yaw_share)
        kw.setdefault("reachable_allocation", True)
        kw.setdefault("Q", ALLOCATION_Q)
        kw.pop("lead", None)
        super().__init__(vehicle, mpc_settings, attitude_law=law, name=name, dt_attitude=dt_attitude, **kw)
        # the feed-forward's lead (robust_desired_nb); the loops' reference lead stays 0: the yaw
        # one step ahead is the reference's at t continued by its rate and acceleration
        self.feedforward_lead = float(dt_attitude)
        self.estimator = StateEstimator(vehicle, dt_attitude, settings.estimator)
        catchup = (None if settings.catchup_bandwidth is None else
                   shaping_mpc_settings(vehicle, replace(settings, shaping_bandwidth=settings.catchup_bandwidth),
                                        mpc_overrides, dt_attitude))
        self.shaper = (ReferenceShaper(vehicle, shaping_mpc_settings(vehicle, settings, mpc_overrides, dt_attitude),
                                       catchup, settings.catchup_far_share)
                       if settings.shaping else None)
        self._window = None

    def reset(self):
        super().reset()
        self.estimator.reset()
        self.attitude.alpha_d = np.zeros(3)
        self._window = None
        if self.shaper is not None:
            self.shaper.reset()

    guard_settings = GuardSettings(uses=(True, True, False, True, True))
    """The guard's defaults, except that a lost acceleration is never a reason to stop: the
    filters fly on position and velocity alone, as in RotorPy (measured on Eq. (45) with
    Table 6's errors and the force, ``aggressive-disturbed``, the acceleration off from 8 s:
    12-20 s MSE [1.6e-4, 2.3e-4, 1.9e-4] m^2 against [1.4e-5, 8.7e-6, 9.0e-6] with it)."""

    # the estimator, both paths --------------------------------------------------------
    def _estimate(self, t, meas):
        """Update the filters with ``meas`` at ``t`` (skipped if already done at ``t``), after
        the guard: the channels it rejects are not used."""
        guarded = self.guard(t, meas, self.motors.rpm)
        valid = np.asarray(meas.valid, dtype=float) * np.isnan(self.guard.state.since)
        meas = Measurement(guarded.t, guarded.p_W, guarded.v_W, guarded.a_W, guarded.R_WB, guarded.w_B, valid > 0.0)
        if self.compiled:
            estimator_update_nb(float(t), meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B,
                                np.asarray(meas.valid, dtype=float), self.motors.rpm, self.estimator.params,
                                self.estimator.state)
        else:
            self.estimator.update(t, meas, self.motors.rpm)
        return self.estimator.state

    # the position level ----------------------------------------------------------------
    def _reference_window(self, t, reference):
        """The reference's position ... snap at t + k Ts, k = 0 ... N, (5, N+1, 3): shifted from
        the previous plan's window when ``t`` is one Ts later (one new sample), else sampled anew."""
        st = self.mpc.settings
        N, Ts = st.N, st.Ts
        w = self._window
        if w is not None and w.reference is reference and abs(t - (w.t0 + Ts)) <= 1e-9 * max(1.0, abs(t)):
            D = np.empty_like(w.D)
            D[:, :N] = w.D[:, 1:]
            D[:, N] = _derivatives(reference, [t + N * Ts])[:, 0]
        else:
            D = _derivatives(reference, t + Ts * np.arange(N + 1))
        self._window = _Window(reference, float(t), D)
        return D

    def plan(self, t, meas, reference):
        """The MPC from the filters' estimate at ``t``: the last update's estimate carried to
        ``t`` (:meth:`StateEstimator.predict`; the measurement of ``t`` enters at the attitude
        step that follows, as every other one), or, before the first update, the filters
        initialised with ``meas``."""
        est = self.estimator.state
        if est.initialised[0] == 0.0:
            self._estimate(t, meas)
        p, v = self.estimator.predict(t)
        if self.plan_ is None:   # the first plan starts from the estimated acceleration, no jerk
            a0, j0 = est.u_prev + est.d, np.zeros(3)
        else:
            a0, j0 = self._initial_accel_jerk(t, meas)
        D = self._reference_window(t, reference)
        if self.shaper is not None:   # the reference within the vehicle's limits
            D = self.shaper.shape(t, D, est.b, 1.0 + est.eta[0], np.column_stack([p, v]))
        # the MPC's thrust bounds with the estimated thrust scale, the external part of d as the
        # offset (the estimator's "Thrust scale"); flatness keeps d, which is current
        self.plan_ = self.mpc.solve(t, p, v, a0, j0, D[0, 1:], self.motors.rpm, self.motors.rate,
                                    accel_offset=est.b.copy(), ref_derivatives=D, thrust_scale=1.0 + est.eta[0])
        self._store_plan(self.plan_)

    # the attitude level (the readable path) --------------------------------------------
    def _update_python(self, t, meas, reference):
        est = self._estimate(t, meas)
        self.attitude.alpha_d = est.alpha_d.copy()
        filtered = type(meas)(meas.t, est.p.copy(), est.v.copy(), est.u_prev + est.d, est.R.copy(), est.w.copy(),
                              meas.valid)
        d = est.d.copy()
        p, v, a, j, sn = self.plan_.evaluate(t)
        ref = reference.sample(t)
        flat = self._flat(a - d, j, sn, ref.yaw, ref.yaw_rate, ref.yaw_acc)     # R^d, w^d at t
        y_prev = self.state.y_prev.copy()
        # the feed-forward (thrust, angular acceleration) one attitude step ahead: the motor lead
        # reaches the allocated speeds at the end of the step (docs/design/robust.md "The robust controller")
        h = self.feedforward_lead
        _, _, a_e, j_e, s_e = self.plan_.evaluate(t + h)
        ahead = self._flat(a_e - d, j_e, s_e, ref.yaw + h * (ref.yaw_rate + 0.5 * h * ref.yaw_acc),
                           ref.yaw_rate + h * ref.yaw_acc, ref.yaw_acc)
        self.state.y_prev[:] = y_prev
        c = a_e - d + np.array([0.0, 0.0, G])
        rs = self.robust_settings
        T = max(thrust_for(c, est.R, est.w, self.dt, self.vehicle.mass, rs.thrust, self.continuous_branch,
                           rs.vertical_weight), 0.0) if np.linalg.norm(c) > 1e-3 else ahead.thrust
        target = FlatState(T, ahead.thrust_rate, ahead.thrust_acc, flat.R, flat.w, ahead.dw, flat.euler)
        return self._finish(filtered, target, flat, p_W_des=p, v_W_des=v, a_W_des=a,
                            solver_ok=self.plan_.status == "solved", solve_ms=1e3 * self.plan_.solve_time,
                            mpc_failures=self.mpc.n_failures)

    def _allocated_thrust(self, torque, thrust):
        """Roll and pitch before the thrust: the thrust nearest the attitude law's at which the
        rotors give the roll and pitch torques (:func:`~.allocation.roll_pitch_thrust_nb`)."""
        return roll_pitch_thrust_nb(float(torque[0]), float(torque[1]), float(thrust), self.allocator.arrays,
                                    self.vehicle.mass * G)

    # the compiled step -----------------------------------------------------------------
    def compiled_step(self):
        if self._step is None:
            st = self.mpc.settings
            base = self._constants()
            consts = RobustConstants(base.flat, base.law, base.alloc, base.lead, float(self.feedforward_lead),
                                     base.continuous_branch, base.guard, self.estimator.params,
                                     THRUST_MODES.index(self.robust_settings.thrust),
                                     float(self.robust_settings.vertical_weight),
                                     float(self.robust_settings.yaw_share))
            state = RobustState(*self.state, *self.estimator.state)
            parts = self._compiled_plan(state)
            fields = {} if parts is None else dict(plan_kernel=robust_plan, plan_consts=parts[0], plan_state=parts[1],
                                                   after=self._after_compiled_plans,
                                                   derivative_preview=st.Ts * np.arange(st.N + 1),
                                                   derivative_shift=float(st.Ts))
            self._step = CompiledStep(robust_step, consts, state, self.plan, self.plan_period, self.dt,
                                      float(self.lead_time), st.Ts * np.arange(1, st.N + 1), **fields)
        return self._step

    def _compiled_plan(self, state=None):
        """(RobustPlanConstants, RobustPlanState) of :func:`robust_plan`, or None with
        ``compiled_plan=False``, the Python step, or MPC settings the compiled solve does not cover."""
        if not self.compiled_plan or not self.compiled:
            return None
        if type(self).plan is not RobustController.plan:
            return None
        solver = self.mpc.compiled_solver()
        shaper = None if self.shaper is None else shaper_compiled(self.shaper)
        if solver is None or (self.shaper is not None and shaper is None):
            return None
        if shaper is None:    # no shaping: a shaper's tuples all the same, never called
            dummy = ReferenceShaper(self.vehicle, self.mpc.settings)
            shaper = shaper_compiled(dummy)
        N = self.mpc.settings.N
        k = RobustPlanConstants(self.guard.params, solver[0], self.estimator.params, shaper[0], self.shaper is not None,
                                self.accel_source == "plan")
        s = RobustPlanState(state, solver[1], shaper[1], np.zeros((5, N + 1, 3)), np.full(1, np.nan),
                            np.zeros((5, N + 1, 3)), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                            np.zeros((N, 3)))
        self._plan_parts = (k, s)
        return self._plan_parts

    def _reset_compiled_plan(self):
        super()._reset_compiled_plan()
        k, s = self._plan_parts
        if reset_shaper_nb(k.shaper, s.shaper) < 0:
            raise RuntimeError("DAQP setup failed for the compiled shaper")
        s.window_t0[0] = np.nan

    def _after_compiled_plans(self):
        """After a flight whose plans :func:`robust_plan` made: the MPC, the shaper take over
        their state; ``plan_`` is the last plan. The reference window is sampled anew at the next
        Python plan."""
        super()._after_compiled_plans()
        k, s = self._plan_parts
        if self.shaper is not None:
            adopt_compiled_shaper(self.shaper, s.shaper)
        self._window = None


ALIGNED_COS = (math.cos(math.radians(5.0)), math.cos(math.radians(10.0)))
"""The "weighted" thrust has its full vertical weight while the body z axis is within 5 degrees
of the planned thrust direction, falls linearly (in the cosine) to weight 1 (the projection) at
10 degrees: a vertical priority with a tilt that is wrong would push the wrong way sideways."""


@njit(**NB)
def _aligned_weight(c, z, kv):
    n = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    cs = (c[0] * z[0] + c[1] * z[1] + c[2] * z[2]) / n
    lo, hi = ALIGNED_COS[1], ALIGNED_COS[0]
    share = pymin(1.0, pymax(0.0, (cs - lo) / (hi - lo)))
    return 1.0 + (kv - 1.0) * share


def thrust_for(c, R, w, dt, mass, mode, inverted, kv=1.0):
    """The collective thrust (N) for the thrust acceleration ``c`` (3,) (m/s^2, world) planned
    for the end of the step, with the attitude estimate ``R`` and rates ``w`` (rad/s): "flatness"
    m |c|; "projected" m c . z_b; "vertical" m c_z / (z_b)_z, with z_b = R (e3 + dt w x e3)
    normalised, the body z axis at the end of the step (:attr:`RobustSettings.thrust`)."""
    if mode == "flatness":
        return mass * float(np.linalg.norm(c))
    z = R @ np.array([dt * w[1], -dt * w[0], 1.0])
    z = z / np.linalg.norm(z)
    if mode == "vertical" and not inverted and z[2] >= VERTICAL_MIN_COS:
        return mass * c[2] / z[2]
    if mode == "weighted" and not inverted:
        kv = _aligned_weight(c, z, kv)
        return mass * (kv * c[2] * z[2] + c[0] * z[0] + c[1] * z[1]) / (kv * z[2] * z[2] + z[0] * z[0] + z[1] * z[1])
    return mass * float(c @ z)


def _derivatives(reference, ts):
    """(5, n, 3) position ... snap of ``reference`` at ``ts`` (``sample_many`` where it has one)."""
    ts = np.atleast_1d(np.asarray(ts, dtype=float))
    many = getattr(reference, "sample_many", None)
    if many is not None:
        return np.asarray(many(ts)[0], dtype=float)
    out = np.empty((5, ts.size, 3))
    for i, t in enumerate(ts):
        s = reference.sample(float(t))
        out[0, i], out[1, i], out[2, i], out[3, i], out[4, i] = s.p, s.v, s.a, s.j, s.s
    return out


# ---------------------------------------------------------------------------------------
# Compiled form (numba)
# ---------------------------------------------------------------------------------------
class RobustConstants(NamedTuple):
    flat: FlatParams
    law: LawParams
    alloc: AllocatorArrays
    lead: LeadParams
    lead_time: float
    continuous_branch: bool
    guard: GuardParams
    est: EstimatorParams
    thrust_mode: int
    vertical_weight: float
    yaw_share: float


class RobustState(NamedTuple):
    """:class:`~quadmpc.control.controllers.CascadeState`'s fields, then
    :class:`~quadmpc.control.estimation.EstimatorState`'s."""

    y_prev: np.ndarray
    flags: np.ndarray
    rpm_pred: np.ndarray
    rpm_rate: np.ndarray
    plan_t: np.ndarray
    plan_states: np.ndarray
    plan_snaps: np.ndarray
    info: np.ndarray
    guard: GuardState
    p: np.ndarray
    v: np.ndarray
    d: np.ndarray
    P_t: np.ndarray
    R: np.ndarray
    w: np.ndarray
    alpha_d: np.ndarray
    P_r: np.ndarray
    u_prev: np.ndarray
    tau_prev: np.ndarray
    eta: np.ndarray
    b: np.ndarray
    P_s: np.ndarray
    u_hist: np.ndarray
    u_head: np.ndarray
    t_last: np.ndarray
    initialised: np.ndarray
    work: np.ndarray
    work_v: np.ndarray


@njit(**NB)
def tilt_yaw_error_nb(R, d0, d1, d2, yaw_share):
    """:func:`tilt_yaw_error` with R^d given by its columns (tuples): (xi 3-tuple, theta)."""
    r0 = (R[0, 0], R[1, 0], R[2, 0])
    r1 = (R[0, 1], R[1, 1], R[2, 1])
    r2 = (R[0, 2], R[1, 2], R[2, 2])
    e = (dot(r0, d2), dot(r1, d2), dot(r2, d2))                      # R_e e3
    sn = math.hypot(e[0], e[1])
    alpha = math.atan2(sn, e[2])
    if sn > 1e-12:
        ax = (-e[1] / sn, e[0] / sn, 0.0)
    else:
        ax = (1.0 if e[2] < 0.0 else 0.0, 0.0, 0.0)
    tilt = (alpha * ax[0], alpha * ax[1], alpha * ax[2])
    E = exp_so3_tuple(tilt[0], tilt[1], tilt[2])      # row by row
    # first column of R_e: (r0 . d0, r1 . d0, r2 . d0); R_yaw = E^T R_e
    c0 = (dot(r0, d0), dot(r1, d0), dot(r2, d0))
    y00 = E[0] * c0[0] + E[3] * c0[1] + E[6] * c0[2]
    y10 = E[1] * c0[0] + E[4] * c0[1] + E[7] * c0[2]
    psi = math.atan2(y10, y00)
    xi = (tilt[0], tilt[1], tilt[2] + yaw_share * psi)
    return xi, math.sqrt(dot(xi, xi))


@njit(**NB)
def _transport_nb(R, d0, d1, d2, v):
    """R^T R^d v: a vector of the desired body frame in the body frame."""
    u = (d0[0] * v[0] + d1[0] * v[1] + d2[0] * v[2], d0[1] * v[0] + d1[1] * v[1] + d2[1] * v[2],
         d0[2] * v[0] + d1[2] * v[1] + d2[2] * v[2])
    return (R[0, 0] * u[0] + R[1, 0] * u[1] + R[2, 0] * u[2], R[0, 1] * u[0] + R[1, 1] * u[1] + R[2, 1] * u[2],
            R[0, 2] * u[0] + R[1, 2] * u[1] + R[2, 2] * u[2])


@njit(**NB)
def robust_torque_nb(R, w, d0, d1, d2, w_d, dw_d, law, yaw_share):
    """Eq. (27) with :func:`tilt_yaw_error_nb` for log(R_e): DisturbanceLaw.torque before the
    disturbance torque, as a 3-tuple (N m)."""
    xi, theta = tilt_yaw_error_nb(R, d0, d1, d2, yaw_share)
    w_d = _transport_nb(R, d0, d1, d2, w_d)                           # w^d, dw^d in the body frame
    dw_d = _transport_nb(R, d0, d1, d2, dw_d)
    return eq27_core(theta, xi, w, w_d, dw_d, law)


@njit(**NB)
def thrust_nb(c, R, w, dt, mass, mode, inverted, kv):
    """:func:`thrust_for` with ``mode`` the index of :data:`THRUST_MODES`."""
    if mode == 0:
        return mass * math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    e = (dt * w[1], -dt * w[0], 1.0)
    z = (R[0, 0] * e[0] + R[0, 1] * e[1] + R[0, 2] * e[2], R[1, 0] * e[0] + R[1, 1] * e[1] + R[1, 2] * e[2],
         R[2, 0] * e[0] + R[2, 1] * e[1] + R[2, 2] * e[2])
    n = math.sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2])
    z = (z[0] / n, z[1] / n, z[2] / n)
    if mode == 2 and not inverted and z[2] >= VERTICAL_MIN_COS:
        return mass * c[2] / z[2]
    if mode == 3 and not inverted:
        kv = _aligned_weight(c, z, kv)
        return mass * (kv * c[2] * z[2] + c[0] * z[0] + c[1] * z[1]) / (kv * z[2] * z[2] + z[0] * z[0] + z[1] * z[1])
    return mass * (c[0] * z[0] + c[1] * z[1] + c[2] * z[2])


@njit(**NB)
def robust_desired_nb(t, ref, k, s, off_a, out):
    """The plan through flatness (Sec. 3.3) with the disturbance estimate ``off_a`` subtracted
    from its acceleration: R^d and w^d at ``t`` (logged, and the attitude law's errors), the
    thrust and dw^d at ``t + lead_time`` (the feed-forward, realised by the motor lead at the end
    of the step; the yaw there is the reference's at t continued by its rate and acceleration).
    Returns (T, x_b, y_b, z_b, w^d, dw^d)."""
    p, v, a, j, sn = plan_core(t, s.plan_t[0], s.plan_t[1], s.plan_states, s.plan_snaps)
    f = k.flat
    a_ = (a[0] - off_a[0], a[1] - off_a[1], a[2] - off_a[2])
    T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = flat_core(
        a_, j, sn, ref.Y[0], ref.Y[1], ref.Y[2], f.mass, f.g, vec3(s.y_prev),
        k.continuous_branch and s.flags[HAVE_PREV] != 0.0, f.eps_axis, f.eps_cos, f.c_min, True)
    write_cols(out.R_WB_des, x_b, y_b, z_b)
    write3(out.w_B_des, w_d)
    write3(out.dw_B_des, dw_d)
    write3(out.p_W_des, p)
    write3(out.v_W_des, v)
    write3(out.a_W_des, a)
    h = k.lead_time
    _, _, a, j, sn = plan_core(t + h, s.plan_t[0], s.plan_t[1], s.plan_states, s.plan_snaps)
    a_ = (a[0] - off_a[0], a[1] - off_a[1], a[2] - off_a[2])
    y0, y1, y2 = ref.Y[0], ref.Y[1], ref.Y[2]
    T_l, _, _, _, _, _, _, dw_l, _ = flat_core(
        a_, j, sn, y0 + h * (y1 + 0.5 * h * y2), y1 + h * y2, y2, f.mass, f.g, y_b, k.continuous_branch,
        f.eps_axis, f.eps_cos, f.c_min, True)
    c = (a_[0], a_[1], a_[2] + f.g)
    if math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) > 1e-3:
        T_l = pymax(thrust_nb(c, s.R, s.w, k.est.dt, f.mass, k.thrust_mode, k.continuous_branch, k.vertical_weight),
                    0.0)
    write3(s.y_prev, y_b)
    s.flags[HAVE_PREV] = 1.0
    out.scalars[SOLVER_OK] = s.info[0]
    out.scalars[SOLVE_MS] = s.info[1]
    out.scalars[MPC_FAILURES] = s.info[2]
    return T_l, x_b, y_b, z_b, w_d, dw_l


@njit(**NB_LOOP)
def robust_step(t, meas, ref, k, s, out):
    """One attitude step of ``robust``: the filters, then the plan -> flatness with the
    disturbance estimate -> Eq. (27) on the estimated attitude and rates, minus J alpha_d ->
    Eq. (43) within the reachable speeds -> motor lead; first the measurement guard, whose
    rejected channels do not update the filters."""
    code = guard_nb(t, meas, k.guard, s.guard, s.rpm_pred, out.scalars)
    if code != KERNEL_OK:
        return code
    g = s.guard
    m = g.meas
    for c in range(5):   # the guard's own buffer of this step: the accepted channels
        m.valid[c] = meas.valid[c] if math.isnan(g.since[c]) else 0.0
    estimator_update_nb(t, m.p_W, m.v_W, m.a_W, m.R_WB, m.w_B, m.valid, s.rpm_pred, k.est, s)
    off_a = (s.d[0], s.d[1], s.d[2])
    T, x_b, y_b, z_b, w_d, dw_d = robust_desired_nb(t, ref, k, s, off_a, out)
    tq = robust_torque_nb(s.R, vec3(s.w), x_b, y_b, z_b, w_d, dw_d, k.law, k.yaw_share)
    J = k.est.J
    ad = s.alpha_d
    tq = (tq[0] - (J[0, 0] * ad[0] + J[0, 1] * ad[1] + J[0, 2] * ad[2]),
          tq[1] - (J[1, 0] * ad[0] + J[1, 1] * ad[1] + J[1, 2] * ad[2]),
          tq[2] - (J[2, 0] * ad[0] + J[2, 1] * ad[1] + J[2, 2] * ad[2]))
    T = roll_pitch_thrust_nb(tq[0], tq[1], T, k.alloc, k.flat.mass * k.flat.g)   # roll and pitch before the thrust
    return finish_nb(tq, T, k.alloc, k.lead, s.rpm_pred, s.rpm_rate, out)


class RobustPlanConstants(NamedTuple):
    """Constants of :func:`robust_plan`: the guard's, the tracking MPC's
    (:class:`~.mpc.compiled_solve.MPCConstants`), the filters', the shaper's
    (:class:`~.mpc.shaping.ShaperConstants`), whether the reference is shaped and whether the
    MPC starts from the plan's acceleration (``accel_source="plan"``)."""

    guard: GuardParams
    mpc: MPCConstants
    est: EstimatorParams
    shaper: ShaperConstants
    shaping: bool
    accel_from_plan: bool


class RobustPlanState(NamedTuple):
    """State of :func:`robust_plan`: the attitude step's (:class:`RobustState`, the same arrays),
    the tracking MPC's (:class:`~.mpc.compiled_solve.MPCSolveState`), the shaper's
    (:class:`~.mpc.shaping.ShaperState`), the reference window (5, N+1, 3) of the last plan and
    its time ``window_t0`` (1,) (NaN: none), and scratch: the window ``D``, the predicted ``p``,
    ``v``, x(k)'s ``a0``, ``j0``, the offset ``off`` (3,) each, the positions ``refpos`` (N, 3)."""

    robust: RobustState
    mpc: MPCSolveState
    shaper: ShaperState
    window: np.ndarray
    window_t0: np.ndarray
    D: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a0: np.ndarray
    j0: np.ndarray
    off: np.ndarray
    refpos: np.ndarray


@njit(**NB_LOOP)
def robust_plan(t, meas, buffers, k, s):
    """:meth:`RobustController.plan` compiled (the :attr:`~quadmpc.interfaces.CompiledStep.plan_kernel`
    calling convention), step for step: before the filters' first update, the guard and the
    update with ``meas``; the filters' prediction to ``t``; x(k)'s a and j (the estimated
    acceleration and no jerk at the first plan, else the plan's at ``t``); the reference
    window (5, N+1, 3) shifted from the last plan's when ``t`` is one Ts later (its new sample
    the loop's ``buffers.ref_derivatives[:, N]``), else ``buffers.ref_derivatives`` whole; the
    shaper (:func:`~.mpc.shaping.shape_nb`); :func:`~.mpc.compiled_solve.solve_mpc_full_nb`
    with the estimated offset b and thrust scale 1 + eta; the plan into the state as
    ``_store_plan`` writes it."""
    r = s.robust
    if r.initialised[0] == 0.0:       # _estimate
        code = guard_nb(t, meas, k.guard, r.guard, r.rpm_pred, buffers.scalars)
        if code != KERNEL_OK:
            return code
        g = r.guard
        m = g.meas
        for c in range(5):
            m.valid[c] = meas.valid[c] if math.isnan(g.since[c]) else 0.0
        estimator_update_nb(t, m.p_W, m.v_W, m.a_W, m.R_WB, m.w_B, m.valid, r.rpm_pred, k.est, r)
    h = pymax(t - r.t_last[0], 0.0) if r.initialised[0] != 0.0 else 0.0     # StateEstimator.predict
    for i in range(3):
        acc = r.u_prev[i] + r.d[i]
        s.p[i] = r.p[i] + h * (r.v[i] + 0.5 * h * acc)
        s.v[i] = r.v[i] + h * acc
    ms = s.mpc
    if ms.have_prev[0] == 0.0:       # the first plan: the estimated acceleration, no jerk
        for i in range(3):
            s.a0[i] = r.u_prev[i] + r.d[i]
            s.j0[i] = 0.0
    else:
        _, _, a, j, _ = plan_core(t, r.plan_t[0], r.plan_t[1], r.plan_states, r.plan_snaps)
        for i in range(3):
            s.a0[i] = a[i] if k.accel_from_plan else meas.a_W[i]
            s.j0[i] = j[i]
    D, W, B = s.D, s.window, buffers.ref_derivatives
    N = W.shape[1] - 1
    Ts = k.mpc.Ts
    w0 = s.window_t0[0]
    if not math.isnan(w0) and abs(t - (w0 + Ts)) <= 1e-9 * pymax(1.0, abs(t)):    # _reference_window
        for c in range(5):
            for q in range(N):
                for i in range(3):
                    D[c, q, i] = W[c, q + 1, i]
            for i in range(3):
                D[c, N, i] = B[c, N, i]
    else:
        for c in range(5):
            for q in range(N + 1):
                for i in range(3):
                    D[c, q, i] = B[c, q, i]
    for c in range(5):
        for q in range(N + 1):
            for i in range(3):
                W[c, q, i] = D[c, q, i]
    s.window_t0[0] = t
    scale = 1.0 + r.eta[0]
    for i in range(3):
        s.off[i] = r.b[i]
    Dm = D
    if k.shaping:
        code, shaped = shape_nb(t, D, s.off, scale, s.p, s.v, True, k.shaper, s.shaper)
        if code != SOLVE_OK:
            return PLAN_NONFINITE_BASE + code
        if shaped:
            Dm = s.shaper.out
    for q in range(N):
        for i in range(3):
            s.refpos[q, i] = Dm[0, q + 1, i]
    bad = solve_mpc_full_nb(t, s.p, s.v, s.a0, s.j0, s.refpos, Dm, r.rpm_pred, r.rpm_rate, k.mpc, ms, True, s.off,
                            scale)
    if bad != SOLVE_OK:
        return PLAN_NONFINITE_BASE + bad
    r.plan_t[0], r.plan_t[1] = t, Ts        # _store_plan
    for q in range(N + 1):
        for i in range(3):
            for j in range(4):
                r.plan_states[q, i, j] = ms.states[q, i, j]
    for q in range(N):
        for i in range(3):
            r.plan_snaps[q, i] = ms.snaps[q, i]
    r.info[0] = 1.0 if ms.counts[2] == 0.0 else 0.0
    r.info[1] = 1e3 * ms.solve_time[0]
    r.info[2] = ms.counts[0]
    return KERNEL_OK
