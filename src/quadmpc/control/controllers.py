"""The paper's cascade (Fig. 2) behind the :class:`~quadmpc.interfaces.Controller` interface.

* :class:`MPCController`: LMPC on snap (Sec. 3.1) -> flatness (Sec. 3.3) -> Eq. (27)
  with K_R (Sec. 3.2) -> allocation (Sec. 3.4) -> motor-lag compensation; ``proposed``,
  ``proposed-tuned`` and ``paper-literal`` of the registry (:mod:`.registry`).
* :class:`AttitudeOnlyController`: the attitude-only test of Sec. 4.1 (Eq. 44 scenarios).
* :class:`MotorLead`: the motor-lag compensation every cascade ends with.

Each controller has a readable Python path (``compiled=False``) and a compiled step
(:meth:`MPCController.compiled_step`, a numba kernel with named-tuple constants and state
arrays, :class:`~quadmpc.interfaces.CompiledStep`) that every loop drives the same way;
the tests compare the two. Both paths keep their state in the same arrays
(:class:`CascadeState`), so either can continue the other.

Motor response (docs/design/allocation-and-motors.md "Motor lag"): the motors follow
omega' = k_m (omega_cmd - omega) with k_m = 10 1/s, a 0.1 s lag. No motor-speed sensor
is assumed: :class:`MotorLead` predicts the speeds from its own commands with the same
first-order model and commands the speed that brings the predicted speed to the
allocated one by the end of the attitude step.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, typeof

from .._nbvec import NB, NB_LOOP, argument_layout, npclip, set4, vec3, write3, write_cols
from ..interfaces import (KERNEL_ALLOCATION, KERNEL_NONFINITE, KERNEL_OK, MPC_FAILURES, PLAN_NONFINITE_BASE, SATURATED,
                          SOLVE_MS, SOLVER_OK, THRUST, Command, CompiledStep, ControllerError, command_buffers,
                          measurement_buffers, run_compiled_step)
from ..vehicle import G
from .allocation import Allocator, AllocatorArrays, allocate_core
from .attitude import PROPOSED_GAINS, AttitudeLaw, torque_core
from .flatness import FlatParams, FlatState, flat_core, flat_params, flat_to_attitude, flat_to_attitude_transported
from .guard import GuardParams, GuardSettings, GuardState, MeasurementGuard, guard_nb, guard_responses
from .mpc import LinearMPC, MPCSettings
from .mpc.compiled_solve import SOLVE_OK, MPCConstants, MPCSolveState, reset_mpc_nb, solve_mpc_nb
from .mpc.plan import plan_core, plan_eval

__all__ = ["MotorLead", "LeadParams", "CascadeState", "MPCStepConstants", "MPCPlanConstants", "MPCPlanState",
           "AttitudeOnlyController", "MPCController", "mpc_step", "mpc_plan", "finish_nb"]

_E3 = np.array([0.0, 0.0, 1.0])
HAVE_PREV = 0
"""Slot of :attr:`CascadeState.flags`: 1 once flatness has given a desired y_b (``y_prev``)."""


class LeadParams(NamedTuple):
    """MotorLead constants: ``decay`` = exp(-k_m dt), ``enabled``, motor limits ``omega_min``,
    ``omega_max`` (RPM), the step ``dt`` (s) and ``reachable`` (allocate within the speeds
    reachable by the next step)."""

    decay: float
    enabled: bool
    omega_min: float
    omega_max: float
    dt: float
    reachable: bool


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
    motor's command on its own instead adds a torque nobody asked for (docs/design/allocation-and-motors.md
    "Motor lag").

    ``rpm`` (predicted speeds, RPM) and ``rate`` (their rates, RPM/s) are updated in place,
    so a compiled step that holds them sees the same state.
    """

    def __init__(self, vehicle, dt, enabled=True, reachable_allocation=False):
        self.vehicle, self.dt, self.enabled = vehicle, float(dt), enabled
        self.reachable_allocation = bool(reachable_allocation)
        self.decay = math.exp(-vehicle.k_m * self.dt)
        self.rpm, self.rate = np.empty(4), np.empty(4)
        self.params = LeadParams(float(self.decay), bool(enabled), float(vehicle.omega_min),
                                 float(vehicle.omega_max), float(self.dt), self.reachable_allocation)
        self.reset()

    def reset(self, rpm=None):
        self.rpm[:] = self.vehicle.hover_rpm if rpm is None else np.asarray(rpm, float)
        self.rate[:] = 0.0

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
        self.rate[:] = (new - self.rpm) / self.dt
        self.rpm[:] = new
        return cmd


