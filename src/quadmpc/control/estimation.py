"""State and disturbance estimation for ``robust`` (beyond the paper; docs/design/robust.md "The robust controller").

The paper feeds the raw measurements of Table 6 to its controller. :class:`StateEstimator`
filters them instead, with two Kalman filters of the kinematics that also estimate the
disturbance as an integrating state (the disturbance-augmented observer of offset-free MPC,
Pannocchia and Rawlings 2003; Maeder, Borrelli and Morari 2009):

* **Translation**, per world axis, state ``[p, v, d]``: position (m), velocity (m/s) and the
  unmodelled acceleration ``d`` (m/s^2), driven by the thrust acceleration the controller's
  own model predicts, ``u = T(omega_pred) R z_b / m - g z_w`` (Eq. 5 without the disturbance;
  omega_pred from the motor lead's model, the attitude from the rotational filter)::

      v' = u + d,   p' = v,   d' = white noise

  The measured p, v and a (``a = u + d``) correct it. ``d`` absorbs every force the model lacks:
  an external force, drag, wind, a mass error and a thrust-coefficient error (each shows as a
  measured acceleration the predicted thrust does not explain), so it is estimated from the
  measured kinematics, not from the thrust model alone.
* **Rotation**, per body axis, error state ``[theta, w, alpha_d]`` on SO(3) (a multiplicative
  filter: the attitude estimate R_hat carries the large rotation, theta the small correction):
  ``w' = J^-1 (tau(omega_pred) - w x J w) + alpha_d`` (Eq. 22), corrected by the measured
  attitude (the rotation vector log(R_hat^T R_meas)) and rates. ``alpha_d`` (rad/s^2) is the
  external torque divided by the inertia.

The three axes of each filter share one model and one noise model, so one 3x3 covariance
serves all three (the gains are the same per axis). Noise: Table 6's amplitudes read as
uniform half-widths A (docs/design/sensors-and-disturbances.md "Observation errors"), variance A^2 / 3. Process noise:
white noise on v' (the thrust model's error) and on d' (the disturbance's random walk), and
likewise for the rotation, discretised exactly (:func:`chain_process_noise`). Channels a
measurement marks invalid (or that arrive non-finite) are skipped. The step of each filter is
the controller's attitude step; an update at a time not after the last one is skipped, so the
position level's plan hook and the attitude step can both call it at the same time.

The readable numpy form is :class:`StateEstimator`; its compiled form :func:`estimator_update_nb`
(below, "Compiled form") runs in the controller's kernel; tests compare the two.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from .._nbvec import NB, cross, fill, mat_vec, pymax, pymin, vec3
from ..interfaces import TABLE6, ObservationNoise
from ..so3 import angle_log_nb, exp_so3, exp_so3_nb, log_so3
from ..vehicle import G

__all__ = ["EstimatorSettings", "EstimatorParams", "EstimatorState", "StateEstimator", "chain_model",
           "chain_process_noise", "steady_state_covariance", "estimator_update_nb", "VARIANCE_FLOOR"]

VARIANCE_FLOOR = 1e-12
"""Smallest measurement variance used (units^2): a noise-free channel (amplitude 0) is still a
measurement with a finite weight, so no innovation is divided by zero."""


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise model of :class:`StateEstimator`.

    Attributes
    ----------
    noise : ObservationNoise
        The measurement error amplitudes the filter assumes (uniform half-widths): position m,
        velocity m/s, acceleration m/s^2, attitude rad, rate rad/s. The caller gives the noise
        of its own sensors; the default is Table 6's (:data:`quadmpc.interfaces.TABLE6`).
    accel_process : float
        Spectral density of the white error of the predicted thrust acceleration,
        (m/s^2)^2 / Hz = m^2/s^3.
    disturbance_process : float
        Spectral density of the disturbance's random walk, (m/s^2)^2 s^-1 = m^2/s^5.
    rate_process : float
        Spectral density of the white error of the predicted angular acceleration, rad^2/s^3.
    torque_process : float
        Spectral density of the angular-acceleration disturbance's random walk, rad^2/s^5.
        Small enough (10) that a late rate (a 20 ms gyro delay) is not taken for a torque and
        fed back: a fast ``alpha_d`` loses ``robust`` on the aggressive trajectory with that
        delay (docs/design/guard-and-faults.md gives the measurements).
    initial_disturbance : float
        Standard deviation of the disturbance before the first update, m/s^2 (and rad/s^2
        for the rotation).
    use_acceleration : bool
        Use the measured acceleration (False: the velocity's innovation alone drives ``d``;
        RotorPy, which measures none).
    scale_prior : float
        Standard deviation of the thrust-scale error eta before the first update (-): the
        split filter (:class:`StateEstimator`, "Thrust scale") starts at eta = 0.
    scale_process : float
        Spectral density of eta's random walk, 1/s.
    force_process : float
        Spectral density of the external acceleration b's random walk in the split, m^2/s^5.
    split_noise : float
        Standard deviation of the fast estimate d as the split's measurement, m/s^2.
    scale_limit : float
        Bound on |eta|; the estimate is projected onto it (:meth:`StateEstimator._split`).
        It must represent every mass error the controller is meant to fly: a vehicle 30 %
        lighter than its model has eta = 1/0.7 - 1 = 0.43, one 30 % heavier 1/1.3 - 1 = -0.23;
        0.5 holds both with margin (a thrust half or 1.5 times the model's is a wrong vehicle,
        not an error). Below 0.43 a -30 % vehicle's estimate sits on the bound and the plan keeps
        a thrust ball too small for it (docs/design/robust.md "A flight lost in its first second").
    sensing_delay : float
        The delay of the measured acceleration the caller knows of, s (0: none), rounded to
        whole steps. A measured acceleration is that of ``sensing_delay`` ago, so its
        innovation is taken against the thrust acceleration the model predicted then
        (``a_meas - u(t - sensing_delay) - d``), not now: against the current one a thrust
        change looks like an opposite disturbance, d cancels it and the thrust chases itself
        (docs/design/robust-delay.md). Like ``noise``, a nominal value the caller gives.
    """

    noise: ObservationNoise = TABLE6
    accel_process: float = 0.05
    disturbance_process: float = 400.0
    rate_process: float = 0.5
    torque_process: float = 10.0
    initial_disturbance: float = 1.0
    use_acceleration: bool = True
    scale_prior: float = 0.1
    scale_process: float = 1e-4
    force_process: float = 0.1
    split_noise: float = 0.05
    scale_limit: float = 0.5
    sensing_delay: float = 0.0

    def __post_init__(self):
        if not isinstance(self.noise, ObservationNoise):
            raise ValueError(f"estimator noise: expected an ObservationNoise, got {type(self.noise).__name__}")
        for name in ("accel_process", "disturbance_process", "rate_process", "torque_process",
                     "initial_disturbance", "scale_prior", "scale_process", "force_process", "split_noise",
                     "scale_limit"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"estimator {name}: must be a positive number, got {v!r}")
        v = self.sensing_delay
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise ValueError(f"estimator sensing_delay: must be a number of seconds >= 0, got {v!r}")
        if not isinstance(self.use_acceleration, (bool, np.bool_)):
            raise ValueError(f"estimator use_acceleration: expected True or False, got {self.use_acceleration!r}")

    def variances(self):
        """Measurement variances (position, velocity, acceleration, attitude, rate), floored
        at :data:`VARIANCE_FLOOR`: a uniform error of half-width A has variance A^2 / 3."""
        return np.maximum(self.noise.amplitudes() ** 2 / 3.0, VARIANCE_FLOOR)


