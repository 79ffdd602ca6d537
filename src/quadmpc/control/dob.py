"""Beyond the paper: reject the disturbance instead of riding it out (``proposed-dob``).

The paper's position loop has no integral action and no disturbance estimate, and its
attitude law meets the torque disturbance with a blind sliding-mode term, h_max sgn(w_e)
(Eq. 27). ``proposed-dob`` adds a disturbance observer and uses its estimates:

* **Force (world frame).** Eq. (5) with the disturbance, m a = T R z_b - m g z_w + f,
  solved for f with the measured acceleration and attitude and the thrust of the motor
  speeds the controller's own motor model predicts (no motor-speed sensor), then a
  first-order low-pass filter with time constant ``force_tau`` (0.02 s):
  ``f_hat += (dt / (force_tau + dt)) (m a_meas - T_pred R_meas z_b + m g z_w - f_hat)``.
  The acceleration is measured (Table 6: 0.03 m/s^2), so this is the momentum observer's
  result without differentiating the velocity (0.05 m/s noise).
* **Torque (body frame).** A momentum observer on Eq. (22): with L = J w,
  ``r = K (L - L(0) - integral(tau_pred - w x J w + r) dt)``, so ``r' = K (tau_ext - r)``:
  a first-order estimate of the external torque that needs no angular acceleration
  (the integral by the trapezoid rule over each attitude step).
* **Use.** The force estimate enters the MPC as a known acceleration offset (the bounds on
  the thrust acceleration shift by f_hat / m, :meth:`LinearMPC.solve` ``accel_offset``) and
  the thrust direction of Eq. (35): T z_b = m (a + g z_w) - f_hat, and half its rate (from
  the lag of a second 0.02 s filter) the jerk of Eq. (36), so the thrust re-tilts while the
  force changes. The torque estimate is subtracted from Eq. (27)'s torque
  (:class:`DOBAttitudeLaw`).

The choice and its measured behaviour are in docs/design/disturbance-observer.md "Disturbance observer".
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numba import njit

from .._nbvec import NB, NB_LOOP, cross, mat_vec, vec3
from ..interfaces import KERNEL_OK, CompiledStep
from ..vehicle import G
from .allocation import AllocatorArrays
from .attitude import PROPOSED_GAINS, AttitudeLaw, LawParams, torque_core
from .controllers import LeadParams, MPCController, desired_attitude_nb, finish_nb
from .flatness import FlatParams
from .guard import GuardParams, GuardSettings, GuardState, guard_nb
from .mpc import MPCSettings

__all__ = ["ObserverSettings", "DisturbanceObserver", "DOBAttitudeLaw", "DOBController", "ObserverState",
           "ObserverParams", "observer_update_nb", "dob_step"]

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ObserverSettings:
    """Bandwidths of the disturbance observer.

    Attributes
    ----------
    force_tau : float, s. Time constant of the force estimate's low-pass filter.
    torque_gain : float, 1/s. Bandwidth K of the momentum observer of the torque.
    rate_tau : float, s. Time constant of the second filter whose lag gives the force
        estimate's rate, (f_hat - f_slow) / rate_tau.
    rate_gain : float. Share of that rate fed forward to the jerk of Eq. (36) (0: none).
    """

    force_tau: float = 0.02
    torque_gain: float = 20.0
    rate_tau: float = 0.02
    rate_gain: float = 0.5

    def __post_init__(self):
        if not (np.isfinite(self.rate_gain) and self.rate_gain >= 0):
            raise ValueError(f"observer rate_gain: must be a number >= 0, got {self.rate_gain}")
        for name in ("force_tau", "torque_gain", "rate_tau"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"observer {name}: must be a positive number, got {v}")


class ObserverState(NamedTuple):
    """The observer's state: ``force`` (N, world), ``force_slow`` and ``force_rate`` (N/s) of
    the second filter, ``torque`` (N m, body), the momentum observer's initial momentum
    ``L0``, its ``integral`` and last ``drive`` (tau - w x J w), and ``flags[0]`` = 1 once
    ``L0`` is set."""

    force: np.ndarray
    force_slow: np.ndarray
    force_rate: np.ndarray
    torque: np.ndarray
    L0: np.ndarray
    integral: np.ndarray
    drive: np.ndarray
    flags: np.ndarray


class ObserverParams(NamedTuple):
    """Constants of :func:`observer_update_nb`: mass (kg), g, J (3, 3), the mixer D (4, 4),
    dt (s), the filter coefficients alpha = dt / (tau + dt) of the force and of its rate
    filter, ``rate_tau`` (s) and the momentum observer's gain (1/s)."""

    mass: float
    g: float
    J: np.ndarray
    D: np.ndarray
    dt: float
    alpha: float
    alpha_rate: float
    rate_tau: float
    torque_gain: float