class CascadeState(NamedTuple):
    """What a cascade carries from one attitude step to the next, as arrays (both paths).

    Attributes
    ----------
    y_prev : (3,) the last desired y_b (flatness's branch continuity, heading transport)
    flags : (1,) slot :data:`HAVE_PREV`: 1 once ``y_prev`` holds a value
    rpm_pred, rpm_rate : (4,) the motor lead's predicted speeds (RPM) and rates (RPM/s)
    plan_t : (2,) the plan's t0 and Ts, s
    plan_states : (N+1, 3, 4) [p, v, a, j] per sample and axis (``Plan.states()``)
    plan_snaps : (N, 3) snap per interval and axis, m/s^4
    info : (3,) solver_ok (0/1), solve_ms, mpc_failures of the last plan
    guard : GuardState, the measurement guard's (:mod:`.guard`)
    """

    y_prev: np.ndarray
    flags: np.ndarray
    rpm_pred: np.ndarray
    rpm_rate: np.ndarray
    plan_t: np.ndarray
    plan_states: np.ndarray
    plan_snaps: np.ndarray
    info: np.ndarray
    guard: GuardState


def _cascade_state(motors, guard, N=1):
    return CascadeState(np.zeros(3), np.zeros(1), motors.rpm, motors.rate, np.array([0.0, 1.0]),
                        np.zeros((N + 1, 3, 4)), np.zeros((N, 3)), np.array([1.0, np.nan, 0.0]), guard.state)