def chain_model(dt):
    """F (3, 3) of the chain ``[x, x', d]`` with ``x'' = u + d`` over a step ``dt`` (s): exact
    for constant d (the input u enters separately)."""
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def chain_process_noise(dt, q_rate, q_dist):
    """Q (3, 3) of the chain ``[x, x', d]`` over ``dt``: white noise of density ``q_rate`` on
    x'' and ``q_dist`` on d', integrated exactly (``int_0^dt e^{A s} W e^{A' s} ds``)."""
    a = np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0, 0.0], [dt ** 2 / 2.0, dt, 0.0], [0.0, 0.0, 0.0]])
    b = np.array([[dt ** 5 / 20.0, dt ** 4 / 8.0, dt ** 3 / 6.0],
                  [dt ** 4 / 8.0, dt ** 3 / 3.0, dt ** 2 / 2.0],
                  [dt ** 3 / 6.0, dt ** 2 / 2.0, dt]])
    return q_rate * a + q_dist * b


def steady_state_covariance(dt, q_rate, q_dist, variances):
    """The filter's steady-state prior covariance (3, 3) for measurements of the chain's
    states with the given ``variances`` (a sequence of length 2 or 3: x, x'[, d]), from the
    discrete Riccati equation (scipy), for the tests' independent check."""
    import scipy.linalg
    F = chain_model(dt)
    n = len(variances)
    H = np.eye(3)[:n]
    Q = chain_process_noise(dt, q_rate, q_dist)
    return scipy.linalg.solve_discrete_are(F.T, H.T, Q, np.diag(variances))


