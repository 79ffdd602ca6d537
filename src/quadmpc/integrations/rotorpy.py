"""quadmpc in RotorPy and RotorPy on quadmpc's references: both ways.

* :class:`RotorPyController`: quadmpc's controllers behind RotorPy's controller interface.
* :func:`as_rotorpy_trajectory`: any quadmpc position reference (Eqs. 44-47's position
  references, CSV waypoints, paths) behind RotorPy's trajectory interface, so RotorPy's own
  controllers fly the paper's references in RotorPy's world.

RotorPy (spencerfolk/rotorpy) calls ``controller.update(t, state, flat_output)`` once per
simulation step and reads a command dictionary back. :class:`RotorPyController` answers
that call with the paper's cascade (Fig. 2): the LMPC of Sec. 3.1 at 20 Hz, the attitude
law of Sec. 3.2, allocation (Sec. 3.4) and the motor lead at every RotorPy step.

RotorPy's ``update`` gives the flat outputs at ``t`` only, while the MPC tracks positions
over its whole horizon (2.5 s with Table 2's N = 50, Ts = 0.05 s). Pass RotorPy's
trajectory object (``trajectory=traj``) and the horizon is sampled from it; without one
the horizon is extrapolated from the current flat outputs, which costs tracking accuracy
(docs/design/rotorpy.md "Horizon: the trajectory object, or extrapolation" gives the measured cost).

This module does not import RotorPy: it reads RotorPy's dictionaries and calls the
trajectory's ``update(t)``. Install the extra (``pip install 'quadmpc[rotorpy]'``) to
have RotorPy to fly in. Conventions on RotorPy's side: quaternions are scalar-last
``[i, j, k, w]``, rotor speeds rad/s, body rates in the body frame, world z up.
"""
from __future__ import annotations

import math

import numpy as np

from ..control.registry import make_controller
from ..interfaces import Measurement
from ..references import Reference, ReferenceSample
from ..so3 import quat_to_rot, rot_to_quat
from ..vehicle import G, RAD_S_TO_RPM, vehicle_from_rotorpy

__all__ = ["RotorPyController", "TrajectoryReference", "FlatOutputExtrapolation", "RotorPyTrajectory",
           "as_rotorpy_trajectory", "measurement_from_rotorpy", "rotorpy_estimator", "DEFAULT_SIM_RATE",
           "COMMAND_KEYS", "FLAT_OUTPUT_KEYS", "ROTORPY_NOISE_SHARE"]

DEFAULT_SIM_RATE = 100.0
"""RotorPy's ``Environment(sim_rate=100)`` default, Hz: the step ``dt`` assumed when none is given."""

COMMAND_KEYS = ("cmd_motor_speeds", "cmd_motor_thrusts", "cmd_thrust", "cmd_moment", "cmd_q",
                "cmd_w", "cmd_v", "cmd_acc")
"""The keys of :meth:`RotorPyController.update`'s dictionary: those of RotorPy's own
``SE3Control``, so every control abstraction of RotorPy's ``Multirotor`` and its
plotting and CSV export find what they read."""

FLAT_OUTPUT_KEYS = ("x", "x_dot", "x_ddot", "x_dddot", "x_ddddot", "yaw", "yaw_dot", "yaw_ddot")
"""The keys of RotorPy's flat-output dict (``rotorpy.trajectories.traj_template``): position
and its derivatives up to snap (m, m/s ... m/s^4, world frame, z up), yaw and its first two
derivatives (rad, rad/s, rad/s^2)."""

_STEP_RTOL = 1e-6  # relative slack on RotorPy's step (it accumulates t += t_step)
_E3 = np.array([0.0, 0.0, 1.0])