class DisturbanceObserver:
    """Estimates of the external force (world, N) and torque (body, N m), updated once per
    attitude step from the measurement and the predicted motor speeds. Its state is the
    arrays of :attr:`state` (:class:`ObserverState`), updated in place."""

    def __init__(self, vehicle, dt, settings=ObserverSettings()):
        self.vehicle, self.dt, self.settings = vehicle, float(dt), settings
        self._alpha = self.dt / (settings.force_tau + self.dt)
        self._alpha_rate = self.dt / (settings.rate_tau + self.dt)
        self.state = ObserverState(*(np.zeros(3) for _ in range(7)), np.zeros(1))
        self.params = ObserverParams(float(vehicle.mass), float(G), np.array(vehicle.inertia, dtype=float),
                                     np.array(vehicle.mixer, dtype=float), self.dt, float(self._alpha),
                                     float(self._alpha_rate), float(settings.rate_tau),
                                     float(settings.torque_gain))
        self.reset()

    @property
    def force(self):
        return self.state.force

    @property
    def force_rate(self):
        return self.state.force_rate

    @property
    def torque(self):
        return self.state.torque

    def reset(self):
        for a in self.state:
            a[:] = 0.0

    def update(self, meas, rpm):
        """One step with the measurement ``meas`` and the motor speeds ``rpm`` (RPM) that
        produced the current thrust and torque (the motor model's prediction)."""
        v, st = self.vehicle, self.state
        wrench = v.mixer @ (np.asarray(rpm, dtype=float) ** 2)     # Eq. (3): [tau, T]
        R = meas.R_WB
        f_raw = v.mass * meas.a_W - wrench[3] * R[:, 2] + v.mass * G * _E3   # Eq. (5) for f
        st.force[:] = st.force + self._alpha * (f_raw - st.force)
        st.force_slow[:] = st.force_slow + self._alpha_rate * (st.force - st.force_slow)
        st.force_rate[:] = (st.force - st.force_slow) / self.settings.rate_tau
        L = v.inertia @ meas.w_B
        drive = wrench[:3] - np.cross(meas.w_B, L)                     # tau - w x J w, Eq. (22)
        if not st.flags[0]:
            st.L0[:] = L
            st.flags[0] = 1.0
        else:  # trapezoid over the last step (the motor speeds move within it), r explicit
            st.integral[:] = st.integral + self.dt * (0.5 * (st.drive + drive) + st.torque)
        st.drive[:] = drive
        st.torque[:] = self.settings.torque_gain * (L - st.L0 - st.integral)   # momentum observer
        return st.force, st.torque


class DOBAttitudeLaw(AttitudeLaw):
    """Eq. (27) minus the torque estimate: u = Eq. (27) - tau_hat.

    ``replace_sliding=True`` also drops the sliding-mode term h_max tanh(w_e / b) (the
    wording of the requirement, "in place of"); by default it stays: with the estimate it no longer has
    a disturbance to ride out, but it is also the law's rate gain h_max / b for small errors,
    and dropping it cost 13-15 % on the undisturbed z steady states (docs/design/disturbance-observer.md "Disturbance observer").
    """

    def __init__(self, J, gains=PROPOSED_GAINS, replace_sliding=False):
        super().__init__(J, replace(gains, h_max=0.0) if replace_sliding else gains)
        self.tau_hat = np.zeros(3)

    def torque(self, R, w, R_des, w_des, dw_des):
        return super().torque(R, w, R_des, w_des, dw_des) - self.tau_hat


class DOBController(MPCController):
    """``proposed`` (Table 2 MPC, Eq. 27 with K_R) plus the disturbance observer."""

    guard_settings = GuardSettings()
    """The observer uses the measured acceleration at every step, so the guard's limit on its
    prediction applies (docs/design/guard-and-faults.md "The guard")."""

    def __init__(self, vehicle, mpc_settings=MPCSettings(), name="proposed-dob", observer=ObserverSettings(),
                 dt_attitude=5e-3, **kw):
        super().__init__(vehicle, mpc_settings, attitude_law=DOBAttitudeLaw(vehicle.inertia), name=name,
                         dt_attitude=dt_attitude, **kw)
        self.observer = DisturbanceObserver(vehicle, dt_attitude, observer)

    def reset(self):
        super().reset()
        self.observer.reset()
        self.attitude.tau_hat = np.zeros(3)

    def _accel_offset(self):
        return self.observer.force / self.vehicle.mass

    def _compiled_offset(self):
        return self.observer.state.force, float(self.vehicle.mass)

    def _update_python(self, t, meas, reference):
        meas = self.guard(t, meas, self.motors.rpm)
        # the motors now run at the speeds predicted after the previous command
        f_hat, tau_hat = self.observer.update(meas, self.motors.rpm)
        self.attitude.tau_hat = tau_hat.copy()
        m, k = self.vehicle.mass, self.observer.settings.rate_gain
        # Eq. (35) with the force estimate; Eq. (36) with its rate, so the thrust re-tilts as the
        # force comes and goes instead of one attitude lag later
        return super()._update_python(t, meas, reference, f_hat / m, k * self.observer.force_rate / m)

    def compiled_step(self):
        if self._step is None:
            st = self.mpc.settings
            base = self._constants()
            consts = DOBConstants(base.flat, base.law, base.alloc, base.lead, base.lead_time,
                                  base.continuous_branch, base.guard, self.observer.params,
                                  float(self.observer.settings.rate_gain))
            state = DOBState(*self.state, *self.observer.state)
            self._step = CompiledStep(dob_step, consts, state, self.plan, self.plan_period, self.dt,
                                      float(self.lead_time), st.Ts * np.arange(1, st.N + 1), **self._plan_fields())
        return self._step


