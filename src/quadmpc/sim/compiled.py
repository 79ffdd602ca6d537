"""The closed loop of :func:`quadmpc.sim.simulate` with the attitude level compiled.

:func:`simulate_compiled` flies the same flight as the Python loop (:mod:`quadmpc.sim.loop`)
and returns the same :class:`~quadmpc.sim.FlightResult` (same log columns and rows, same
status strings, same ``wall_time`` meaning), for any controller that offers a
:class:`~quadmpc.interfaces.CompiledStep`, with the built-in sensor and the numba plant.
``simulate`` takes this path by itself (``SimConfig(fast_loop=False)`` forces the Python loop).

It knows controllers only through that protocol (never a class, never a private field). The
whole flight is one compiled call, :func:`_segment`: per attitude step the state check, the
true acceleration of Eq. (5), the measurement, at the first step of every plan period the
step's slow-rate part (the MPC at 20 Hz: its compiled ``plan_kernel`` with the previewed
positions in :class:`~quadmpc.interfaces.PlanBuffers`, so the flight calls no Python; or, for
a step without one, the Python hook ``plan``, called back through ``numba.objmode`` with that
step's :class:`~quadmpc.interfaces.Measurement`, 2 us a call), the reference row, the
controller's kernel, the motor-command check, the log row and the RK4 substeps; so the plan and
the kernel see the same measurement, as in the Python loop.
Calling back costs less than entering the compiled loop once per period did (unboxing the
constants and state: 35 us a period).

The kernel and the plan kernel are passed to :func:`_segment` as first-class functions (typed
function pointers, ``numba.types.FunctionType``), so the loop is compiled once per type of the
controller's constants and state and cached on disk, whatever the kernels; a new controller
needs no change here.

What is done beforehand so that the numbers are the Python loop's:

* observation errors: the Python loop draws ``rng.uniform(-1, 1, size=15)`` at each
  measured step from ``rng_streams(seed, 1)[0]``; here the whole flight's
  ``(n_steps + 1, 15)`` block is drawn at once from the same generator (numpy fills it from
  the same stream in C order, so row k holds step k's numbers; ``tests/test_loop.py``).
* disturbances: the Python callables are evaluated beforehand at every step's RK4 stage times
  (:meth:`Plant.disturbance_samples <quadmpc.plant.Plant.disturbance_samples>`: the same
  function, the same times); their stage-0 samples are the log's ``f_ext``, ``tau_ext``.
* the wind (on a vehicle with aerodynamics): likewise at every step's RK4 stage times
  (:meth:`Plant.winds <quadmpc.plant.Plant.winds>`); its stage-0 samples are the log's
  ``wind_*``, and ``f_aero_*`` is the aerodynamic force of the true acceleration.
* the reference: the same :class:`~quadmpc.references.TabulatedReference` as the Python
  loop; the positions ``plan`` previews (:attr:`CompiledStep.preview`) are tabulated for
  every plan time in one vectorised call.

The differences from the Python loop are round-off: numpy's ``@`` and ``dot`` go through
whatever BLAS numpy meets, the compiled code sums left to right; ``tests/test_loop.py``
states the bound and why.

If the kernel reports an error code or the plan hook fails, the progress counter tells
Python the step, so the log keeps the rows written before it and the status is the Python
loop's.
"""
from __future__ import annotations

import math
import time

import numpy as np
from numba import njit, objmode, types, typeof
from numba.experimental.function_type import _get_wrapper_address

from .._nbvec import NB, NB_LOOP, all_finite, argument_layout
from ..faults import fault_tables, fault_work, plant_mixer_nb
from ..interfaces import (FAULT_SINCE, KERNEL_OK, MPC_FAILURES, SATURATED, SOLVE_MS, SOLVER_OK, STATUS_OK,
                          THRUST, AllocationError, ControllerStop, Measurement, ReferenceRow, command_buffers,
                          controller_stopped, kernel_status, measurement_buffers, plan_buffers)