def _flat_sample(t, flat):
    """A :class:`ReferenceSample` from a RotorPy flat-output dict (``yaw_ddot`` may be absent)."""
    vec = lambda k: np.asarray(flat[k], dtype=float).reshape(3)  # noqa: E731
    return ReferenceSample(t=float(t), p=vec("x"), v=vec("x_dot"), a=vec("x_ddot"), j=vec("x_dddot"),
                           s=vec("x_ddddot"), yaw=float(flat["yaw"]),
                           yaw_rate=float(flat.get("yaw_dot", 0.0)),
                           yaw_acc=float(flat.get("yaw_ddot", 0.0)))


class TrajectoryReference(Reference):
    """A RotorPy trajectory object (anything with ``update(t) -> flat-output dict``) as our reference.

    Parameters
    ----------
    trajectory : object
        E.g. ``rotorpy.trajectories.circular_traj.ThreeDCircularTraj``; ``update`` is called
        once per time (RotorPy's trajectories are not vectorised).
    """

    duration = math.inf

    def __init__(self, trajectory):
        if not callable(getattr(trajectory, "update", None)):
            raise TypeError(f"trajectory: expected an object with update(t), got {type(trajectory).__name__}")
        self.trajectory = trajectory

    def sample(self, t):
        return _flat_sample(t, self.trajectory.update(float(t)))

    def positions(self, ts):
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        return np.array([np.asarray(self.trajectory.update(float(t))["x"], dtype=float).reshape(3)
                         for t in ts]).reshape(len(ts), 3)

    def yaws(self, ts):
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        return np.array([float(self.trajectory.update(float(t))["yaw"]) for t in ts])


class RotorPyTrajectory:
    """A quadmpc position reference with RotorPy's trajectory interface.

    ``update(t)`` returns RotorPy's flat-output dict (:data:`FLAT_OUTPUT_KEYS`) from the
    reference's exact derivatives: ``x`` ... ``x_ddddot`` are ``p, v, a, j, s`` of
    :class:`~quadmpc.references.ReferenceSample`, ``yaw, yaw_dot, yaw_ddot`` its ``yaw,
    yaw_rate, yaw_acc``. Both use the world frame with z up, metres, seconds and radians, so
    nothing is converted.

    RotorPy asks for ``update(numpy.inf)`` to learn where a flight ends (its default exit
    waits for hover there): that is answered with the reference's state at ``duration``,
    position and yaw, at rest. Every finite ``t`` is the reference's own sample, also beyond
    ``duration`` (closed forms go on, waypoints and paths hold their last point).

    Parameters
    ----------
    reference : Reference
        A position reference (``sample(t)`` returns a ReferenceSample), e.g.
        ``LemniscateReference()`` (Eq. 46), ``load_waypoints_csv(...)`` or ``path_reference(...)``.

    Raises
    ------
    TypeError
        If ``reference`` is not a position reference (the attitude test of Eq. 44 has no
        position to fly).
    """

    def __init__(self, reference):
        sample = getattr(reference, "sample", None)
        if not callable(sample) or not isinstance(sample(0.0), ReferenceSample):
            raise TypeError(f"as_rotorpy_trajectory: expected a position reference (sample(t) -> ReferenceSample), "
                            f"got {type(reference).__name__}")
        self.reference = reference
        self.duration = float(getattr(reference, "duration", math.inf))

    def update(self, t):
        """RotorPy's flat outputs at ``t`` (s); see :data:`FLAT_OUTPUT_KEYS`."""
        t = float(t)
        if not math.isfinite(t):
            if not math.isfinite(self.duration):
                raise ValueError("RotorPyTrajectory: the reference has no end (duration inf); "
                                 "run RotorPy's Environment with terminate=False")
            end = self.reference.sample(self.duration)
            zero = np.zeros(3)
            return {"x": np.array(end.p, dtype=float), "x_dot": zero.copy(), "x_ddot": zero.copy(),
                    "x_dddot": zero.copy(), "x_ddddot": zero.copy(), "yaw": float(end.yaw),
                    "yaw_dot": 0.0, "yaw_ddot": 0.0}
        s = self.reference.sample(t)
        return {"x": np.array(s.p, dtype=float), "x_dot": np.array(s.v, dtype=float),
                "x_ddot": np.array(s.a, dtype=float), "x_dddot": np.array(s.j, dtype=float),
                "x_ddddot": np.array(s.s, dtype=float), "yaw": float(s.yaw),
                "yaw_dot": float(s.yaw_rate), "yaw_ddot": float(s.yaw_acc)}