class EstimatorParams(NamedTuple):
    """Constants of :func:`estimator_update_nb`: the step ``dt`` (s), mass (kg), g, J and its
    inverse (3, 3), the mixer D (4, 4), F (3, 3), the process noises ``Q_t``, ``Q_r`` (3, 3),
    the measurement variances ``var`` (5,) (position ... rate), the initial disturbance
    variance ``var_d0`` and ``use_accel``."""

    dt: float
    mass: float
    g: float
    J: np.ndarray
    J_inv: np.ndarray
    D: np.ndarray
    F: np.ndarray
    Q_t: np.ndarray
    Q_r: np.ndarray
    var: np.ndarray
    var_d0: float
    use_accel: bool
    split_q: np.ndarray
    split_r: float
    split_p0: np.ndarray
    scale_limit: float
    accel_lag: int


class EstimatorState(NamedTuple):
    """The estimates and their covariances, updated in place.

    Attributes
    ----------
    p, v, d : (3,) position (m), velocity (m/s), disturbance acceleration (m/s^2), world frame
    P_t : (3, 3) covariance of [p, v, d] (each world axis the same)
    R : (3, 3) attitude estimate, body to world
    w, alpha_d : (3,) body rates (rad/s) and angular-acceleration disturbance (rad/s^2), body frame
    P_r : (3, 3) covariance of [theta, w, alpha_d] (each body axis the same)
    u_prev : (3,) the predicted thrust acceleration at the last update, m/s^2 (world)
    tau_prev : (3,) the predicted rotor torque at the last update, N m (body)
    eta : (1,) the thrust-scale error: the thrust is (1 + eta) times the model's (-)
    b : (3,) the external acceleration, d less the thrust-scale part eta u_T, m/s^2 (world)
    P_s : (4, 4) covariance of (eta, b)
    u_hist : (L, 3) the predicted thrust accelerations of the last L = accel_lag + 1 updates,
        a ring (m/s^2, world); ``u_head`` (1,) the row of the latest
    t_last : (1,) time of the last update, s
    initialised : (1,) 1 once initialised
    work, work_v : (6, 3, 3), (5, 4) scratch of the compiled update (it allocates nothing)
    """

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


SCRATCH = ("work", "work_v")
"""The fields of :class:`EstimatorState` that are the compiled update's scratch, not state."""


def _fresh_state(lag=0):
    return EstimatorState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((3, 3)), np.eye(3), np.zeros(3),
                          np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros(1), np.zeros(3),
                          np.zeros((4, 4)), np.zeros((int(lag) + 1, 3)), np.zeros(1), np.full(1, -np.inf), np.zeros(1), np.zeros((6, 3, 3)), np.zeros((5, 4)))