from ..plant import Plant, PlantConstants, acceleration_nb, rk4_inplace
from ..references import TabulatedReference
from ..sensors import garbage_stream, measure_nb, rng_streams, sensor_faults_nb
from ..so3 import euler_zxy_nb, quat_to_rot_nb
from . import log as L
from .check import BAD_COMMAND, KERNEL, OK, check_state_nb, flight_status
from .log import LOG_COLUMNS, FlightLog, FlightResult
from .schedule import plan_every

__all__ = ["simulate_compiled"]

# Return codes of _segment: the state check's and the loops' (quadmpc.sim.check), then the plan hook's
_HOOK = KERNEL + 1
_PLAN = KERNEL + 2


@njit(**NB_LOOP)
def _no_plan(t, mb, pbuf, plan_consts, plan_state):
    """The plan kernel handed to _segment for a step without one (never called)."""
    return KERNEL_OK


@njit(**NB)
def _sense(k, s, x, E, noisy, amp, D, F, mass, mixer, g, lim, R, a_true, mb, value, wind, ac, fm):
    """The first half of step ``k``: the state check (returns its code), Plant.acceleration
    with the plant's ``mixer`` (and the aerodynamics ``ac`` in the ``wind``) into ``a_true``,
    Sensor.measure (pre-drawn row ``E[k]``) into ``mb``; ``R`` gets the true attitude.
    (Scalars and arrays only: a named tuple handed to a function costs a reference count per
    array it holds; ``ac`` is None on a vehicle without aerodynamics.)"""
    p_ref = (D[0, k, 0], D[0, k, 1], D[0, k, 2])
    code = check_state_nb(x, p_ref, lim, value)
    if code != OK:
        return code
    acceleration_nb(x, F[s, 0], mass, mixer, g, a_true, wind, ac, fm)
    quat_to_rot_nb(x[6], x[7], x[8], x[9], R)
    measure_nb(x, a_true, R, E[k if noisy else 0], noisy, amp, mb)
    return OK


_NO_PLAN = np.zeros(1)
"""plan_consts and plan_state of a step without a compiled plan."""

_HOOKS = {}
"""The plan hooks of the flights in progress, by id (the compiled loop passes the id)."""


def _run_hook(hook_id, k):
    """The plan hook of flight ``hook_id`` at step ``k`` (called from the compiled loop)."""
    return _HOOKS[hook_id](k)