def as_rotorpy_trajectory(reference):
    """``reference`` (any quadmpc position reference) as a RotorPy trajectory object.

    Give the result to RotorPy's ``Environment(trajectory=...)``; its ``update(t)`` returns
    RotorPy's flat-output dict. See :class:`RotorPyTrajectory`.
    """
    return RotorPyTrajectory(reference)


class FlatOutputExtrapolation(Reference):
    """The flat outputs of one instant continued as a Taylor polynomial in time.

    The fallback when RotorPy's trajectory object is not at hand: with the sample of time
    ``t0`` (position up to snap, yaw up to its second derivative)::

        p(t0 + tau) = sum_{k <= order} p^(k)(t0) tau^k / k!      for tau <= horizon
        p(t0 + tau) = p(t0 + horizon)                            beyond (held)

    and yaw likewise up to second order (at most ``order``). The hold can stop the
    polynomial from running away over a long horizon; on RotorPy's circle and Lissajous
    curves holding cost more than it saved, so :class:`RotorPyController` follows the
    cubic over the whole MPC horizon (docs/design/rotorpy.md "Horizon: the trajectory object, or extrapolation" has the measurements).

    Parameters
    ----------
    order : int
        Highest derivative used, 0 (hold the position) ... 4 (up to snap).
    horizon : float
        Length over which the polynomial is followed, s (2.5 s: Table 2's N Ts).
    """

    duration = math.inf

    def __init__(self, order=3, horizon=2.5):
        if order not in (0, 1, 2, 3, 4):
            raise ValueError(f"extrapolation order: expected 0 ... 4, got {order!r}")
        if not (math.isfinite(horizon) and horizon >= 0):
            raise ValueError(f"extrapolation horizon: must be a finite number >= 0 s, got {horizon}")
        self.order, self.horizon = int(order), float(horizon)
        self._s = None

    def set(self, sample):
        """Take ``sample`` (a :class:`ReferenceSample`) as the expansion point."""
        self._s = sample

    def _expansion(self):
        if self._s is None:
            raise RuntimeError("FlatOutputExtrapolation: no flat output given yet (call set first)")
        s = self._s
        pos = [s.p, s.v, s.a, s.j, s.s][:self.order + 1]
        yaw = [s.yaw, s.yaw_rate, s.yaw_acc][:min(self.order, 2) + 1]
        return s.t, pos, yaw

    def _tau(self, t0, ts):
        return np.clip(np.asarray(ts, dtype=float) - t0, 0.0, self.horizon)

    def sample(self, t):
        t0, pos, yaw = self._expansion()
        tau = float(self._tau(t0, t))
        moving = float(t) - t0 <= self.horizon  # beyond the horizon the point is held
        p = [_taylor(pos, tau, nu) if (nu == 0 or moving) else np.zeros(3) for nu in range(5)]
        y = [_taylor(yaw, tau, nu) if (nu == 0 or moving) else 0.0 for nu in range(3)]
        return ReferenceSample(t=float(t), p=p[0], v=p[1], a=p[2], j=p[3], s=p[4],
                               yaw=float(y[0]), yaw_rate=float(y[1]), yaw_acc=float(y[2]))

    def positions(self, ts):
        t0, pos, _ = self._expansion()
        tau = self._tau(t0, np.atleast_1d(ts))[:, None]
        return _taylor([c[None, :] for c in pos], tau, 0)

    def yaws(self, ts):
        t0, _, yaw = self._expansion()
        return _taylor(yaw, self._tau(t0, np.atleast_1d(ts)), 0)