class StateEstimator:
    """The two filters of the module docstring for ``vehicle`` at the step ``dt`` (s).

    ``update(t, meas, rpm)`` once per attitude step with the measurement and the motor speeds
    (RPM) the motor model predicts at ``t``; the estimates are the arrays of :attr:`state`
    (:class:`EstimatorState`), which the compiled form updates in place too.

    Parameters
    ----------
    vehicle : Vehicle
        The nominal vehicle (mass, inertia, mixer).
    dt : float
        The attitude step, s.
    settings : EstimatorSettings
    """

    def __init__(self, vehicle, dt, settings=EstimatorSettings()):
        self.vehicle, self.settings = vehicle, settings
        if not (math.isfinite(float(dt)) and float(dt) > 0):
            raise ValueError(f"estimator dt: must be a positive number of seconds, got {dt}")
        self.dt = dt = float(dt)
        lag = int(round(float(settings.sensing_delay) / dt))
        self.state = _fresh_state(lag)
        v, st = vehicle, settings
        self.params = EstimatorParams(
            dt, float(v.mass), float(G), np.array(v.inertia, dtype=float), np.array(v.inertia_inv, dtype=float),
            np.array(v.mixer, dtype=float), chain_model(dt),
            chain_process_noise(dt, st.accel_process, st.disturbance_process),
            chain_process_noise(dt, st.rate_process, st.torque_process),
            st.variances(), float(st.initial_disturbance) ** 2, bool(st.use_acceleration),
            np.array([st.scale_process, st.force_process, st.force_process, st.force_process]) * dt,
            float(st.split_noise) ** 2,
            np.array([st.scale_prior ** 2] + [float(st.initial_disturbance) ** 2] * 3), float(st.scale_limit), lag)
        self.reset()

    def reset(self):
        s = self.state
        for a in (s.p, s.v, s.d, s.P_t, s.w, s.alpha_d, s.P_r, s.u_prev, s.tau_prev, s.eta, s.b, s.P_s,
                  s.u_hist, s.u_head, s.initialised):
            a[...] = 0.0
        s.R[...] = np.eye(3)
        s.t_last[0] = -np.inf

    def predict(self, t):
        """Position (m) and velocity (m/s) carried from the last update to ``t`` (s) with the
        last thrust acceleration and disturbance held: (p, v), new arrays (the state is not
        changed). At or before the last update, the estimate itself."""
        s = self.state
        h = max(float(t) - float(s.t_last[0]), 0.0) if s.initialised[0] else 0.0
        acc = s.u_prev + s.d
        return s.p + h * (s.v + 0.5 * h * acc), s.v + h * acc

    # the readable form ------------------------------------------------------------------
    def _wrench(self, rpm):
        wr = self.params.D @ (np.asarray(rpm, dtype=float) ** 2)       # Eq. (3): [tau, T]
        return wr[:3], wr[3]

    def _initialise(self, t, meas, tau, T):
        k, s = self.params, self.state
        valid = np.asarray(meas.valid, dtype=bool) & _finite_channels(meas)
        s.p[:] = meas.p_W if valid[0] else 0.0
        s.v[:] = meas.v_W if valid[1] else 0.0
        s.R[:] = meas.R_WB if valid[3] else np.eye(3)
        s.w[:] = meas.w_B if valid[4] else 0.0
        s.d[:] = 0.0
        s.alpha_d[:] = 0.0
        s.P_t[:] = np.diag([k.var[0], k.var[1], k.var_d0])
        s.P_r[:] = np.diag([k.var[3], k.var[4], k.var_d0])
        s.eta[0] = 0.0
        s.b[:] = 0.0
        s.P_s[:] = np.diag(k.split_p0)
        s.u_prev[:] = T / k.mass * s.R[:, 2] - k.g * np.array([0.0, 0.0, 1.0])
        s.u_hist[:] = s.u_prev
        s.u_head[0] = 0.0
        s.tau_prev[:] = tau
        s.t_last[0] = t
        s.initialised[0] = 1.0

    def update(self, t, meas, rpm):
        """One step at time ``t`` (s) with ``meas`` (a :class:`~quadmpc.interfaces.Measurement`)
        and the motor speeds ``rpm`` (4,) at ``t`` (RPM); skipped if ``t`` is not after the last."""
        k, s = self.params, self.state
        tau, T = self._wrench(rpm)
        if s.initialised[0] == 0.0:
            self._initialise(t, meas, tau, T)
            return
        if not t > s.t_last[0]:
            return
        dt = k.dt
        valid = np.asarray(meas.valid, dtype=bool) & _finite_channels(meas)
        # rotation: predict with Eq. (22), the torque by the trapezoid rule over the step
        w = s.w.copy()
        alpha = k.J_inv @ (0.5 * (s.tau_prev + tau) - np.cross(w, k.J @ w)) + s.alpha_d
        R_pred = s.R @ exp_so3(dt * w + 0.5 * dt * dt * alpha)
        w_pred = w + dt * alpha
        P = k.F @ s.P_r @ k.F.T + k.Q_r
        delta = np.zeros((3, 3))                      # per body axis (rows): [theta, w, alpha_d]
        if valid[3]:
            P = _scalar_update(P, delta, 0, log_so3(R_pred.T @ meas.R_WB), k.var[3])
        if valid[4]:
            P = _scalar_update(P, delta, 1, meas.w_B - (w_pred + delta[:, 1]), k.var[4])
        s.P_r[:] = P
        s.R[:] = _orthonormal(R_pred @ exp_so3(delta[:, 0]))
        s.w[:] = w_pred + delta[:, 1]
        s.alpha_d[:] = s.alpha_d + delta[:, 2]
        # translation: predict with the thrust acceleration, linear over the step
        u = T / k.mass * s.R[:, 2] - k.g * np.array([0.0, 0.0, 1.0])
        p_pred = s.p + dt * s.v + dt * dt * (s.u_prev / 3.0 + u / 6.0 + 0.5 * s.d)
        v_pred = s.v + dt * (0.5 * (s.u_prev + u) + s.d)
        P = k.F @ s.P_t @ k.F.T + k.Q_t
        delta = np.zeros((3, 3))                      # per world axis (rows): [p, v, d]
        if valid[0]:
            P = _scalar_update(P, delta, 0, meas.p_W - p_pred, k.var[0])
        if valid[1]:
            P = _scalar_update(P, delta, 1, meas.v_W - (v_pred + delta[:, 1]), k.var[1])
        # the measured acceleration is that of accel_lag steps ago: the ring's oldest row
        head = (int(s.u_head[0]) + 1) % s.u_hist.shape[0]
        s.u_hist[head] = u
        s.u_head[0] = head
        u_seen = s.u_hist[(head + 1) % s.u_hist.shape[0]]
        if valid[2] and k.use_accel:
            P = _scalar_update(P, delta, 2, meas.a_W - u_seen - (s.d + delta[:, 2]), k.var[2])
        s.P_t[:] = P
        s.p[:] = p_pred + delta[:, 0]
        s.v[:] = v_pred + delta[:, 1]
        s.d[:] = s.d + delta[:, 2]
        self._split(u + k.g * np.array([0.0, 0.0, 1.0]))
        s.u_prev[:] = u
        s.tau_prev[:] = tau
        s.t_last[0] = t

    def _split(self, u_T):
        """Thrust scale: d = eta u_T + b, with u_T = T R z_b / m the predicted thrust acceleration.

        A mass or thrust-coefficient error scales the thrust, and so the acceleration it gives,
        by (1 + eta) (eta = k_f m_model / (k_f_model m) - 1): its share of d grows with the thrust.
        A Kalman filter of (eta, b) (random walks) measures d with H = [u_T, I]: while the thrust
        varies, eta and b separate; at a constant thrust only their sum along u_T is known, and
        the priors share it. |eta| <= scale_limit is a constraint of the estimate: an update that
        leaves it is projected back onto it in the metric of P^-1 (the estimate-projection method
        of constrained Kalman filtering, Simon 2010), x -> x + P[:, 0] (eta_c - eta) / P[0, 0], so
        b moves with eta along their correlation and eta u_T + b, which d measures, is kept.
        Clipping eta alone would leave b where the unconstrained eta put it; the next update
        moves both again and b runs away (docs/design/robust.md "A flight lost in its first second").
        The controller plans with the thrust limits scaled by (1 + eta) and the external
        acceleration b."""
        k, s = self.params, self.state
        P = s.P_s + np.diag(k.split_q)
        x = np.concatenate([s.eta, s.b])
        for i in range(3):   # the three rows of d, one after the other (independent noise)
            h = np.zeros(4)
            h[0], h[1 + i] = u_T[i], 1.0
            Ph = P @ h
            K = Ph / (h @ Ph + k.split_r)
            x = x + K * (s.d[i] - h @ x)
            P = P - np.outer(K, Ph)
        s.P_s[:] = 0.5 * (P + P.T)
        eta_c = min(max(x[0], -k.scale_limit), k.scale_limit)
        if eta_c != x[0]:   # projected onto the bound, b along with it
            x = x + s.P_s[:, 0] * ((eta_c - x[0]) / s.P_s[0, 0])
        s.eta[0] = eta_c
        s.b[:] = x[1:]