@njit(**NB_LOOP)
def _segment(kernel, consts, state, mb, ref, out, hook_id, n_plan, n_steps, dt_att, x, E, noisy, amp, D, Y, YL,
             F, TAU, quiet, lim, n_sub, dt_phys, pc, log, prog, value, ft, fw, R, a_true, work, WND, still, ac, fm,
             plan_kernel, plan_consts, plan_state, pbuf, P, compiled_plan, DP):
    """The whole flight: steps 0 .. n_steps; the plan at every n_plan-th step: the compiled
    ``plan_kernel`` with the previewed positions ``P[k // n_plan]`` and derivatives
    ``DP[k // n_plan]`` (where there are) in ``pbuf`` if ``compiled_plan``, else the plan hook
    (Python).

    ``prog[0]`` is set to each step as it starts (the rows written are ``log[:prog[0]]``
    when it returns early); ``value[0]`` is the error, speed or rate a check reports, or the
    kernel's error code (``value[1]`` its fault's time). ``ft`` are the flight's
    :class:`~quadmpc.faults.FaultTables`, ``fw`` their :class:`~quadmpc.faults.FaultWork`.
    ``WND`` are the winds at every step's RK4 stage times (one row when ``still``), ``ac``
    the vehicle's :class:`~quadmpc.plant.AeroConstants` (None: no aerodynamics), ``fm`` (6,)
    scratch.
    """
    mass, mixer, g = pc.mass, fw.D, pc.g         # fw.D starts as pc.D; a motor fault rescales it
    flown = PlantConstants(pc.mass, pc.g, pc.J, pc.J_inv, mixer, pc.k_m, pc.omega_min, pc.omega_max)
    motor_faults, sensor_faults = len(ft.m_unit) > 0, len(ft.s_unit) > 0
    for k in range(n_steps + 1):
        prog[0] = k
        s = 0 if quiet else k
        sw = 0 if still else k
        if motor_faults:
            plant_mixer_nb(k, ft, pc.D, fw)      # fw.D: the mixer with the motors' shares at k
        code = _sense(k, s, x, E, noisy, amp, D, F, mass, mixer, g, lim, R, a_true, mb, value, WND[sw, 0], ac, fm)
        if code != OK:
            return code
        if sensor_faults:
            sensor_faults_nb(k, mb, ft, fw.hold, fw.ring, fw.G[k if ft.garbage else 0], fw.vals)
        if n_plan > 0 and k % n_plan == 0:
            if compiled_plan:
                ip = k // n_plan
                for i in range(P.shape[1]):
                    for j in range(3):
                        pbuf.ref_positions[i, j] = P[ip, i, j]
                if ip < DP.shape[0]:
                    rd = pbuf.ref_derivatives
                    for c in range(5):
                        for i in range(DP.shape[2]):
                            for j in range(3):
                                rd[c, i, j] = DP[ip, c, i, j]
                code = plan_kernel(k * dt_att, mb, pbuf, plan_consts, plan_state)
                if code != KERNEL_OK:
                    value[0] = code
                    value[1] = pbuf.scalars[FAULT_SINCE]
                    return _PLAN
            else:
                with objmode(hc="int64"):
                    hc = _run_hook(hook_id, k)
                if hc != 0:
                    return _HOOK
        t = k * dt_att
        for i in range(5):
            for j in range(3):
                ref.D[i, j] = D[i, k, j]
        for i in range(3):
            ref.Y[i], ref.Y_lead[i] = Y[i, k], YL[i, k]
        code = kernel(t, mb, ref, consts, state, out)
        if code != KERNEL_OK:
            value[0] = code
            value[1] = out.scalars[FAULT_SINCE]
            return KERNEL
        for i in range(4):
            if not math.isfinite(out.rpm[i]):
                return BAD_COMMAND
        r = log[k]
        r[L.T_] = t
        for i in range(13):
            r[L.STATE + i] = x[i]
        r[L.REF], r[L.REF + 1], r[L.REF + 2], r[L.REF + 3] = D[0, k, 0], D[0, k, 1], D[0, k, 2], Y[0, k]
        for i in range(4):
            r[L.RPM + i] = x[13 + i]
            r[L.RPM_CMD + i] = out.rpm[i]
        for i in range(3):
            r[L.F_EXT + i] = F[s, 0, i]
            r[L.TAU_EXT + i] = TAU[s, 0, i]
            r[L.ACC + i] = a_true[i]
            r[L.P_MEAS + i], r[L.V_MEAS + i], r[L.A_MEAS + i] = mb.p_W[i], mb.v_W[i], mb.a_W[i]
            r[L.W_MEAS + i] = mb.w_B[i]
            r[L.P_DES + i], r[L.V_DES + i], r[L.A_DES + i] = out.p_W_des[i], out.v_W_des[i], out.a_W_des[i]
            r[L.W_DES + i], r[L.DW_DES + i] = out.w_B_des[i], out.dw_B_des[i]
            r[L.TORQUE_CMD + i] = out.torque_B[i]
            r[L.WIND + i] = WND[sw, 0, i]
            r[L.F_AERO + i] = fm[i]       # _sense's aerodynamic force at (t, x); zeros without aerodynamics
        euler_zxy_nb(R, r, L.EULER)
        if all_finite(mb.R_WB):
            euler_zxy_nb(mb.R_WB, r, L.EULER_MEAS)
        else:      # as loop._row: an attitude that is off logs NaN angles
            r[L.EULER_MEAS], r[L.EULER_MEAS + 1], r[L.EULER_MEAS + 2] = np.nan, np.nan, np.nan
        euler_zxy_nb(out.R_WB_des, r, L.EULER_DES)
        sc = out.scalars
        r[L.THRUST_CMD] = sc[THRUST]
        r[L.SOLVER_OK], r[L.SOLVE_MS] = sc[SOLVER_OK], sc[SOLVE_MS]
        r[L.SATURATED], r[L.MPC_FAILURES] = sc[SATURATED], sc[MPC_FAILURES]
        if k == n_steps:
            return OK
        rk4_inplace(x, out.rpm, dt_phys, n_sub, F[s], TAU[s], flown, work, WND[sw], ac)
    return OK