def _taylor(coeffs, tau, nu):
    """Derivative ``nu`` at ``tau`` of ``sum_k coeffs[k] tau^k / k!`` (0 for nu beyond the order)."""
    out = 0.0 * coeffs[0] * tau
    for k in range(nu, len(coeffs)):
        out = out + coeffs[k] * tau ** (k - nu) / math.factorial(k - nu)
    return out


ROTORPY_NOISE_SHARE = 1e-3
"""RotorPy's state is exact: robust's filters assume errors of 1e-3 of Table 6's amplitudes, so
they follow the measurement and estimate the disturbance from the velocity's innovation."""


def rotorpy_estimator():
    """:class:`~quadmpc.control.estimation.EstimatorSettings` for RotorPy's state: Table 6's
    amplitudes times :data:`ROTORPY_NOISE_SHARE` and the acceleration not used (RotorPy measures
    none; the measurement's acceleration is our thrust model's, which would hide every force
    the model lacks)."""
    from dataclasses import replace as _replace

    from ..control.estimation import EstimatorSettings
    from ..sensors import TABLE6, ObservationNoise
    amp = TABLE6.amplitudes() * ROTORPY_NOISE_SHARE
    return _replace(EstimatorSettings(), noise=ObservationNoise(*amp), use_acceleration=False)


def measurement_from_rotorpy(t, state, vehicle, v_prev=None, dt=None, kinematic=False):
    """Our :class:`~quadmpc.interfaces.Measurement` from a RotorPy state dict.

    ``q`` is RotorPy's scalar-last ``[i, j, k, w]``, turned into our ``[w, x, y, z]``.
    RotorPy passes no acceleration: with ``rotor_speeds`` in the state it is the thrust
    model's, ``a = k_f sum(omega_i^2) R z_b / m - g z_w`` (RotorPy's aerodynamic forces
    left out); without them, or with ``kinematic`` once a previous velocity is known, the
    difference of the velocity over the last step (the mean acceleration over it, every force
    in it, as an accelerometer would see; zero at the first call without rotor speeds).
    """
    x = np.asarray(state["x"], dtype=float).reshape(3)
    v = np.asarray(state["v"], dtype=float).reshape(3)
    qi, qj, qk, qw = np.asarray(state["q"], dtype=float).reshape(4)
    q = np.array([qw, qi, qj, qk])
    R = quat_to_rot(q / np.linalg.norm(q))
    w = np.asarray(state["w"], dtype=float).reshape(3)
    if kinematic and v_prev is not None and dt:
        a = (v - v_prev) / dt
    elif "rotor_speeds" in state:
        rpm = np.asarray(state["rotor_speeds"], dtype=float).reshape(4) * RAD_S_TO_RPM
        thrust = float(vehicle.mixer[3] @ (rpm * rpm))
        a = thrust / vehicle.mass * R[:, 2] - G * _E3
    elif v_prev is not None and dt:
        a = (v - v_prev) / dt
    else:
        a = np.zeros(3)
    return Measurement(float(t), x, v, a, R, w)