class _CascadeBase:
    """Shared tail of every cascade: flatness, an attitude law, allocation, motor lead."""

    plan_period = None
    compiled = False
    guard_settings = GuardSettings(uses=(True, True, False, True, True), motor_stop_share=0.1)
    """The measurement guard's gates and limits (docs/design/guard-and-faults.md "The guard"): the cascades with an
    MPC use the measured acceleration only at the first solve (``accel_source="plan"``); Eq. (27)
    has no integral action, so a motor missing 10 % or more of its thrust is a reason to stop."""

    def __init__(self, vehicle, attitude_law, dt_attitude=5e-3, Q=(5.0, 5.0, 5.0, 10.0),
                 motor_lead=True, reachable_allocation=False, guard=None):
        self.vehicle = vehicle
        self.attitude = attitude_law
        self.allocator = Allocator(vehicle, Q)
        self.motors = MotorLead(vehicle, dt_attitude, enabled=motor_lead,
                                reachable_allocation=reachable_allocation)
        self.dt = float(dt_attitude)
        self.guard = MeasurementGuard(vehicle, dt_attitude, guard or self.guard_settings)
        self.state = _cascade_state(self.motors, self.guard)

    def reset(self):
        self.motors.reset()
        self.guard.reset()
        self.state.y_prev[:] = 0.0
        self.state.flags[HAVE_PREV] = 0.0

    @property
    def fault_responses(self):
        """What this controller does about each kind of fault
        (:class:`~quadmpc.interfaces.FaultResponse` per (unit, type) of FAULT_KINDS)."""
        return guard_responses(self.guard.settings)

    def plan(self, t, meas, reference):
        """No slow-rate part by default."""

    @property
    def y_prev(self):
        """The last desired y_b, or None before the first flatness evaluation."""
        return self.state.y_prev.copy() if self.state.flags[HAVE_PREV] else None

    def _finish(self, meas, flat, logged=None, **diag):
        """Torque, allocation and motor lead for the desired ``flat``; ``logged`` is the
        desired state recorded in the log (at the log's time), ``flat`` by default."""
        torque = self.attitude.torque(meas.R_WB, meas.w_B, flat.R, flat.w, flat.dw)
        if not np.all(np.isfinite(torque)) or not math.isfinite(flat.thrust):
            raise ControllerError("attitude law produced a non-finite torque or thrust")
        thrust = self._allocated_thrust(torque, flat.thrust)
        bounds = self.motors.reachable() if self.motors.reachable_allocation else None
        alloc = self.allocator.solve(torque, thrust, bounds)
        rpm = self.motors.command(alloc.omega)
        logged = logged or flat
        return Command(rpm=rpm, thrust=thrust, torque_B=torque, R_WB_des=logged.R, w_B_des=logged.w,
                       dw_B_des=logged.dw, saturated=bool(alloc.saturated), **diag)

    def _allocated_thrust(self, torque, thrust):
        """The thrust (N) Eq. (43) is asked for with ``torque``: the attitude law's."""
        return thrust

    continuous_branch = False  # True where inverted flight is planned (docs/design/flatness-and-attitude.md "Flatness singularities")

    def _flat(self, a, j, s, yaw, yaw_rate, yaw_acc):
        y_prev = self.y_prev
        if self.continuous_branch and y_prev is not None:
            # acrobatic flight: the heading is transported, not held by the yaw constraint
            flat = flat_to_attitude_transported(a, j, s, self.vehicle.mass, y_prev)
        else:
            flat = flat_to_attitude(a, j, s, yaw, yaw_rate, yaw_acc, self.vehicle.mass)
        self.state.y_prev[:] = flat.R[:, 1]
        self.state.flags[HAVE_PREV] = 1.0
        return flat

    # The compiled path: a CompiledStep, called from Python in a Python loop -----------
    def _run_compiled(self, t, meas, reference):
        step = self.compiled_step()
        if getattr(self, "_bufs", None) is None:
            self._bufs = (measurement_buffers(), command_buffers())
        return run_compiled_step(step, t, meas, reference, *self._bufs)


class AttitudeOnlyController(_CascadeBase):
    """Sec. 4.1: Eq. (27) tracking an attitude reference (Eq. 44) with hover thrust.

    The thrust keeps the weight's vertical share, m g / cos(tilt) (floored at cos = 0.5),
    so the vehicle roughly holds altitude while the attitude law is tested. Python only:
    its reference is an attitude, which the compiled loops do not tabulate.
    """

    name = "proposed"

    def __init__(self, vehicle, gains=PROPOSED_GAINS, name="proposed", **kw):
        super().__init__(vehicle, AttitudeLaw(vehicle.inertia, gains), **kw)
        self.name = name

    def update(self, t, meas, reference):
        meas = self.guard(t, meas, self.motors.rpm)
        ref = reference.sample(t)
        T = self.vehicle.mass * G / max(meas.R_WB[2, 2], 0.5)
        flat = FlatState(T, 0.0, 0.0, ref.R, ref.w_B, ref.dw_B, ref.euler)
        return self._finish(meas, flat)


class MPCStepConstants(NamedTuple):
    """Constants of :func:`mpc_step`: the flatness, the attitude law, the allocator and the
    motor lead, ``lead_time`` (s) and whether inverted flight is planned."""

    flat: FlatParams
    law: tuple
    alloc: AllocatorArrays
    lead: LeadParams
    lead_time: float
    continuous_branch: bool
    guard: GuardParams