class _KernelPointer:
    """A kernel's compiled address for a signature, looked up once (numba's wrapper-address
    protocol): handing the dispatcher itself to every call of :func:`_segment` would look its
    compiled version up again each time (0.8 ms for these signatures). The call goes through
    the kernel's C wrapper, which cannot carry an exception: kernels report errors by code."""

    def __init__(self, kernel, sig):
        self.kernel, self.address = kernel, _get_wrapper_address(kernel, sig)

    def __wrapper_address__(self):
        return self.address


_ENTRY = {}
"""Compiled _segment and kernel pointers per argument types: one function-pointer type for
the kernel, so the loop's machine code is shared by every controller whose constants and
state have these types, and cached on disk."""
_BY_LAYOUT = {}
"""The same, by ``argument_layout`` of the arguments (numba's ``typeof`` of the nested named tuples
took about 3 ms a flight, 4 % of a ``proposed`` flight; the layout takes a few hundred us)."""


_PLAN_KERNEL = 36
"""Index of ``plan_kernel`` in _segment's arguments."""


def _segment_for(args):
    """(entry point of :func:`_segment`, kernel pointer, plan kernel pointer) for ``args`` (the
    kernel first, the plan kernel at ``_PLAN_KERNEL``)."""
    kernel = args[0]
    layout = (kernel, args[_PLAN_KERNEL], argument_layout(args[1:_PLAN_KERNEL]), argument_layout(args[_PLAN_KERNEL + 1:]))
    found = _BY_LAYOUT.get(layout)
    if found is not None:
        return found
    plan_kernel = args[_PLAN_KERNEL]
    arg_types = [typeof(a) for a in args[1:_PLAN_KERNEL]]    # consts, state, mb, ref, out, k0, ...
    plan_types = [typeof(a) for a in args[_PLAN_KERNEL + 1:]]   # plan_consts, plan_state, pbuf, P, flag, DP
    consts, state, mb, ref, out = arg_types[:5]
    ksig = types.int64(types.float64, mb, ref, consts, state, out)   # kernel(t, mb, ref, consts, state, out)
    psig = types.int64(types.float64, mb, plan_types[2], plan_types[0], plan_types[1])   # plan(t, mb, pbuf, pc, ps)
    key = (kernel, ksig, plan_kernel, psig, tuple(arg_types), tuple(plan_types))
    found = _ENTRY.get(key)
    if found is None:
        sig = types.int64(types.FunctionType(ksig), *arg_types, types.FunctionType(psig), *plan_types)
        _segment.compile(sig)
        found = _ENTRY[key] = (_segment.overloads[sig.args].entry_point, _KernelPointer(kernel, ksig),
                               _KernelPointer(plan_kernel, psig))
    _BY_LAYOUT[layout] = found
    return found


def _lead_yaws(reference, lead_time, dt, n):
    """(3, n) yaw, yaw rate, yaw acceleration at ``k dt + lead_time`` as the controller
    samples them (``reference.sample``: the table on the grid, the reference off it)."""
    Y = np.empty((3, n))
    for k in range(n):
        s = reference.sample(k * dt + lead_time)
        Y[:, k] = s.yaw, s.yaw_rate, s.yaw_acc
    return Y


class _PreviewReference:
    """The flight's :class:`~quadmpc.references.TabulatedReference` with the positions every
    ``plan`` previews computed up front in one vectorised call.

    ``plan`` at ``t`` asks ``positions(t + preview)``; that block is precomputed for each plan
    time (the same floats, and ``positions`` is elementwise) and handed out only when the asked
    times equal it bit for bit; other times go to the reference.
    """

    def __init__(self, tab, plan_times, preview):
        self._tab = tab
        self.duration = tab.duration
        self.sample, self.yaws = tab.sample, tab.yaws
        self._ts = plan_times[:, None] + np.asarray(preview, dtype=float)
        self._pos = tab.positions(self._ts.ravel()).reshape(self._ts.shape + (3,))
        self.i = 0  # the current plan

    def positions(self, ts):
        ts = np.asarray(ts, dtype=float)
        if ts.shape == self._ts.shape[1:] and (ts == self._ts[self.i]).all():
            return self._pos[self.i].copy()
        return self._tab.positions(ts)