class RotorPyController:
    """A quadmpc controller with RotorPy's controller interface.

    Parameters
    ----------
    quad_params : mapping
        RotorPy vehicle parameters (``rotorpy.vehicles.crazyflie_params.quad_params`` ...);
        our vehicle is built from them by :func:`quadmpc.vehicle.vehicle_from_rotorpy`.
    controller : str
        A name of :data:`quadmpc.control.registry.CONTROLLER_NAMES`.
    trajectory : object, optional
        RotorPy's trajectory object (``update(t)`` returns flat outputs), the same one
        given to the ``Environment``; the MPC horizon is sampled from it. Without it the
        horizon is extrapolated from the flat outputs of each call.
    dt : float, optional
        RotorPy's simulation step, s (``1 / sim_rate``). By default it is taken from the
        times RotorPy passes: the first call assumes 1 / :data:`DEFAULT_SIM_RATE`, and the
        second call's time gives the step (the controller is rebuilt for it if it differs).
        Steps that then change raise ``ValueError``.
    extrapolation_order, extrapolation_horizon : int, float
        The fallback without ``trajectory`` (:class:`FlatOutputExtrapolation`): the highest
        derivative followed (3, jerk, by default) and for how long (s) before the position
        is held (the whole MPC horizon by default, i.e. never held).
    **options
        Passed on to :func:`quadmpc.control.registry.make_controller`
        (``mpc_overrides``, ``lead``, ``accel_source``, ``motor_lead``, ``Q`` ...).

    Notes
    -----
    RotorPy calls ``update`` at every step, starting at ``t = 0``; a controller with a slow
    part (the MPC) plans at the first step of every plan period (0.05 s, 20 Hz) and the
    attitude law runs at every step. A call at ``t`` not later than the previous one starts
    a new flight (reset). The motors' predicted speeds start from the state's
    ``rotor_speeds`` where given; afterwards the motor lead predicts them from its own
    commands, as it does in quadmpc (no motor-speed sensor is assumed).

    Use it with the ``Multirotor``'s default control abstraction ``'cmd_motor_speeds'``;
    the other keys of the command (:data:`COMMAND_KEYS`) are the cascade's desired values,
    for RotorPy's logs and its other abstractions.
    """

    def __init__(self, quad_params, controller="proposed", trajectory=None, dt=None,
                 extrapolation_order=3, extrapolation_horizon=None, **options):
        if "dt_attitude" in options:
            raise TypeError("RotorPyController: pass RotorPy's step as dt, not dt_attitude")
        self.quad_params = quad_params
        self.vehicle = vehicle_from_rotorpy(quad_params, name=str(quad_params.get("name", "rotorpy")))
        if dt is not None and not (math.isfinite(float(dt)) and float(dt) > 0):
            raise ValueError(f"dt: must be a positive number of seconds, got {dt}")
        self.fixed_dt = dt is not None
        self._controller_name, self._options = controller, options
        self._extrapolation_settings = (extrapolation_order, extrapolation_horizon)
        self.trajectory = trajectory
        self._build(1.0 / DEFAULT_SIM_RATE if dt is None else float(dt))
        self.reset()

    def _build(self, dt):
        """The inner controller and the horizon reference for the step ``dt``."""
        self.dt = float(dt)
        options = dict(self._options)
        if self._controller_name in ("robust", "nmpc-offset"):
            # RotorPy's state is exact and has no acceleration (the measurement's is our thrust
            # model's): robust's filters get that sensor model (docs/design/robust.md "State estimation and its noise")
            options.setdefault("estimator", rotorpy_estimator())
        self.controller = make_controller(self._controller_name, self.vehicle, dt_attitude=self.dt, **options)
        self.name = self.controller.name
        self.plan_period = getattr(self.controller, "plan_period", None)
        self.k_eta = float(self.quad_params["k_eta"])
        if isinstance(self.trajectory, RotorPyTrajectory):
            # a quadmpc reference behind RotorPy's interface: the MPC reads it directly
            self.reference = self.trajectory.reference
            self._extrapolation = None
        elif self.trajectory is not None:
            self.reference = TrajectoryReference(self.trajectory)
            self._extrapolation = None
        else:
            order, horizon = self._extrapolation_settings
            if horizon is None:
                st = getattr(getattr(self.controller, "mpc", None), "settings", None)
                horizon = st.N * st.Ts if st is not None else 2.5
            self._extrapolation = FlatOutputExtrapolation(order, horizon)
            self.reference = self._extrapolation

    def reset(self):
        """Forget the flight: the MPC's plan and warm start, the motor prediction, the clock."""
        self.controller.reset()
        self._t_prev = None
        self._v_prev = None
        self._plan_index = None
        self._step_known = self.fixed_dt
        self.last_command = None
        self.n_plans = 0

    def _check_step(self, t):
        """True if ``t`` starts a new flight; learns or checks the step."""
        if self._t_prev is None or t <= self._t_prev:
            return True
        step = t - self._t_prev
        if abs(step - self.dt) <= _STEP_RTOL * self.dt + 1e-12:
            self._step_known = True
            return False
        if self._step_known:
            raise ValueError(f"RotorPyController: RotorPy stepped {step:.6g} s after steps of dt = {self.dt:.6g} s; "
                             "the controller needs regular steps (one sim_rate for the whole flight)")
        # the second call gives RotorPy's step: rebuild for it, keeping the motor prediction
        rpm, rate = self.controller.motors.rpm.copy(), self.controller.motors.rate.copy()
        self._build(step)
        self.controller.reset()
        self.controller.motors.rpm[:], self.controller.motors.rate[:] = rpm, rate
        self._plan_index = None
        self._step_known = True
        return False

    def update(self, t, state, flat_output):
        """RotorPy's controller call: the command for the step from ``t``.

        Parameters
        ----------
        t : float, s
        state : dict
            RotorPy's state (``x``, ``v``, ``q`` as [i, j, k, w], ``w``, ``rotor_speeds``
            in rad/s ...), true or from its motion capture.
        flat_output : dict
            RotorPy's flat outputs at ``t`` (``x``, ``x_dot`` ... ``x_ddddot``, ``yaw``,
            ``yaw_dot``, ``yaw_ddot``).

        Returns
        -------
        dict
            :data:`COMMAND_KEYS`: ``cmd_motor_speeds`` (rad/s), ``cmd_motor_thrusts`` (N,
            what those speeds give), ``cmd_thrust`` (N), ``cmd_moment`` (N m, body),
            ``cmd_q`` ([i, j, k, w]), ``cmd_w`` (rad/s, body), ``cmd_v`` (m/s, world) and
            ``cmd_acc`` (m/s^2, world, the mass-normalised thrust vector).
        """
        t = float(t)
        if self._check_step(t):
            self.reset()
            if "rotor_speeds" in state:
                self.controller.motors.reset(
                    np.asarray(state["rotor_speeds"], dtype=float).reshape(4) * RAD_S_TO_RPM)
        meas = measurement_from_rotorpy(t, state, self.vehicle, self._v_prev, self.dt,
                                        kinematic=bool(getattr(self.controller, "reads_acceleration", False)))
        if self._extrapolation is not None:
            self._extrapolation.set(_flat_sample(t, flat_output))
        if self.plan_period is not None:
            k = math.floor(t / self.plan_period + _STEP_RTOL)
            if k != self._plan_index:
                self.controller.plan(t, meas, self.reference)
                self._plan_index = k
                self.n_plans += 1
        cmd = self.controller.update(t, meas, self.reference)
        if not np.all(np.isfinite(cmd.rpm)):
            raise FloatingPointError(f"RotorPyController: non-finite motor command at t={t:.3f} s")
        self._t_prev, self._v_prev = t, meas.v_W
        self.last_command = cmd
        omega = cmd.rpm / RAD_S_TO_RPM
        qw, qx, qy, qz = rot_to_quat(cmd.R_WB_des)
        return {
            "cmd_motor_speeds": omega,
            "cmd_motor_thrusts": self.k_eta * omega * omega,
            "cmd_thrust": float(cmd.thrust),
            "cmd_moment": np.array(cmd.torque_B, dtype=float),
            "cmd_q": np.array([qx, qy, qz, qw]),
            "cmd_w": np.array(cmd.w_B_des, dtype=float),
            "cmd_v": np.array(cmd.v_W_des, dtype=float),
            "cmd_acc": np.asarray(cmd.a_W_des, dtype=float) + G * _E3,
        }