class MPCController(_CascadeBase):
    """The paper's controller (Fig. 2): LMPC at the position rate, the rest at 200 Hz.

    The MPC's initial state is the measured p and v and, for a and j, the previous plan's
    values at the current time (``accel_source="measured"`` takes the measured a instead);
    docs/design/mpc.md "Initial state of the MPC" gives the measurements behind this choice.
    Between MPC samples the plan is evaluated exactly from its polynomial.

    ``compiled`` (default) runs the attitude-rate chain as the compiled step of
    :meth:`compiled_step` also in a Python loop; ``compiled=False`` runs the readable numpy
    chain. ``compiled_plan`` (default) hands compiled loops :meth:`plan` compiled too
    (:func:`mpc_plan`, where the MPC's settings allow it: :meth:`LinearMPC.compiled_solver`);
    ``compiled_plan=False`` has them call :meth:`plan`, the readable reference, back. Subclasses change the attitude law (``mpc-pid``) or add an observer
    (``proposed-dob``) and give their own kernel.
    """

    def __init__(self, vehicle, mpc_settings=MPCSettings(), attitude_law=None, name="proposed",
                 dt_attitude=5e-3, lead=False, accel_source="plan", compiled=True, compiled_plan=True, **kw):
        law = attitude_law if attitude_law is not None else AttitudeLaw(vehicle.inertia, PROPOSED_GAINS)
        super().__init__(vehicle, law, dt_attitude=dt_attitude, **kw)
        self.mpc = LinearMPC(vehicle, mpc_settings)
        self.plan_period = float(mpc_settings.Ts)
        self.continuous_branch = mpc_settings.inverted
        self.lead_time = dt_attitude if lead else 0.0
        if accel_source not in ("plan", "measured"):
            raise ValueError(f"accel_source: expected 'plan' or 'measured', got {accel_source!r}")
        self.accel_source = accel_source
        self.name = name
        self.plan_ = None
        self.state = _cascade_state(self.motors, self.guard, mpc_settings.N)
        self.compiled = bool(compiled)
        self.compiled_plan = bool(compiled_plan)
        self._step = None
        self._plan_parts = None
        self._reset_entry = None
        self._plan_out = tuple(np.empty(3) for _ in range(5))
        self._offsets = mpc_settings.Ts * np.arange(1, mpc_settings.N + 1)   # the horizon's sample times

    def reset(self):
        super().reset()
        self.mpc.reset()
        if self._plan_parts is not None:
            self._reset_compiled_plan()
        self.plan_ = None
        if hasattr(self.attitude, "reset"):
            self.attitude.reset()

    # The position level (both paths) ------------------------------------------------
    def _initial_accel_jerk(self, t, meas):
        """a and j of the MPC's x(k): the previous plan's at ``t`` (or the measured a),
        the measured a and zero jerk at the first solve (docs/design/mpc.md "Initial state of the MPC")."""
        if self.plan_ is None:
            return meas.a_W, np.zeros(3)
        if self.compiled:  # the same Horner forms as Plan.evaluate, compiled
            s, out = self.state, self._plan_out
            plan_eval(t, s.plan_t[0], s.plan_t[1], s.plan_states, s.plan_snaps, *out)
            a_plan, j0 = out[2].copy(), out[3].copy()
        else:
            _, _, a_plan, j0, _ = self.plan_.evaluate(t)
        return (a_plan if self.accel_source == "plan" else meas.a_W), j0

    def _horizon(self, t):
        return t + self._offsets

    def _accel_offset(self):
        """A known external acceleration for the MPC's bounds (none here; the observer's)."""
        return None

    def plan(self, t, meas, reference):
        meas = self.guard(t, meas, self.motors.rpm)   # the same decision as the attitude step's at t
        a0, j0 = self._initial_accel_jerk(t, meas)
        self.plan_ = self.mpc.solve(t, meas.p_W, meas.v_W, a0, j0, reference.positions(self._horizon(t)),
                                    self.motors.rpm, self.motors.rate, accel_offset=self._accel_offset())
        self._store_plan(self.plan_)

    def _store_plan(self, plan):
        """The plan into the state arrays the compiled step reads."""
        s = self.state
        s.plan_t[0], s.plan_t[1] = plan.t0, plan.Ts
        s.plan_states[:] = plan._states
        s.plan_snaps[:] = plan.snaps
        s.info[0], s.info[1], s.info[2] = plan.status == "solved", 1e3 * plan.solve_time, self.mpc.n_failures

    # The attitude level ------------------------------------------------------------
    def update(self, t, meas, reference):
        if self.compiled:
            return self._run_compiled(t, meas, reference)
        return self._update_python(t, meas, reference)

    def _update_python(self, t, meas, reference, accel_offset=0.0, jerk_offset=0.0):
        """The attitude-rate chain in numpy; the offsets are subtracted from the plan's
        acceleration and jerk before flatness (``proposed-dob``: f_hat / m and its rate)."""
        # With lead=True the loops below the MPC aim at the plan one attitude step ahead, when
        # the motor lead reaches the allocated speeds (docs/design/allocation-and-motors.md "Motor lag": off by default).
        meas = self.guard(t, meas, self.motors.rpm)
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
        return self._finish(meas, flat, logged, p_W_des=p, v_W_des=v, a_W_des=a,
                            solver_ok=self.plan_.status == "solved",
                            solve_ms=1e3 * self.plan_.solve_time, mpc_failures=self.mpc.n_failures)

    # The compiled step -------------------------------------------------------------
    def _kernel(self):
        return mpc_step

    def _constants(self):
        return MPCStepConstants(flat_params(self.vehicle.mass), self.attitude.params, self.allocator.arrays,
                                self.motors.params, float(self.lead_time), bool(self.continuous_branch),
                                self.guard.params)

    def compiled_step(self):
        """The :class:`~quadmpc.interfaces.CompiledStep` of this controller (built once)."""
        if self._step is None:
            st = self.mpc.settings
            self._step = CompiledStep(self._kernel(), self._constants(), self.state, self.plan,
                                      self.plan_period, self.dt, float(self.lead_time),
                                      st.Ts * np.arange(1, st.N + 1), **self._plan_fields())
        return self._step

    def _plan_fields(self):
        """The compiled plan's fields of a :class:`~quadmpc.interfaces.CompiledStep` (none where
        :meth:`_compiled_plan` gives none)."""
        parts = self._compiled_plan()
        if parts is None:
            return {}
        return dict(plan_kernel=mpc_plan, plan_consts=parts[0], plan_state=parts[1], after=self._after_compiled_plans)

    def _compiled_plan(self):
        """(MPCPlanConstants, MPCPlanState) of :func:`mpc_plan`, or None where :meth:`plan` is not
        this class's (a subclass that changes the plan) or the MPC's settings are not covered."""
        if not self.compiled_plan or not self.compiled:
            return None
        cls = type(self)
        for name in ("plan", "_initial_accel_jerk", "_horizon", "_store_plan"):
            if getattr(cls, name) is not getattr(MPCController, name):
                return None
        if (cls._accel_offset is not MPCController._accel_offset
                and cls._compiled_offset is MPCController._compiled_offset):
            return None    # an offset the compiled plan cannot read
        if self.mpc.settings.cost != "increment":
            return None    # the feed-forward cost needs the reference's derivatives, which this plan does not read
        if self._plan_parts is None:
            solver = self.mpc.compiled_solver()
            if solver is None:
                return None
            k, s = solver
            offset = self._compiled_offset()
            force, mass = (np.zeros(3), 0.0) if offset is None else offset
            self._plan_parts = (MPCPlanConstants(self.guard.params, k, self.accel_source == "plan", float(mass)),
                                MPCPlanState(self.state, s, np.zeros(3), np.zeros(3), force, np.zeros(3)))
        return self._plan_parts

    def _compiled_offset(self):
        """:meth:`_accel_offset` for the compiled plan: None (no offset), or (force, mass), the
        array (3,) of a force (N, world frame) the controller's state keeps and the mass (kg) it
        is divided by."""
        return None

    def _reset_compiled_plan(self):
        """``LinearMPC.reset`` of the compiled plan's MPC (fresh DAQP workspaces), through
        reset_mpc_nb's compiled entry point (resolving the nested tuples' types at every call
        would take 3 ms)."""
        k, s = self._plan_parts[0].mpc, self._plan_parts[1].mpc
        if self._reset_entry is None:
            key = (argument_layout(k), argument_layout(s))
            entry = _RESET_ENTRY.get(key)
            if entry is None:
                sig = (typeof(k), typeof(s))
                reset_mpc_nb.compile(sig)
                entry = _RESET_ENTRY[key] = reset_mpc_nb.overloads[sig].entry_point
            self._reset_entry = entry
        if self._reset_entry(k, s) < 0:
            raise RuntimeError("DAQP setup failed for the compiled plan")

    def _after_compiled_plans(self):
        """After a flight whose plans :func:`mpc_plan` made: the MPC takes over their memory and
        ``plan_`` is the last one (its status "solved" or the number of failed axes)."""
        s = self._plan_parts[1].mpc
        failed = int(s.counts[2])
        status = "solved" if failed == 0 else f"{failed} axis solve(s) failed (compiled plan)"
        self.plan_ = self.mpc.adopt_compiled(s, float(self.state.plan_t[0]), status)