def simulate_compiled(vehicle, controller, reference, x0, config, noise, disturbance, seed, faults=(), wind=None):
    """:func:`quadmpc.sim.simulate` for a controller with a compiled step and the built-in
    sensor: the whole flight in one compiled call, the plan hook called back from it.

    Parameters and result as :func:`~quadmpc.sim.simulate` (no ``sensor``): the same log
    to round-off and the same status. ``reference`` must be a position reference
    (``sample_many``); ``controller.compiled_step()`` must give a CompiledStep.
    """
    cfg = config
    if cfg.plant_backend != "numba":
        raise ValueError(f"simulate_compiled needs plant_backend 'numba', got {cfg.plant_backend!r}")
    n_plan = plan_every(controller, cfg)
    plant = Plant(vehicle, cfg.dt_physics, disturbance, backend="numba", wind=wind)
    n_sub = int(round(cfg.dt_attitude / cfg.dt_physics))
    n_steps = int(round(cfg.t_final / cfg.dt_attitude))
    dt = cfg.dt_attitude
    reference = TabulatedReference(reference, 0.0, dt, n_steps + 1)
    controller.reset()
    step = controller.compiled_step()
    if abs(step.dt - dt) > 1e-12 * dt:
        raise ValueError(f"controller {controller.name!r}: its compiled step is built for {step.dt:g} s, "
                         f"the loop steps {dt:g} s")
    x = np.array(x0, dtype=float)
    wall0 = time.perf_counter()

    noisy = not noise.is_zero
    if noisy:  # row k: the 15 numbers Sensor.measure draws at step k
        E = rng_streams(seed, 1)[0].uniform(-1.0, 1.0, size=(n_steps + 1, 15))
    else:
        E = np.zeros((1, 15))
    amp = noise.amplitudes()
    plan_starts = np.arange(0, n_steps + 1, n_plan) if n_plan else np.array([0])
    plan_ref = None
    compiled_plan = n_plan > 0 and step.plan_kernel is not None and step.preview is not None
    if step.plan is not None and not compiled_plan:
        plan_ref = (_PreviewReference(reference, plan_starts * dt, step.preview) if step.preview is not None
                    else reference)
    D, Y = reference.D, reference.Y
    YL = _lead_yaws(reference, step.lead_time, dt, n_steps + 1) if step.lead_time else Y
    quiet = disturbance.force_W is None and disturbance.torque_B is None
    n_stage = 2 * n_sub + 1
    if quiet:
        F = TAU = np.zeros((1, n_stage, 3))
    else:   # at Plant.disturbance_samples' RK4 stage times of every step, in one vectorised call
        offsets = np.arange(n_stage) * (0.5 * cfg.dt_physics)
        F, TAU = disturbance.samples((np.arange(n_steps + 1) * dt)[:, None] + offsets[None, :])
    still = plant.wind is None
    if still:
        WND = np.zeros((1, n_stage, 3))
    else:   # at Plant.wind_samples' RK4 stage times of every step, in one vectorised call
        offsets = np.arange(n_stage) * (0.5 * cfg.dt_physics)
        WND = plant.winds((np.arange(n_steps + 1) * dt)[:, None] + offsets[None, :])
    ft = fault_tables(faults, dt)
    fw = fault_work(ft, plant.constants.D, n_steps, garbage_stream(seed))   # garbage: Sensor's draws
    mb = measurement_buffers()
    ref_row = ReferenceRow(np.zeros((5, 3)), np.zeros(3), np.zeros(3))
    out = command_buffers()
    log = np.empty((n_steps + 1, len(LOG_COLUMNS)))
    prog = np.zeros(1, dtype=np.int64)
    value = np.zeros(2)
    lim = (float(cfg.max_position), float(cfg.max_speed), float(cfg.max_rate), cfg.envelope_m)   # state_limits' order
    failure = []

    def hook(k):
        t = k * dt
        meas = Measurement(t, mb.p_W.copy(), mb.v_W.copy(), mb.a_W.copy(), mb.R_WB.copy(), mb.w_B.copy(),
                           mb.valid.astype(bool))
        if isinstance(plan_ref, _PreviewReference):
            plan_ref.i = k // n_plan
        try:
            step.plan(t, meas, plan_ref)
        except ControllerStop as e:
            failure.append(e.status)
            return 1
        except (FloatingPointError, AllocationError) as e:
            failure.append(controller_stopped(t, e))
            return 1
        return 0

    if compiled_plan:   # the positions every plan previews, for every plan time in one vectorised call
        preview = np.asarray(step.preview, dtype=float)
        ts = (plan_starts * dt)[:, None] + preview[None, :]    # as _PreviewReference: elementwise, the same floats
        P = np.ascontiguousarray(reference.positions(ts.ravel()).reshape(ts.shape + (3,)))
        dpre = getattr(step, "derivative_preview", None)
        if dpre is not None:   # the derivatives every plan reads, as reference.sample gives them
            dpre = np.asarray(dpre, dtype=float)
            tp = plan_starts * dt
            tds = tp[:, None] + dpre[None, :]
            read = np.ones(tds.shape, dtype=bool)
            shift = getattr(step, "derivative_shift", None)
            if shift is not None and len(tp) > 1:   # a plan that shifts its window reads its last sample only
                shifted = np.abs(tp[1:] - (tp[:-1] + shift)) <= 1e-9 * np.maximum(1.0, np.abs(tp[1:]))
                read[1:][shifted, :-1] = False
            DPt = np.full((5,) + tds.shape + (3,), np.nan)
            DPt[:, read] = reference.derivatives(tds[read])
            DP = np.ascontiguousarray(DPt.transpose(1, 0, 2, 3))
        else:
            DP = np.zeros((1, 5, 1, 3))
        plan_args = (step.plan_kernel, step.plan_consts, step.plan_state,
                     plan_buffers(len(preview), DP.shape[2]), P, True, DP)
    else:
        plan_args = (_no_plan, _NO_PLAN, _NO_PLAN, plan_buffers(1), np.zeros((1, 1, 3)), False, np.zeros((1, 5, 1, 3)))
    hook_id = id(hook)
    _HOOKS[hook_id] = hook
    has_plan = step.plan is not None or compiled_plan
    args = (step.kernel, step.consts, step.state, mb, ref_row, out, hook_id, n_plan if has_plan else 0, n_steps,
            dt, x, E, noisy, amp, D, Y, YL, F, TAU, quiet, lim, n_sub, float(cfg.dt_physics), plant.constants,
            log, prog, value, ft, fw, np.empty((3, 3)), np.empty(3), np.empty((6, 17)), WND, still, plant.aero,
            np.zeros(6)) + plan_args
    seg, pointer, plan_pointer = _segment_for(args)
    status, n_rows = STATUS_OK, n_steps + 1
    try:
        code = seg(pointer, *args[1:_PLAN_KERNEL], plan_pointer, *args[_PLAN_KERNEL + 1:])
    finally:
        del _HOOKS[hook_id]
        if compiled_plan and step.after is not None:
            step.after()
    if code == _PLAN:
        k = int(prog[0])
        status, n_rows = kernel_status(int(value[0]), k * dt, value[1]), k
    elif code == _HOOK:
        k = int(prog[0])
        status, n_rows = failure[0], k
    elif code != OK:
        k = int(prog[0])
        status, n_rows = flight_status(code, k * dt, value, lim), k
    wall = time.perf_counter() - wall0
    data = log[:n_rows] if n_rows == len(log) else log[:n_rows].copy()
    return FlightResult(FlightLog(data), status, getattr(controller, "name", ""), wall)
