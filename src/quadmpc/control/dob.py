"""Beyond the paper: reject the disturbance instead of riding it out (issue 8).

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

The choice and its measured behaviour are in docs/design.md "Disturbance observer".
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..vehicle import G
from .attitude import PROPOSED_GAINS, AttitudeLaw
from .controllers import MPCController
from .mpc import MPCSettings

__all__ = ["ObserverSettings", "DisturbanceObserver", "DOBAttitudeLaw", "DOBController"]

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


class DisturbanceObserver:
    """Estimates of the external force (world, N) and torque (body, N m), updated once per
    attitude step from the measurement and the predicted motor speeds."""

    def __init__(self, vehicle, dt, settings=ObserverSettings()):
        self.vehicle, self.dt, self.settings = vehicle, float(dt), settings
        self._alpha = self.dt / (settings.force_tau + self.dt)
        self._alpha_rate = self.dt / (settings.rate_tau + self.dt)
        self.reset()

    def reset(self):
        self.force = np.zeros(3)
        self.force_rate = np.zeros(3)
        self._force_slow = np.zeros(3)
        self.torque = np.zeros(3)
        self._L0 = None
        self._integral = np.zeros(3)

    def update(self, meas, rpm):
        """One step with the measurement ``meas`` and the motor speeds ``rpm`` (RPM) that
        produced the current thrust and torque (the motor model's prediction)."""
        v = self.vehicle
        wrench = v.mixer @ (np.asarray(rpm, dtype=float) ** 2)     # Eq. (3): [tau, T]
        R = meas.R
        f_raw = v.mass * meas.a - wrench[3] * R[:, 2] + v.mass * G * _E3   # Eq. (5) for f
        self.force = self.force + self._alpha * (f_raw - self.force)
        self._force_slow = self._force_slow + self._alpha_rate * (self.force - self._force_slow)
        self.force_rate = (self.force - self._force_slow) / self.settings.rate_tau
        L = v.inertia @ meas.w
        drive = wrench[:3] - np.cross(meas.w, L)                       # tau - w x J w, Eq. (22)
        if self._L0 is None:
            self._L0 = L.copy()
        else:  # trapezoid over the last step (the motor speeds move within it), r explicit
            self._integral = self._integral + self.dt * (0.5 * (self._drive + drive) + self.torque)
        self._drive = drive
        self.torque = self.settings.torque_gain * (L - self._L0 - self._integral)   # momentum observer
        return self.force, self.torque


class DOBAttitudeLaw(AttitudeLaw):
    """Eq. (27) minus the torque estimate: u = Eq. (27) - tau_hat.

    ``replace_sliding=True`` also drops the sliding-mode term h_max tanh(w_e / b) (the
    issue's wording, "in place of"); by default it stays: with the estimate it no longer has
    a disturbance to ride out, but it is also the law's rate gain h_max / b for small errors,
    and dropping it cost 13-15 % on the undisturbed z steady states (docs/design.md).
    """

    def __init__(self, J, gains=PROPOSED_GAINS, replace_sliding=False):
        super().__init__(J, replace(gains, h_max=0.0) if replace_sliding else gains)
        self.tau_hat = np.zeros(3)

    def torque(self, R, w, R_des, w_des, dw_des):
        return super().torque(R, w, R_des, w_des, dw_des) - self.tau_hat


class DOBController(MPCController):
    """``proposed`` (Table 2 MPC, Eq. 27 with K_R) plus the disturbance observer."""

    def __init__(self, vehicle, mpc_settings=MPCSettings(), name="proposed-dob", observer=ObserverSettings(),
                 dt_attitude=5e-3, **kw):
        super().__init__(vehicle, mpc_settings, attitude_law=DOBAttitudeLaw(vehicle.inertia), name=name,
                         dt_attitude=dt_attitude, compiled=False, **kw)
        self.observer = DisturbanceObserver(vehicle, dt_attitude, observer)

    def reset(self):
        super().reset()
        self.observer.reset()
        self.attitude.tau_hat = np.zeros(3)

    def plan(self, t, meas, reference):
        a0, j0 = self._initial_accel_jerk(t, meas)
        self.plan_ = self.mpc.solve(t, meas.p, meas.v, a0, j0, reference.positions(self._horizon(t)),
                                    self.motors.rpm, self.motors.rate,
                                    accel_offset=self.observer.force / self.vehicle.mass)

    def update(self, t, meas, reference):
        # the motors now run at the speeds predicted after the previous command
        f_hat, tau_hat = self.observer.update(meas, self.motors.rpm)
        self.attitude.tau_hat = tau_hat
        m, k = self.vehicle.mass, self.observer.settings.rate_gain
        # Eq. (35) with the force estimate; Eq. (36) with its rate, so the thrust re-tilts as the
        # force comes and goes instead of one attitude lag later
        return self._update_python(t, meas, reference, f_hat / m, k * self.observer.force_rate / m)