def _finite_channels(meas):
    return np.array([np.all(np.isfinite(meas.p_W)), np.all(np.isfinite(meas.v_W)), np.all(np.isfinite(meas.a_W)),
                     np.all(np.isfinite(meas.R_WB)), np.all(np.isfinite(meas.w_B))])


def _scalar_update(P, delta, c, innovation, var):
    """The Kalman update of state ``c`` of every axis, measured with variance ``var``;
    ``innovation`` (3,) is each axis's measurement minus its current estimate of state c
    (the correction ``delta`` (3 axes, 3 states) included). Returns the new covariance."""
    K = P[:, c] / (P[c, c] + var)
    delta += np.outer(innovation, K)
    return P - np.outer(K, P[c, :])


def _orthonormal(R):
    """R made orthonormal by Gram-Schmidt on its columns (z, then x, then y = z x x): removes
    the round-off that products of rotations accumulate."""
    z = R[:, 2] / np.linalg.norm(R[:, 2])
    x = R[:, 0] - (R[:, 0] @ z) * z
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


# ---------------------------------------------------------------------------------------
# Compiled form (numba): StateEstimator.update on arrays, for the controller's kernel.
# ---------------------------------------------------------------------------------------
@njit(**NB)
def _wrench_nb(D, rpm):
    s0, s1, s2, s3 = rpm[0] * rpm[0], rpm[1] * rpm[1], rpm[2] * rpm[2], rpm[3] * rpm[3]
    return (D[0, 0] * s0 + D[0, 1] * s1 + D[0, 2] * s2 + D[0, 3] * s3,
            D[1, 0] * s0 + D[1, 1] * s1 + D[1, 2] * s2 + D[1, 3] * s3,
            D[2, 0] * s0 + D[2, 1] * s1 + D[2, 2] * s2 + D[2, 3] * s3,
            D[3, 0] * s0 + D[3, 1] * s1 + D[3, 2] * s2 + D[3, 3] * s3)      # Eq. (3)