_RESET_ENTRY = {}
"""reset_mpc_nb's compiled entry points by the layout of its arguments (a campaign builds a
controller per flight; typing the nested tuples anew took 3 ms each)."""


class MPCPlanConstants(NamedTuple):
    """Constants of :func:`mpc_plan`: the guard's, the MPC's (:class:`~.mpc.compiled_solve.MPCConstants`),
    whether the MPC starts from the plan's acceleration (``accel_source="plan"``) and the mass
    (kg) the state's ``force`` is divided by for the known acceleration offset (0: none)."""

    guard: GuardParams
    mpc: MPCConstants
    accel_from_plan: bool
    offset_mass: float


class MPCPlanState(NamedTuple):
    """State of :func:`mpc_plan`: the cascade's (the same arrays as the attitude step's), the
    MPC's (:class:`~.mpc.compiled_solve.MPCSolveState`), scratch (3,) for x(k)'s a and j, the
    force (3,) of the acceleration offset (the observer's, ``proposed-dob``; zeros) and the
    offset's scratch (3,)."""

    cascade: CascadeState
    mpc: MPCSolveState
    a0: np.ndarray
    j0: np.ndarray
    force: np.ndarray
    offset: np.ndarray


# ---------------------------------------------------------------------------------------
# Compiled form (numba)
# ---------------------------------------------------------------------------------------
@njit(**NB)
def reachable_core(rpm_pred, lead):
    """MotorLead.reachable: per-motor bounds (lo, hi) on the squared speeds, RPM^2."""
    w_min, w_max, decay = lead.omega_min, lead.omega_max, lead.decay
    if not lead.enabled:
        lo2, hi2 = w_min * w_min, w_max * w_max
        return (lo2, lo2, lo2, lo2), (hi2, hi2, hi2, hi2)
    lo, hi = (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)
    for i in range(4):
        base = rpm_pred[i] * decay
        a = npclip(base + w_min * (1.0 - decay), w_min, w_max)
        b = npclip(base + w_max * (1.0 - decay), w_min, w_max)
        lo, hi = set4(lo, i, a * a), set4(hi, i, b * b)
    return lo, hi