# ---------------------------------------------------------------------------------------
# Compiled form (numba)
# ---------------------------------------------------------------------------------------
class DOBConstants(NamedTuple):
    flat: FlatParams
    law: LawParams
    alloc: AllocatorArrays
    lead: LeadParams
    lead_time: float
    continuous_branch: bool
    guard: GuardParams
    obs: ObserverParams
    rate_gain: float


class DOBState(NamedTuple):
    """:class:`~quadmpc.control.controllers.CascadeState`'s fields, then :class:`ObserverState`'s."""

    y_prev: np.ndarray
    flags: np.ndarray
    rpm_pred: np.ndarray
    rpm_rate: np.ndarray
    plan_t: np.ndarray
    plan_states: np.ndarray
    plan_snaps: np.ndarray
    info: np.ndarray
    guard: GuardState
    force: np.ndarray
    force_slow: np.ndarray
    force_rate: np.ndarray
    torque: np.ndarray
    L0: np.ndarray
    integral: np.ndarray
    drive: np.ndarray
    obs_flags: np.ndarray


@njit(**NB)
def observer_update_nb(R, w, a, rpm, k, force, force_slow, force_rate, torque, L0, integral, drive, flags):
    """DisturbanceObserver.update on arrays, in place."""
    D = k.D
    s0, s1, s2, s3 = rpm[0] * rpm[0], rpm[1] * rpm[1], rpm[2] * rpm[2], rpm[3] * rpm[3]
    wr = (D[0, 0] * s0 + D[0, 1] * s1 + D[0, 2] * s2 + D[0, 3] * s3,
          D[1, 0] * s0 + D[1, 1] * s1 + D[1, 2] * s2 + D[1, 3] * s3,
          D[2, 0] * s0 + D[2, 1] * s1 + D[2, 2] * s2 + D[2, 3] * s3,
          D[3, 0] * s0 + D[3, 1] * s1 + D[3, 2] * s2 + D[3, 3] * s3)     # Eq. (3)
    for i in range(3):
        f_raw = k.mass * a[i] - wr[3] * R[i, 2] + (k.mass * k.g if i == 2 else 0.0)   # Eq. (5) for f
        force[i] = force[i] + k.alpha * (f_raw - force[i])
        force_slow[i] = force_slow[i] + k.alpha_rate * (force[i] - force_slow[i])
        force_rate[i] = (force[i] - force_slow[i]) / k.rate_tau
    wv = vec3(w)
    L = mat_vec(k.J, wv)
    c = cross(wv, L)
    dr = (wr[0] - c[0], wr[1] - c[1], wr[2] - c[2])                     # tau - w x J w, Eq. (22)
    if flags[0] == 0.0:
        for i in range(3):
            L0[i] = L[i]
        flags[0] = 1.0
    else:
        for i in range(3):
            integral[i] = integral[i] + k.dt * (0.5 * (drive[i] + dr[i]) + torque[i])
    for i in range(3):
        drive[i] = dr[i]
        torque[i] = k.torque_gain * (L[i] - L0[i] - integral[i])


@njit(**NB_LOOP)
def dob_step(t, meas, ref, k, s, out):
    """One attitude step of ``proposed-dob``: the observer, then the plan -> flatness with the
    force estimate and half its rate -> Eq. (27) minus the torque estimate -> Eq. (43) -> lead, after
    the measurement guard."""
    code = guard_nb(t, meas, k.guard, s.guard, s.rpm_pred, out.scalars)
    if code != KERNEL_OK:
        return code
    meas = s.guard.meas
    observer_update_nb(meas.R_WB, meas.w_B, meas.a_W, s.rpm_pred, k.obs, s.force, s.force_slow, s.force_rate,
                       s.torque, s.L0, s.integral, s.drive, s.obs_flags)
    m = k.obs.mass
    off_a = (s.force[0] / m, s.force[1] / m, s.force[2] / m)
    off_j = (k.rate_gain * s.force_rate[0] / m, k.rate_gain * s.force_rate[1] / m, k.rate_gain * s.force_rate[2] / m)
    T, x_b, y_b, z_b, w_d, dw_d = desired_attitude_nb(t, ref, k, s, off_a, off_j, out)
    tq = torque_core(meas.R_WB, vec3(meas.w_B), x_b, y_b, z_b, w_d, dw_d, k.law)
    tq = (tq[0] - s.torque[0], tq[1] - s.torque[1], tq[2] - s.torque[2])
    return finish_nb(tq, T, k.alloc, k.lead, s.rpm_pred, s.rpm_rate, out)