@njit(**NB)
def _predict_cov_nb(F, P, Q, out, FP):
    """out = F P F' + Q (3, 3), in the order numpy's products sum; ``FP`` (3, 3) scratch."""
    for i in range(3):
        for j in range(3):
            FP[i, j] = F[i, 0] * P[0, j] + F[i, 1] * P[1, j] + F[i, 2] * P[2, j]
    for i in range(3):
        for j in range(3):
            out[i, j] = (FP[i, 0] * F[j, 0] + FP[i, 1] * F[j, 1] + FP[i, 2] * F[j, 2]) + Q[i, j]


@njit(**NB)
def _scalar_update_nb(P, delta, c, innovation, var):
    """_scalar_update in place (``P`` and ``delta`` (3 axes, 3 states))."""
    S = P[c, c] + var
    K0, K1, K2 = P[0, c] / S, P[1, c] / S, P[2, c] / S
    for i in range(3):
        r = innovation[i]
        delta[i, 0] += r * K0
        delta[i, 1] += r * K1
        delta[i, 2] += r * K2
    row = (P[c, 0], P[c, 1], P[c, 2])
    for j in range(3):
        P[0, j] -= K0 * row[j]
        P[1, j] -= K1 * row[j]
        P[2, j] -= K2 * row[j]


@njit(**NB)
def _finite3(a):
    return math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])


@njit(**NB)
def _valid_channels_nb(p, v, a, R, w, valid):
    okR = True
    for i in range(3):
        for j in range(3):
            if not math.isfinite(R[i, j]):
                okR = False
    return (valid[0] != 0.0 and _finite3(p), valid[1] != 0.0 and _finite3(v), valid[2] != 0.0 and _finite3(a),
            valid[3] != 0.0 and okR, valid[4] != 0.0 and _finite3(w))


@njit(**NB)
def _orthonormal_nb(M, out):
    zn = math.sqrt(M[0, 2] * M[0, 2] + M[1, 2] * M[1, 2] + M[2, 2] * M[2, 2])
    z = (M[0, 2] / zn, M[1, 2] / zn, M[2, 2] / zn)
    xz = M[0, 0] * z[0] + M[1, 0] * z[1] + M[2, 0] * z[2]
    x = (M[0, 0] - xz * z[0], M[1, 0] - xz * z[1], M[2, 0] - xz * z[2])
    xn = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    x = (x[0] / xn, x[1] / xn, x[2] / xn)
    y = cross(z, x)
    for i in range(3):
        out[i, 0], out[i, 1], out[i, 2] = x[i], y[i], z[i]