@njit(**NB)
def lead_core(rpm_des, rpm_pred, rpm_rate, lead):
    """MotorLead.command; updates ``rpm_pred`` and ``rpm_rate`` in place, returns the command."""
    decay = lead.decay
    cmd = (0.0, 0.0, 0.0, 0.0)
    for i in range(4):
        if lead.enabled:
            ci = (rpm_des[i] - rpm_pred[i] * decay) / (1.0 - decay)
        else:
            ci = rpm_des[i]
        ci = npclip(ci, lead.omega_min, lead.omega_max)
        new = ci + (rpm_pred[i] - ci) * decay
        rpm_rate[i] = (new - rpm_pred[i]) / lead.dt
        rpm_pred[i] = new
        cmd = set4(cmd, i, ci)
    return cmd


@njit(**NB)
def finish_nb(tq, T, al, lead, rpm_pred, rpm_rate, out):
    """_CascadeBase._finish after the torque: the finite check, Eq. (43), the motor lead;
    writes ``out.rpm``, ``out.torque_B``, the thrust and the saturated flag. Returns a kernel
    code (the motor state is untouched on an error)."""
    if not (math.isfinite(tq[0]) and math.isfinite(tq[1]) and math.isfinite(tq[2]) and math.isfinite(T)):
        return KERNEL_NONFINITE
    if lead.reachable:  # the speeds the motors can reach by the next step
        lo4, hi4 = reachable_core(rpm_pred, lead)
    else:
        lo4, hi4 = (al.u_lo, al.u_lo, al.u_lo, al.u_lo), (al.u_hi, al.u_hi, al.u_hi, al.u_hi)
    omega, saturated, code = allocate_core(tq, T, al, lo4, hi4)
    if code != 0:
        return KERNEL_ALLOCATION
    cmd = lead_core(omega, rpm_pred, rpm_rate, lead)
    for i in range(4):
        out.rpm[i] = cmd[i]
    write3(out.torque_B, tq)
    out.scalars[THRUST] = T
    out.scalars[SATURATED] = 1.0 if saturated else 0.0
    return KERNEL_OK


