"""The controllers of quadmpc, all behind the :class:`~quadmpc.sim.Controller` interface.

* ``proposed``: LMPC on snap (Sec. 3.1) -> flatness (Sec. 3.3) -> Eq. (27) with K_R
  (Sec. 3.2) -> allocation (Sec. 3.4) -> motor-lag compensation.
* ``paper-literal``: the same with Eq. (27) exactly as printed (K_R = 1).
* ``proposed-tuned``: ``proposed`` with the MPC weights of docs/design.md "Tuned weights".
* the attitude-only controller of Sec. 4.1 (Eq. 44 scenarios).

Motor response (docs/design.md "Motor lag"): the motors follow
omega' = k_m (omega_cmd - omega) with k_m = 10 1/s, a 0.1 s lag. No motor-speed sensor
is assumed: :class:`MotorLead` predicts the speeds from its own commands with the same
first-order model and commands the speed that brings the predicted speed to the
allocated one by the end of the attitude step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..sim import Command, Controller
from ..vehicle import G
from .allocation import Allocator
from .attitude import PAPER_LITERAL_GAINS, PROPOSED_GAINS, AttitudeLaw
from .flatness import FlatState, flat_to_attitude, flat_to_attitude_transported
from ._fast import attitude_step, plan_arrays, plan_eval, step_constants
from .mpc import LinearMPC, MPCSettings

__all__ = ["MotorLead", "AttitudeOnlyController", "MPCController", "make_controller",
           "CONTROLLER_NAMES", "TUNED_MPC"]

_E3 = np.array([0.0, 0.0, 1.0])


class MotorLead:
    """Motor-lag compensation without a speed sensor.

    Over one held step of length ``dt`` the first-order motor moves as
    ``omega(t+dt) = c + (omega(t) - c) e^{-k_m dt}`` for a command ``c``. The command
    that reaches ``omega_des`` at ``t + dt`` is
    ``c = (omega_des - omega e^{-k_m dt}) / (1 - e^{-k_m dt})``, clipped to the motor
    limits; the predicted speed is advanced with the clipped command.

    With ``reachable_allocation`` (``proposed-tuned``) the allocation of Eq. (43) is solved over
    the speeds the motors can reach by ``t + dt`` (:meth:`reachable`), so the command is
    never clipped and a saturated demand keeps the wrench Eq. (43) chose; clipping each
    motor's command on its own instead adds a torque nobody asked for (docs/design.md
    "Motor lag").
    """

    def __init__(self, vehicle, dt, enabled=True, reachable_allocation=False):
        self.vehicle, self.dt, self.enabled = vehicle, float(dt), enabled
        self.reachable_allocation = bool(reachable_allocation)
        self.decay = math.exp(-vehicle.k_m * self.dt)
        self.reset()

    def reset(self, rpm=None):
        self.rpm = np.full(4, self.vehicle.hover_rpm) if rpm is None else np.array(rpm, float)
        self.rate = np.zeros(4)

    def reachable(self):
        """Squared speeds (lo, hi), RPM^2, the motors can reach by the next step from the
        predicted speeds: the commands omega_min and omega_max held for ``dt``."""
        v = self.vehicle
        if not self.enabled:
            return np.full(4, v.omega_min ** 2), np.full(4, v.omega_max ** 2)
        base = self.rpm * self.decay
        lo = np.clip(base + v.omega_min * (1.0 - self.decay), v.omega_min, v.omega_max)
        hi = np.clip(base + v.omega_max * (1.0 - self.decay), v.omega_min, v.omega_max)
        return lo * lo, hi * hi

    def command(self, rpm_des):
        v = self.vehicle
        if self.enabled:
            cmd = (rpm_des - self.rpm * self.decay) / (1.0 - self.decay)
        else:
            cmd = np.asarray(rpm_des, dtype=float)
        cmd = np.clip(cmd, v.omega_min, v.omega_max)
        new = cmd + (self.rpm - cmd) * self.decay
        self.rate = (new - self.rpm) / self.dt
        self.rpm = new
        return cmd


@dataclass(frozen=True)
class _Desired:
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    s: np.ndarray


class _CascadeBase(Controller):
    """Shared tail of every cascade: flatness, an attitude law, allocation, motor lead."""

    def __init__(self, vehicle, attitude_law, dt_attitude=5e-3, Q=(5.0, 5.0, 5.0, 10.0),
                 motor_lead=True, reachable_allocation=False):
        self.vehicle = vehicle
        self.attitude = attitude_law
        self.allocator = Allocator(vehicle, Q)
        self.motors = MotorLead(vehicle, dt_attitude, enabled=motor_lead,
                                reachable_allocation=reachable_allocation)
        self.dt = float(dt_attitude)
        self._y_prev = None

    def reset(self):
        self.motors.reset()
        self._y_prev = None

    def _finish(self, meas, flat, logged=None, **diag):
        """Torque, allocation and motor lead for the desired ``flat``; ``logged`` is the
        desired state recorded in the log (at the log's time), ``flat`` by default."""
        torque = self.attitude.torque(meas.R, meas.w, flat.R, flat.w, flat.dw)
        if not np.all(np.isfinite(torque)) or not math.isfinite(flat.thrust):
            raise FloatingPointError("attitude law produced a non-finite torque or thrust")
        bounds = self.motors.reachable() if self.motors.reachable_allocation else None
        alloc = self.allocator.solve(torque, flat.thrust, bounds)
        rpm = self.motors.command(alloc.omega)
        logged = logged or flat
        return Command(rpm=rpm, thrust=flat.thrust, torque=torque, R_des=logged.R, w_des=logged.w,
                       dw_des=logged.dw, saturated=bool(alloc.saturated), **diag)

    continuous_branch = False  # True where inverted flight is planned (docs/design.md)

    def _flat(self, a, j, s, yaw, yaw_rate, yaw_acc):
        if self.continuous_branch and self._y_prev is not None:
            # acrobatic flight: the heading is transported, not held by the yaw constraint
            flat = flat_to_attitude_transported(a, j, s, self.vehicle.mass, self._y_prev)
        else:
            flat = flat_to_attitude(a, j, s, yaw, yaw_rate, yaw_acc, self.vehicle.mass)
        self._y_prev = flat.R[:, 1].copy()
        return flat


class AttitudeOnlyController(_CascadeBase):
    """Sec. 4.1: Eq. (27) tracking an attitude reference (Eq. 44) with hover thrust.

    The thrust keeps the weight's vertical share, m g / cos(tilt) (floored at cos = 0.5),
    so the vehicle roughly holds altitude while the attitude law is tested.
    """

    def __init__(self, vehicle, gains=PROPOSED_GAINS, name="proposed", **kw):
        super().__init__(vehicle, AttitudeLaw(vehicle.inertia, gains), **kw)
        self.name = name

    def update(self, t, meas, reference):
        ref = reference.sample(t)
        T = self.vehicle.mass * G / max(meas.R[2, 2], 0.5)
        flat = FlatState(T, 0.0, 0.0, ref.R, ref.w_B, ref.dw_B, ref.euler)
        return self._finish(meas, flat)


class MPCController(_CascadeBase):
    """The paper's controller (Fig. 2): LMPC at the position rate, the rest at 200 Hz.

    The MPC's initial state is the measured p and v and, for a and j, the previous plan's
    values at the current time (``accel_source="measured"`` takes the measured a instead);
    docs/design.md "Initial state of the MPC" gives the measurements behind this choice.
    Between MPC samples the plan is evaluated exactly from its polynomial.
    """

    def __init__(self, vehicle, mpc_settings=MPCSettings(), attitude_law=None, name="proposed",
                 dt_attitude=5e-3, lead=False, accel_source="plan", compiled=True, **kw):
        law = attitude_law if attitude_law is not None else AttitudeLaw(vehicle.inertia, PROPOSED_GAINS)
        super().__init__(vehicle, law, dt_attitude=dt_attitude, **kw)
        self.mpc = LinearMPC(vehicle, mpc_settings)
        self.continuous_branch = mpc_settings.inverted
        self.lead_time = dt_attitude if lead else 0.0
        if accel_source not in ("plan", "measured"):
            raise ValueError(f"accel_source: expected 'plan' or 'measured', got {accel_source!r}")
        self.accel_source = accel_source
        self.name = name
        self.plan_ = None
        # The attitude-rate chain in one compiled call (control/_fast.py, the same numbers as
        # the Python chain to round-off) when the attitude law is Eq. (27) itself.
        self.compiled = bool(compiled) and type(self.attitude) is AttitudeLaw
        self._consts = None
        self._fast_plan, self._y_buf, self._have_prev = None, np.zeros(3), False

    def reset(self):
        super().reset()
        self.mpc.reset()
        self.plan_ = None
        self._fast_plan = None
        self._y_buf = np.zeros(3)
        self._have_prev = False
        if hasattr(self.attitude, "reset"):
            self.attitude.reset()

    def _initial_accel_jerk(self, t, meas):
        """a and j of the MPC's x(k): the previous plan's at ``t`` (or the measured a),
        the measured a and zero jerk at the first solve (docs/design.md)."""
        if self.plan_ is None:
            return meas.a, np.zeros(3)
        if self._fast_plan is not None:  # the same numbers as Plan.evaluate, compiled
            out = [np.empty(3) for _ in range(5)]
            plan_eval(t, *self._fast_plan, *out)
            a_plan, j0 = out[2], out[3]
        else:
            _, _, a_plan, j0, _ = self.plan_.evaluate(t)
        return (a_plan if self.accel_source == "plan" else meas.a), j0

    def _horizon(self, t):
        st = self.mpc.settings
        return t + st.Ts * np.arange(1, st.N + 1)

    def plan(self, t, meas, reference):
        a0, j0 = self._initial_accel_jerk(t, meas)
        self.plan_ = self.mpc.solve(t, meas.p, meas.v, a0, j0, reference.positions(self._horizon(t)),
                                    self.motors.rpm, self.motors.rate)
        if self.compiled:
            self._fast_plan = plan_arrays(self.plan_)

    def _update_compiled(self, t, meas, reference):
        if self._consts is None:
            self._consts = tuple(step_constants(self))
        ref = reference.sample(t)
        ref_e = reference.sample(t + self.lead_time) if self.lead_time else ref
        m = self.motors  # MotorLead keeps rpm and rate as float64 arrays, updated in place here
        rpm, torque, R_des = np.empty(4), np.empty(3), np.empty((3, 3))
        w_des, dw_des, p_des, v_des, a_des = (np.empty(3) for _ in range(5))
        thrust, saturated = attitude_step(
            t, meas.R, meas.w, ref.yaw, ref.yaw_rate, ref.yaw_acc, ref_e.yaw, ref_e.yaw_rate,
            ref_e.yaw_acc, *self._fast_plan, self._have_prev, self._y_buf, m.rpm, m.rate,
            rpm, torque, R_des, w_des, dw_des, p_des, v_des, a_des, *self._consts)
        self._have_prev = True
        plan = self.plan_
        return Command(rpm=rpm, thrust=thrust, torque=torque, R_des=R_des, w_des=w_des, dw_des=dw_des,
                       p_des=p_des, v_des=v_des, a_des=a_des, saturated=bool(saturated),
                       solver_ok=plan.status == "solved", solve_ms=1e3 * plan.solve_time,
                       mpc_failures=self.mpc.n_failures)

    def update(self, t, meas, reference):
        if self.compiled:
            return self._update_compiled(t, meas, reference)
        return self._update_python(t, meas, reference)

    def _update_python(self, t, meas, reference, accel_offset=0.0, jerk_offset=0.0):
        """The attitude-rate chain in Python; the offsets are subtracted from the plan's
        acceleration and jerk before flatness (``proposed-dob``: f_hat / m and its rate)."""
        # With lead=True the loops below the MPC aim at the plan one attitude step ahead, when
        # the motor lead reaches the allocated speeds (docs/design.md "Motor lag": off by default).
        p, v, a, j, s = self.plan_.evaluate(t)
        ref = reference.sample(t)
        flat = self._flat(a - accel_offset, j - jerk_offset, s, ref.yaw, ref.yaw_rate, ref.yaw_acc)
        logged = None
        if self.lead_time:  # control aims ahead; the log keeps the desired values at t
            logged = flat
            te = t + self.lead_time
            _, _, a_e, j_e, s_e = self.plan_.evaluate(te)
            ref_e = reference.sample(te)
            flat = self._flat(a_e - accel_offset, j_e - jerk_offset, s_e, ref_e.yaw, ref_e.yaw_rate,
                              ref_e.yaw_acc)
        return self._finish(meas, flat, logged, p_des=p, v_des=v, a_des=a,
                            solver_ok=self.plan_.status == "solved",
                            solve_ms=1e3 * self.plan_.solve_time, mpc_failures=self.mpc.n_failures)


TUNED_MPC = MPCSettings(g2_first=5e-6, g2=2.5e-6, thrust_fraction=0.45, rotation_share=0.25)
"""Settings of ``proposed-tuned`` (docs/design.md "Tuned weights"), which also allocates within
the motor speeds reachable by the next step (``reachable_allocation``): Table 2 with G2 scaled by
5e-4 and the acceleration box at 0.45 of the thrust, chosen by benchmarks/tune_proposed.py: of
a closed-loop grid (G2 scale x thrust fraction x rotation share) the points that keep Eq. (45)
no worse than ``proposed``, Eq. (46) 6-12 s under 1e-4 and Eq. (47) 4-8 s under 5e-3 m^2, and
that still fly vehicles 2 % and 4 % lighter or heavier, the one with the largest G2."""

CONTROLLER_NAMES = ("proposed", "proposed-tuned", "paper-literal", "mpc-pid", "pid-ff", "proposed-dob")


def make_controller(name, vehicle, mpc_overrides=None, **kw):
    """A controller by its CLI name, for the nominal ``vehicle``."""
    over = dict(mpc_overrides or {})
    if name == "proposed":
        return MPCController(vehicle, replace(MPCSettings(), **over), name=name, **kw)
    if name == "proposed-tuned":
        kw.setdefault("reachable_allocation", True)   # part of its tuning (docs/design.md)
        return MPCController(vehicle, replace(TUNED_MPC, **over), name=name, **kw)
    if name == "paper-literal":
        return MPCController(vehicle, replace(MPCSettings(), **over),
                             attitude_law=AttitudeLaw(vehicle.inertia, PAPER_LITERAL_GAINS), name=name, **kw)
    if name in ("mpc-pid", "pid-ff"):  # the baselines of Sec. 4.2 (pid.py imports this module)
        from .pid import make_mpc_pid, make_pid_ff
        factory = make_mpc_pid if name == "mpc-pid" else make_pid_ff
        return factory(vehicle, mpc_overrides=over, **kw)
    if name == "proposed-dob":  # ours, beyond the paper (issue 8)
        from .dob import DOBController
        return DOBController(vehicle, replace(MPCSettings(), **over), name=name, **kw)
    raise ValueError(f"unknown controller '{name}' (known: {', '.join(CONTROLLER_NAMES)})")