@njit(**NB)
def _matmul3_nb(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(**NB)
def estimator_update_nb(t, p_m, v_m, a_m, R_m, w_m, valid, rpm, k, s):
    """:meth:`StateEstimator.update` on arrays: the measurement's fields, the predicted motor
    speeds ``rpm`` (RPM), the constants ``k`` (:class:`EstimatorParams`) and the state ``s``
    (:class:`EstimatorState`), updated in place. Never raises."""
    wr = _wrench_nb(k.D, rpm)
    T = wr[3]
    ok = _valid_channels_nb(p_m, v_m, a_m, R_m, w_m, valid)
    if s.initialised[0] == 0.0:
        for i in range(3):
            s.p[i] = p_m[i] if ok[0] else 0.0
            s.v[i] = v_m[i] if ok[1] else 0.0
            s.w[i] = w_m[i] if ok[4] else 0.0
            s.d[i] = 0.0
            s.alpha_d[i] = 0.0
            for j in range(3):
                s.R[i, j] = R_m[i, j] if ok[3] else (1.0 if i == j else 0.0)
                s.P_t[i, j] = 0.0
                s.P_r[i, j] = 0.0
        s.P_t[0, 0], s.P_t[1, 1], s.P_t[2, 2] = k.var[0], k.var[1], k.var_d0
        s.P_r[0, 0], s.P_r[1, 1], s.P_r[2, 2] = k.var[3], k.var[4], k.var_d0
        s.eta[0] = 0.0
        for i in range(4):
            for j in range(4):
                s.P_s[i, j] = k.split_p0[i] if i == j else 0.0
        for i in range(3):
            s.b[i] = 0.0
            s.u_prev[i] = T / k.mass * s.R[i, 2] - (k.g if i == 2 else 0.0)
            s.tau_prev[i] = wr[i]
            for j in range(s.u_hist.shape[0]):
                s.u_hist[j, i] = s.u_prev[i]
        s.u_head[0] = 0.0
        s.t_last[0] = t
        s.initialised[0] = 1.0
        return
    if not t > s.t_last[0]:
        return
    dt = k.dt
    # rotation: predict with Eq. (22), the torque by the trapezoid rule over the step
    w = vec3(s.w)
    Jw = mat_vec(k.J, w)
    gyro = cross(w, Jw)
    tau_m = (0.5 * (s.tau_prev[0] + wr[0]) - gyro[0], 0.5 * (s.tau_prev[1] + wr[1]) - gyro[1],
             0.5 * (s.tau_prev[2] + wr[2]) - gyro[2])
    ai = mat_vec(k.J_inv, tau_m)
    alpha = (ai[0] + s.alpha_d[0], ai[1] + s.alpha_d[1], ai[2] + s.alpha_d[2])
    E, R_pred, P, delta, M, FP = s.work[0], s.work[1], s.work[2], s.work[3], s.work[4], s.work[5]
    exp_so3_nb(dt * w[0] + 0.5 * dt * dt * alpha[0], dt * w[1] + 0.5 * dt * dt * alpha[1],
               dt * w[2] + 0.5 * dt * dt * alpha[2], E)
    _matmul3_nb(s.R, E, R_pred)
    w_pred = (w[0] + dt * alpha[0], w[1] + dt * alpha[1], w[2] + dt * alpha[2])
    _predict_cov_nb(k.F, s.P_r, k.Q_r, P, FP)
    fill(delta, 0.0)
    if ok[3]:   # innovation log(R_pred^T R_meas), body frame
        e = (R_pred[0, 0] * R_m[0, 0] + R_pred[1, 0] * R_m[1, 0] + R_pred[2, 0] * R_m[2, 0],
             R_pred[0, 0] * R_m[0, 1] + R_pred[1, 0] * R_m[1, 1] + R_pred[2, 0] * R_m[2, 1],
             R_pred[0, 0] * R_m[0, 2] + R_pred[1, 0] * R_m[1, 2] + R_pred[2, 0] * R_m[2, 2],
             R_pred[0, 1] * R_m[0, 0] + R_pred[1, 1] * R_m[1, 0] + R_pred[2, 1] * R_m[2, 0],
             R_pred[0, 1] * R_m[0, 1] + R_pred[1, 1] * R_m[1, 1] + R_pred[2, 1] * R_m[2, 1],
             R_pred[0, 1] * R_m[0, 2] + R_pred[1, 1] * R_m[1, 2] + R_pred[2, 1] * R_m[2, 2],
             R_pred[0, 2] * R_m[0, 0] + R_pred[1, 2] * R_m[1, 0] + R_pred[2, 2] * R_m[2, 0],
             R_pred[0, 2] * R_m[0, 1] + R_pred[1, 2] * R_m[1, 1] + R_pred[2, 2] * R_m[2, 1],
             R_pred[0, 2] * R_m[0, 2] + R_pred[1, 2] * R_m[1, 2] + R_pred[2, 2] * R_m[2, 2])
        _, r = angle_log_nb(e)
        _scalar_update_nb(P, delta, np.int64(0), r, k.var[3])
    if ok[4]:
        r = (w_m[0] - w_pred[0] - delta[0, 1], w_m[1] - w_pred[1] - delta[1, 1], w_m[2] - w_pred[2] - delta[2, 1])
        _scalar_update_nb(P, delta, np.int64(1), r, k.var[4])
    for i in range(3):
        for j in range(3):
            s.P_r[i, j] = P[i, j]
    exp_so3_nb(delta[0, 0], delta[1, 0], delta[2, 0], E)
    _matmul3_nb(R_pred, E, M)
    _orthonormal_nb(M, s.R)
    for i in range(3):
        s.w[i] = w_pred[i] + delta[i, 1]
        s.alpha_d[i] = s.alpha_d[i] + delta[i, 2]
    # translation: predict with the thrust acceleration, linear over the step
    u = (T / k.mass * s.R[0, 2], T / k.mass * s.R[1, 2], T / k.mass * s.R[2, 2] - k.g)
    p_pred, v_pred = s.work_v[0, :3], s.work_v[1, :3]
    for i in range(3):
        p_pred[i] = s.p[i] + dt * s.v[i] + dt * dt * (s.u_prev[i] / 3.0 + u[i] / 6.0 + 0.5 * s.d[i])
        v_pred[i] = s.v[i] + dt * (0.5 * (s.u_prev[i] + u[i]) + s.d[i])
    _predict_cov_nb(k.F, s.P_t, k.Q_t, P, FP)
    fill(delta, 0.0)
    if ok[0]:
        r = (p_m[0] - p_pred[0], p_m[1] - p_pred[1], p_m[2] - p_pred[2])
        _scalar_update_nb(P, delta, np.int64(0), r, k.var[0])
    if ok[1]:
        r = (v_m[0] - (v_pred[0] + delta[0, 1]), v_m[1] - (v_pred[1] + delta[1, 1]),
             v_m[2] - (v_pred[2] + delta[2, 1]))
        _scalar_update_nb(P, delta, np.int64(1), r, k.var[1])
    # the measured acceleration is that of accel_lag steps ago: the ring's oldest row
    L = s.u_hist.shape[0]
    head = (int(s.u_head[0]) + 1) % L
    for i in range(3):
        s.u_hist[head, i] = u[i]
    s.u_head[0] = head
    old = (head + 1) % L
    if ok[2] and k.use_accel:
        r = (a_m[0] - s.u_hist[old, 0] - (s.d[0] + delta[0, 2]), a_m[1] - s.u_hist[old, 1] - (s.d[1] + delta[1, 2]),
             a_m[2] - s.u_hist[old, 2] - (s.d[2] + delta[2, 2]))
        _scalar_update_nb(P, delta, np.int64(2), r, k.var[2])
    for i in range(3):
        for j in range(3):
            s.P_t[i, j] = P[i, j]
        s.p[i] = p_pred[i] + delta[i, 0]
        s.v[i] = v_pred[i] + delta[i, 1]
        s.d[i] = s.d[i] + delta[i, 2]
    _split_nb((u[0], u[1], u[2] + k.g), k, s)
    for i in range(3):
        s.u_prev[i] = u[i]
        s.tau_prev[i] = wr[i]
    s.t_last[0] = t


@njit(**NB)
def _split_nb(u_T, k, s):
    """StateEstimator._split in place."""
    P = s.P_s
    for i in range(4):
        P[i, i] += k.split_q[i]
    x, Ph, K = s.work_v[2], s.work_v[3], s.work_v[4]
    x[0] = s.eta[0]
    for i in range(3):
        x[1 + i] = s.b[i]
    for i in range(3):
        # h = (u_T[i], e_i): P h, h' P h, the gain and the update, in numpy's summation order
        for r in range(4):
            Ph[r] = P[r, 0] * u_T[i] + P[r, 1 + i]
        hPh = u_T[i] * Ph[0] + Ph[1 + i]
        hx = u_T[i] * x[0] + x[1 + i]
        S = hPh + k.split_r
        for r in range(4):
            K[r] = Ph[r] / S
        innov = s.d[i] - hx
        for r in range(4):
            x[r] = x[r] + K[r] * innov
        for r in range(4):
            for c in range(4):
                P[r, c] = P[r, c] - K[r] * Ph[c]
    for r in range(4):
        for c in range(r + 1, 4):
            m = 0.5 * (P[r, c] + P[c, r])
            P[r, c] = m
            P[c, r] = m
    eta_c = pymin(pymax(x[0], -k.scale_limit), k.scale_limit)
    if eta_c != x[0]:   # projected onto the bound, b along with it (StateEstimator._split)
        step = (eta_c - x[0]) / P[0, 0]
        for r in range(1, 4):
            x[r] = x[r] + P[r, 0] * step
    s.eta[0] = eta_c
    for i in range(3):
        s.b[i] = x[1 + i]