@njit(**NB)
def desired_attitude_nb(t, ref, k, s, accel_offset, jerk_offset, out):
    """The plan at ``t`` through flatness (Sec. 3.3), offsets subtracted from a and j: writes
    the logged desired state and the plan into ``out``, updates ``y_prev``; returns what the
    attitude law aims at (T, x_b, y_b, z_b, w^d, dw^d), at ``t + lead_time`` with a lead."""
    p, v, a, j, sn = plan_core(t, s.plan_t[0], s.plan_t[1], s.plan_states, s.plan_snaps)
    f = k.flat
    a_ = (a[0] - accel_offset[0], a[1] - accel_offset[1], a[2] - accel_offset[2])
    j_ = (j[0] - jerk_offset[0], j[1] - jerk_offset[1], j[2] - jerk_offset[2])
    T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = flat_core(
        a_, j_, sn, ref.Y[0], ref.Y[1], ref.Y[2], f.mass, f.g, vec3(s.y_prev),
        k.continuous_branch and s.flags[HAVE_PREV] != 0.0, f.eps_axis, f.eps_cos, f.c_min, True)
    write_cols(out.R_WB_des, x_b, y_b, z_b)     # the logged desired state, at t
    write3(out.w_B_des, w_d)
    write3(out.dw_B_des, dw_d)
    write3(out.p_W_des, p)
    write3(out.v_W_des, v)
    write3(out.a_W_des, a)
    if k.lead_time:  # control aims ahead (lead=True)
        _, _, a, j, sn = plan_core(t + k.lead_time, s.plan_t[0], s.plan_t[1], s.plan_states, s.plan_snaps)
        a_ = (a[0] - accel_offset[0], a[1] - accel_offset[1], a[2] - accel_offset[2])
        j_ = (j[0] - jerk_offset[0], j[1] - jerk_offset[1], j[2] - jerk_offset[2])
        T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = flat_core(
            a_, j_, sn, ref.Y_lead[0], ref.Y_lead[1], ref.Y_lead[2], f.mass, f.g, y_b, k.continuous_branch,
            f.eps_axis, f.eps_cos, f.c_min, True)
    write3(s.y_prev, y_b)
    s.flags[HAVE_PREV] = 1.0
    out.scalars[SOLVER_OK] = s.info[0]
    out.scalars[SOLVE_MS] = s.info[1]
    out.scalars[MPC_FAILURES] = s.info[2]
    return T, x_b, y_b, z_b, w_d, dw_d


@njit(**NB_LOOP)
def mpc_step(t, meas, ref, k, s, out):
    """One attitude step of :class:`MPCController`: plan -> flatness -> Eq. (27) -> Eq. (43)
    -> motor lead (the :class:`~quadmpc.interfaces.CompiledStep` calling convention), after the
    measurement guard (:func:`~quadmpc.control.guard.guard_nb`)."""
    code = guard_nb(t, meas, k.guard, s.guard, s.rpm_pred, out.scalars)
    if code != KERNEL_OK:
        return code
    m = s.guard.meas
    zero = (0.0, 0.0, 0.0)
    T, x_b, y_b, z_b, w_d, dw_d = desired_attitude_nb(t, ref, k, s, zero, zero, out)
    tq = torque_core(m.R_WB, vec3(m.w_B), x_b, y_b, z_b, w_d, dw_d, k.law)
    return finish_nb(tq, T, k.alloc, k.lead, s.rpm_pred, s.rpm_rate, out)



@njit(**NB_LOOP)
def mpc_plan(t, meas, buffers, k, s):
    """:meth:`MPCController.plan` compiled (the :attr:`~quadmpc.interfaces.CompiledStep.plan_kernel`
    calling convention): the guard's measurement at ``t`` (the decision the attitude step of ``t``
    sees too), x(k) with the previous plan's a and j at ``t`` (the measured a and zero jerk at the
    first solve), :func:`~.mpc.compiled_solve.solve_mpc_nb` on ``buffers.ref_positions``, and the
    plan into the cascade's state as ``_store_plan`` writes it."""
    c = s.cascade
    code = guard_nb(t, meas, k.guard, c.guard, c.rpm_pred, buffers.scalars)
    if code != KERNEL_OK:
        return code
    m = c.guard.meas
    ms = s.mpc
    if ms.have_prev[0] != 0.0:    # _initial_accel_jerk: the plan's a and j at t
        _, _, a, j, _ = plan_core(t, c.plan_t[0], c.plan_t[1], c.plan_states, c.plan_snaps)
        for i in range(3):
            s.a0[i] = a[i] if k.accel_from_plan else m.a_W[i]
            s.j0[i] = j[i]
    else:
        for i in range(3):
            s.a0[i] = m.a_W[i]
            s.j0[i] = 0.0
    has_offset = k.offset_mass > 0.0
    if has_offset:     # _accel_offset: a known external acceleration f / m
        for i in range(3):
            s.offset[i] = s.force[i] / k.offset_mass
    bad = solve_mpc_nb(t, m.p_W, m.v_W, s.a0, s.j0, buffers.ref_positions, c.rpm_pred, c.rpm_rate, k.mpc, ms,
                       has_offset, s.offset)
    if bad != SOLVE_OK:
        return PLAN_NONFINITE_BASE + bad
    c.plan_t[0], c.plan_t[1] = t, k.mpc.Ts        # _store_plan
    N = ms.snaps.shape[0]
    for r in range(N + 1):
        for i in range(3):
            for j in range(4):
                c.plan_states[r, i, j] = ms.states[r, i, j]
    for r in range(N):
        for i in range(3):
            c.plan_snaps[r, i] = ms.snaps[r, i]
    c.info[0] = 1.0 if ms.counts[2] == 0.0 else 0.0
    c.info[1] = 1e3 * ms.solve_time[0]
    c.info[2] = ms.counts[0]
    return KERNEL_OK
