"""The environment's step as one compiled call (numba).

:func:`env_step` does, for one attitude step of length ``dt`` (5 ms by default):

1. the command from the action: ``motors``, the min-max map onto [omega_min, omega_max];
   ``ctbr``, the collective thrust and body rates through the inner rate loop
   (:func:`rate_loop_torque`), the allocation of Eq. (43) (``allocate_core``) and the motor
   lead (``lead_core``, from the motors' speeds);
2. the plant's RK4 substeps (``rk4_inplace``, the one compiled plant, its aerodynamics in the
   episode's wind when the vehicle has them);
3. at the new time: the state check every loop makes (:func:`quadmpc.sim.check.check_state_nb`,
   its order and limits), the acceleration of Eq. (5)
   (``acceleration_nb``), the measurement (``measure_nb``, the one compiled sensor, with the
   step's pre-drawn uniforms), the observation, the info numbers and the reward terms.

:func:`env_observe` is step 3 alone (``reset``). Nothing here raises: codes are returned, as
in the compiled loop, and the Python side turns them into the loops' status strings.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange, types
from numba.experimental import structref
from numba.core import cgutils
from numba.extending import intrinsic, overload
from numba.np.arrayobj import make_array, populate_array

from .._nbvec import NB, NB_LOOP, cross, mat_vec, npclip, vec3
from ..control.allocation import AllocatorArrays
from ..control.controllers import LeadParams, finish_nb
from ..interfaces import KERNEL_ALLOCATION, KERNEL_OK, SATURATED, CommandBuffers, MeasurementBuffers
from ..faults import FaultTables, FaultWork, plant_mixer_nb
from ..plant import AeroConstants, PlantConstants, acceleration_nb, rk4_inplace
from ..sensors import measure_nb, sensor_faults_nb
from ..sim import check as C
from ..sim.check import check_state_nb
from ..so3 import euler_zxy_nb, quat_to_rot_nb, rot_to_quat_nb

__all__ = ["EnvConstants", "EnvState", "EnvTables", "EnvHandle", "make_handle", "step_handle", "observe_handle",
           "env_step", "env_observe",
           "rate_loop_torque", "world_row", "batched", "leaves", "step_worlds", "step_worlds_serial", "observe_worlds",
           "INFO_LAYOUT", "INFO_SIZE", "OK", "NONFINITE", "POSITION", "SPEED", "RATE",
           "BAD_COMMAND", "ENVELOPE", "ALLOCATION", "MOTORS", "CTBR"]

MOTORS, CTBR = 0, 1
"""Action modes (:data:`quadmpc.gym.ACTION_MODES` in this order)."""

OK, NONFINITE, POSITION, SPEED, RATE, BAD_COMMAND = C.OK, C.NONFINITE, C.POSITION, C.SPEED, C.RATE, C.BAD_COMMAND
ENVELOPE, ALLOCATION = C.LOST, C.KERNEL
"""Return codes, those of :mod:`quadmpc.sim.check` (whose :func:`~quadmpc.sim.check.flight_status`
gives their status strings): its state check's (``ENVELOPE`` is its ``LOST``), a non-finite
action (``BAD_COMMAND``), an allocation that did not terminate (``ALLOCATION``, its ``KERNEL``
with the kernel's code in ``value[0]``; never expected)."""

INFO_LAYOUT = (
    ("t", 1), ("step", 1), ("state", 17),                                     # the true state
    ("p_ref", 3), ("v_ref", 3), ("yaw_ref", 1),                                # the reference sample
    ("action", 4), ("rpm_cmd", 4), ("thrust_cmd", 1), ("torque_cmd", 3), ("w_cmd", 3), ("saturated", 1),
    ("reward_position", 1), ("reward_velocity", 1), ("reward_yaw", 1), ("reward_action", 1), ("reward", 1),
)
"""The numbers the kernel writes for ``info``: (key, size) in buffer order."""


def _offsets(layout):
    out, i = [], 0
    for _, n in layout:
        out.append(i)
        i += n
    return out + [i]


(I_T, I_STEP, I_STATE, I_PREF, I_VREF, I_YAWREF, I_ACTION, I_RPMCMD, I_THRUST, I_TORQUE, I_WCMD, I_SAT,
 I_RPOS, I_RVEL, I_RYAW, I_RACT, I_REWARD, INFO_SIZE) = _offsets(INFO_LAYOUT)

# observation offsets (quadmpc.gym.env.ObservationLayout names them for users)
O_PERR, O_VERR, O_QUAT, O_RATE, O_MOTOR, O_PREVIEW = 0, 3, 6, 10, 13, 17
PREVIEW_WIDTH = 4
"""Numbers per preview point: the position offset (3) and the yaw offset (1)."""


class EnvConstants(NamedTuple):
    """What the kernel reads and never writes.

    Attributes
    ----------
    plant : PlantConstants
    alloc : AllocatorArrays
        Eq. (43) for the ``ctbr`` rate loop.
    lead : LeadParams
        The motor lead of the ``ctbr`` rate loop (its step is the attitude step; ``reachable``:
        Eq. (43) is solved within the speeds the motors reach by the next step).
    mode : int
        :data:`MOTORS` or :data:`CTBR`.
    n_sub : int
        RK4 substeps per attitude step.
    dt_physics, dt : float
        s.
    n_steps : int
        Attitude steps of the episode (truncation after the last).
    action_lo, action_hi : ndarray, shape (4,)
        What the actions -1 and +1 command: ``motors`` the motor speeds (RPM); ``ctbr`` the
        collective thrust (N) and the body rates (rad/s, body frame). Action ``a`` commands
        ``lo + (a + 1) / 2 (hi - lo)``.
    rate_gain : ndarray, shape (3,)
        ``ctbr``: gain of the rate loop, 1/s.
    limits : ndarray, shape (4,)
        max_position (m, per axis), max_speed (m/s), max_rate (rad/s), envelope (m).
    noisy : bool
    amp : ndarray, shape (5,)
        Observation-error amplitudes (ObservationNoise.amplitudes).
    n_preview, preview_stride : int
        Preview points and attitude steps between two.
    weights : ndarray, shape (4,)
        Reward weights: position (1/m^2), velocity (s^2/m^2), yaw (1/rad^2), action change
        (per normalised unit squared).
    aero : AeroConstants or None
        The vehicle's aerodynamic coefficients (:func:`quadmpc.plant.aero_constants`); None: the
        rigid body alone (numba compiles the plant without the aerodynamic arithmetic).
    """

    plant: PlantConstants
    alloc: AllocatorArrays
    lead: LeadParams
    mode: int
    n_sub: int
    dt_physics: float
    dt: float
    n_steps: int
    action_lo: np.ndarray
    action_hi: np.ndarray
    rate_gain: np.ndarray
    limits: np.ndarray
    noisy: bool
    amp: np.ndarray
    n_preview: int
    preview_stride: int
    weights: np.ndarray
    aero: AeroConstants | None


class EnvState(NamedTuple):
    """What the kernel updates in place.

    Attributes
    ----------
    x : ndarray, shape (17,)
        The true state (:mod:`quadmpc.plant` layout).
    mb : MeasurementBuffers
        The latest measurement.
    prev_action : ndarray, shape (4,)
        The previous (clipped) action, for the reward's action term.
    scratch : ndarray, shape (8,)
        The rate loop's motor-lead buffers (speeds, rates).
    work : ndarray, shape (18,)
        Scratch of one step (no allocation per step): the clipped action (4), its command (4),
        the true acceleration (3), Euler angles (3), the motor command (4).
    R : ndarray, shape (3, 3)
        Scratch: the true attitude.
    cmd : CommandBuffers
        What the rate loop's allocation and motor lead write (:func:`finish_nb`).
    obs : ndarray of float32
        The observation.
    info : ndarray, shape (INFO_SIZE,)
        The info numbers (:data:`INFO_LAYOUT`).
    value : ndarray, shape (1,)
        The speed, rate or position error a failed check reports; on :data:`ALLOCATION` the
        kernel's code.
    fm : ndarray, shape (6,)
        Scratch: the aerodynamic force (world) and moment (body) of the acceleration.
    rk4 : ndarray, shape (6, 17)
        Scratch of the RK4 substeps (``rk4_inplace``'s ``work``).
    """

    x: np.ndarray
    mb: MeasurementBuffers
    prev_action: np.ndarray
    scratch: np.ndarray
    work: np.ndarray
    R: np.ndarray
    cmd: CommandBuffers
    obs: np.ndarray
    info: np.ndarray
    value: np.ndarray
    fm: np.ndarray
    rk4: np.ndarray


class EnvTables(NamedTuple):
    """The episode's tables, computed at reset.

    Attributes
    ----------
    D : ndarray, shape (5, n, 3)
        The reference's position up to snap on the attitude grid, preview included.
    Y : ndarray, shape (3, n)
        Its yaw, yaw rate, yaw acceleration.
    E : ndarray, shape (n_steps + 1, 15), or (1, 15) without observation errors
        The sensor's uniforms, row k for step k (read only with :attr:`EnvConstants.noisy`).
    F, TAU : ndarray, shape (n_steps + 1, 2 n_sub + 1, 3)
        External force (N, world) and torque (N m, body) at the RK4 stage times of each step.
    faults : FaultTables
        The episode's injected faults (:mod:`quadmpc.faults`), as in the compiled loop.
    fault_work : FaultWork
        Their buffers (the faulty mixer, the sensor's held and past values, garbage uniforms).
    WND : ndarray, shape (n_steps + 1, 2 n_sub + 1, 3)
        The wind (m/s, world) at the RK4 stage times of each step (zeros in still air; read only
        with :attr:`EnvConstants.aero`).
    """

    D: np.ndarray
    Y: np.ndarray
    E: np.ndarray
    F: np.ndarray
    TAU: np.ndarray
    faults: FaultTables
    fault_work: FaultWork
    WND: np.ndarray


@njit(**NB_LOOP)
def rate_loop_torque(w, w_cmd, gain, J):
    """The ``ctbr`` inner rate loop: the body torque (N m, 3-tuple) that makes
    ``w' = gain * (w_cmd - w)`` under Eq. (22) without disturbance, ``tau = J (gain (w_cmd - w))
    + w x J w``; ``w`` the measured rates, ``w_cmd`` the commanded ones (rad/s, body frame, tuples)."""
    d = mat_vec(J, (gain[0] * (w_cmd[0] - w[0]), gain[1] * (w_cmd[1] - w[1]), gain[2] * (w_cmd[2] - w[2])))
    g = cross(w, mat_vec(J, w))
    return (d[0] + g[0], d[1] + g[1], d[2] + g[2])


@njit(**NB_LOOP)
def _wrench(D, rpm, info):
    """[tau (N m), T (N)] of Eq. (3) for motor speeds ``rpm`` into the info's command slots."""
    s0, s1, s2, s3 = rpm[0] * rpm[0], rpm[1] * rpm[1], rpm[2] * rpm[2], rpm[3] * rpm[3]
    for i in range(3):
        info[I_TORQUE + i] = D[i, 0] * s0 + D[i, 1] * s1 + D[i, 2] * s2 + D[i, 3] * s3
    info[I_THRUST] = D[3, 0] * s0 + D[3, 1] * s1 + D[3, 2] * s2 + D[3, 3] * s3


@njit(inline="always", **NB_LOOP)
def _command(action, c, s, rpm_cmd):
    """The motor command of ``action`` (clipped to [-1, 1]) into ``rpm_cmd`` and the info's
    command slots; returns a code (the state is untouched on an error)."""
    info, pc = s.info, c.plant
    for i in range(4):
        if not math.isfinite(action[i]):
            return BAD_COMMAND
    a, u = s.work[0:4], s.work[4:8]
    for i in range(4):
        a[i] = npclip(action[i], -1.0, 1.0)
        u[i] = c.action_lo[i] + (a[i] + 1.0) * 0.5 * (c.action_hi[i] - c.action_lo[i])
    if c.mode == MOTORS:
        sat = False
        for i in range(4):
            rpm_cmd[i] = u[i]
            sat = sat or abs(a[i]) >= 1.0
        _wrench(pc.D, rpm_cmd, info)
        for i in range(3):
            info[I_WCMD + i] = 0.0
    else:
        T, w_cmd = u[0], (u[1], u[2], u[3])
        tq = rate_loop_torque(vec3(s.mb.w_B), w_cmd, c.rate_gain, pc.J)
        # Eq. (43) within the speeds the motors reach by the next step, then the motor lead, both
        # from the motors' speeds (an ESC with speed telemetry): the controllers' finish_nb
        rpm_now, rate = s.scratch[:4], s.scratch[4:]
        for i in range(4):
            rpm_now[i] = s.x[13 + i]
        code = finish_nb(tq, T, c.alloc, c.lead, rpm_now, rate, s.cmd)
        if code == KERNEL_ALLOCATION:
            s.value[0] = KERNEL_ALLOCATION
            return ALLOCATION
        if code != KERNEL_OK:
            return BAD_COMMAND
        for i in range(4):
            rpm_cmd[i] = s.cmd.rpm[i]
        sat = s.cmd.scalars[SATURATED] != 0.0
        for i in range(3):
            info[I_TORQUE + i] = tq[i]
            info[I_WCMD + i] = w_cmd[i]
        info[I_THRUST] = T
    for i in range(4):
        info[I_RPMCMD + i] = rpm_cmd[i]
        info[I_ACTION + i] = a[i]
    info[I_SAT] = 1.0 if sat else 0.0
    return OK


@njit(**NB_LOOP)
def _wrap(angle):
    """``angle`` wrapped into [-pi, pi)."""
    return angle - 2.0 * math.pi * math.floor((angle + math.pi) / (2.0 * math.pi))


@njit(inline="always", **NB_LOOP)
def env_observe(k, c, s, tab):
    """Step ``k``'s checks, measurement, observation, info numbers and reward terms; returns the
    check's code. The info's command slots are left as they are."""
    x, mb, info, obs, pc = s.x, s.mb, s.info, s.obs, c.plant
    D, Y = tab.D, tab.Y
    code = check_state_nb(x, D[0, k], c.limits, s.value)
    a_true, R, euler = s.work[8:11], s.R, s.work[11:14]
    ft, fw = tab.faults, tab.fault_work
    plant_mixer_nb(k, ft, pc.D, fw)
    acceleration_nb(x, tab.F[k, 0], pc.mass, fw.D, pc.g, a_true, tab.WND[k, 0], c.aero, s.fm)
    quat_to_rot_nb(x[6], x[7], x[8], x[9], R)
    measure_nb(x, a_true, R, tab.E[k if c.noisy else 0], c.noisy, c.amp, mb)
    if len(ft.s_unit):
        sensor_faults_nb(k, mb, ft, fw.hold, fw.ring, fw.G[k if ft.garbage else 0], fw.vals)
    info[I_T], info[I_STEP] = k * c.dt, k
    for i in range(17):
        info[I_STATE + i] = x[i]
    for i in range(3):
        info[I_PREF + i], info[I_VREF + i] = D[0, k, i], D[1, k, i]
    info[I_YAWREF] = Y[0, k]
    euler_zxy_nb(R, euler, 0)
    # the reward's terms: true errors, the change of the action
    wt = c.weights
    ep = (x[0] - D[0, k, 0], x[1] - D[0, k, 1], x[2] - D[0, k, 2])
    ev = (x[3] - D[1, k, 0], x[4] - D[1, k, 1], x[5] - D[1, k, 2])
    ey = _wrap(euler[2] - Y[0, k])
    du = 0.0
    for i in range(4):
        d = info[I_ACTION + i] - s.prev_action[i]
        du += d * d
        s.prev_action[i] = info[I_ACTION + i]
    info[I_RPOS] = wt[0] * (ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2])
    info[I_RVEL] = wt[1] * (ev[0] * ev[0] + ev[1] * ev[1] + ev[2] * ev[2])
    info[I_RYAW] = wt[2] * ey * ey
    info[I_RACT] = wt[3] * du
    cost = info[I_RPOS] + info[I_RVEL] + info[I_RYAW] + info[I_RACT]
    info[I_REWARD] = math.exp(-cost)   # the default reward of a step that passes the checks
    # the observation (float32): measured state relative to the reference, motors, preview, time left
    span = pc.omega_max - pc.omega_min
    for i in range(3):
        obs[O_PERR + i] = mb.p_W[i] - D[0, k, i]
        obs[O_VERR + i] = mb.v_W[i] - D[1, k, i]
        obs[O_RATE + i] = mb.w_B[i]
    rot_to_quat_nb(mb.R_WB, obs, O_QUAT)
    for i in range(4):
        obs[O_MOTOR + i] = 2.0 * (x[13 + i] - pc.omega_min) / span - 1.0
    euler_zxy_nb(mb.R_WB, euler, 0)
    yaw_meas = euler[2]
    for n in range(c.n_preview):
        kk = k + (n + 1) * c.preview_stride
        o = O_PREVIEW + PREVIEW_WIDTH * n
        for i in range(3):
            obs[o + i] = D[0, kk, i] - mb.p_W[i]
        obs[o + 3] = _wrap(Y[0, kk] - yaw_meas)
    obs[O_PREVIEW + PREVIEW_WIDTH * c.n_preview] = (c.n_steps - k) * c.dt
    return code


@njit(inline="always", **NB_LOOP)
def env_step(action, k, c, s, tab):
    """One attitude step from step ``k``: the command of ``action``, the RK4 substeps, then
    :func:`env_observe` at step ``k + 1``. Returns a code; on :data:`BAD_COMMAND` or
    :data:`ALLOCATION` nothing moved; on :data:`NONFINITE` the observation's non-finite entries
    become 0 (a non-finite state's observation carries no information, and a NaN in a replay
    buffer or a running normaliser poisons what learns from it). Compiled without numba's
    reference counts (it allocates nothing): a world's arrays may be row views of arrays every
    thread steps."""
    rpm_cmd = s.work[14:18]
    code = _command(action, c, s, rpm_cmd)
    if code != OK:
        return code
    pc = c.plant
    fw = tab.fault_work
    plant_mixer_nb(k, tab.faults, pc.D, fw)
    flown = PlantConstants(pc.mass, pc.g, pc.J, pc.J_inv, fw.D, pc.k_m, pc.omega_min, pc.omega_max)  # fw.D: faults'
    rk4_inplace(s.x, rpm_cmd, c.dt_physics, c.n_sub, tab.F[k], tab.TAU[k], flown, s.rk4, tab.WND[k], c.aero)
    code = env_observe(k + 1, c, s, tab)
    if code == NONFINITE:
        obs = s.obs
        for i in range(obs.size):
            if not math.isfinite(obs[i]):
                obs[i] = 0.0
    return code


# ---------------------------------------------------------------------------------------
# The handle Python holds: one pointer across the Python/numba border per call
# ---------------------------------------------------------------------------------------
@structref.register
class EnvHandleType(types.StructRef):
    """numba type of :class:`EnvHandle`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class EnvHandle(structref.StructRefProxy):
    """The episode's :class:`EnvConstants`, :class:`EnvState` and :class:`EnvTables` behind one
    reference. A compiled function unboxes each array it is handed (about 0.3 us each here, 31
    arrays: twice the step's own arithmetic); a handle is one pointer. The arrays are the same
    objects Python holds, so what the kernel writes Python reads (docs/design/gymnasium.md "A step is one attitude step, in one compiled call")."""


structref.define_proxy(EnvHandle, EnvHandleType, ["consts", "state", "tables"])


@njit(**NB)
def make_handle(consts, state, tables):
    """An :class:`EnvHandle` of the three named tuples (their arrays shared, not copied)."""
    return EnvHandle(consts, state, tables)


@njit(**NB)
def step_handle(action, k, h):
    """:func:`env_step` through a handle."""
    return env_step(action, k, h.consts, h.state, h.tables)


@njit(**NB)
def observe_handle(k, h):
    """:func:`env_observe` through a handle."""
    return env_observe(k, h.consts, h.state, h.tables)


# ---------------------------------------------------------------------------------------
# Many worlds in one call: the state with a leading world axis
# ---------------------------------------------------------------------------------------
def batched(proto, n):
    """A batch of ``n`` worlds of ``proto`` (a named tuple of arrays, nested): every array
    ``a`` becomes zeros of shape ``(n,) + a.shape``, one allocation per field, C-contiguous, so
    that row ``i`` (:func:`world_row`) has the type of ``a`` in compiled code."""
    if isinstance(proto, np.ndarray):
        return np.zeros((n,) + proto.shape, proto.dtype)
    if isinstance(proto, tuple) and hasattr(proto, "_fields"):
        return type(proto)(*(batched(a, n) for a in proto))
    raise TypeError(f"batched: expected arrays and named tuples of them, got {type(proto).__name__}")


def leaves(tree):
    """The arrays of ``tree`` (named tuples and tuples of arrays, nested), depth first."""
    if isinstance(tree, np.ndarray):
        return [tree]
    return [a for t in tree for a in leaves(t)]


def world_row(tree, i):
    """World ``i`` of a batch (:func:`batched`): the same named tuples over the row views
    ``a[i]``. In Python numpy views; in compiled code (:func:`_rows`) views that hold no reference
    count, valid while the batch lives (the kernels' calls)."""
    if isinstance(tree, np.ndarray):
        return tree[i]
    return type(tree)(*(world_row(a, i) for a in tree))


def _row_type(ty):
    if isinstance(ty, types.Array) and ty.ndim >= 2 and ty.layout == "C":
        return ty.copy(ndim=ty.ndim - 1)
    if isinstance(ty, types.BaseNamedTuple):
        items = [_row_type(t) for t in ty.types]
        if all(t == items[0] for t in items):
            return types.NamedUniTuple(items[0], len(items), ty.instance_class)
        return types.NamedTuple(items, ty.instance_class)
    raise TypeError(f"world_row: expected C-contiguous arrays of 2 or more dimensions and named tuples of them, "
                    f"got {ty}")


@intrinsic
def _rows(typingctx, tree, i):
    """:func:`world_row` in compiled code: each array's row ``i`` as a view with no meminfo, so
    neither this kernel nor any function it hands the row to touches a reference count the
    threads share (the batch's owner keeps the memory alive)."""
    out = _row_type(tree)

    def codegen(context, builder, sig, args):
        idx = context.cast(builder, args[1], sig.args[1], types.intp)

        def build(ty, rty, val):
            if isinstance(ty, types.Array):
                src = make_array(ty)(context, builder, val)
                dst = make_array(rty)(context, builder)
                shape = cgutils.unpack_tuple(builder, src.shape)
                strides = cgutils.unpack_tuple(builder, src.strides)
                data = cgutils.pointer_add(builder, src.data, builder.mul(idx, strides[0]))
                populate_array(dst, data=data, shape=shape[1:], strides=strides[1:], itemsize=src.itemsize,
                               meminfo=None)
                return dst._getvalue()
            items = [build(t, rt, builder.extract_value(val, j)) for j, (t, rt) in enumerate(zip(ty.types, rty.types))]
            return context.make_tuple(builder, rty, items)

        return build(sig.args[0], sig.return_type, args[0])

    return out(tree, i), codegen


def _borrowed_type(ty):
    if isinstance(ty, types.BaseNamedTuple):
        items = [_borrowed_type(t) for t in ty.types]
        if all(t == items[0] for t in items):
            return types.NamedUniTuple(items[0], len(items), ty.instance_class)
        return types.NamedTuple(items, ty.instance_class)
    return ty


@intrinsic
def _borrowed(typingctx, tree):
    """``tree`` (named tuples of arrays and scalars, nested) with every array's meminfo cleared:
    the same memory, and no reference count that the functions it is handed to update (the
    threads share the constants and tables; their counts would bounce between the cores). Valid
    while the caller's arguments live."""
    out = _borrowed_type(tree)

    def codegen(context, builder, sig, args):
        def build(ty, val):
            if isinstance(ty, types.Array):
                src = make_array(ty)(context, builder, val)
                dst = make_array(ty)(context, builder)
                populate_array(dst, data=src.data, shape=cgutils.unpack_tuple(builder, src.shape),
                               strides=cgutils.unpack_tuple(builder, src.strides), itemsize=src.itemsize, meminfo=None)
                return dst._getvalue()
            if isinstance(ty, types.BaseNamedTuple):
                items = [build(t, builder.extract_value(val, j)) for j, t in enumerate(ty.types)]
                return context.make_tuple(builder, _borrowed_type(ty), items)
            return val

        return build(sig.args[0], args[0])

    return out(tree), codegen


@overload(world_row)
def _world_row_nb(tree, i):
    return lambda tree, i: _rows(tree, i)


@njit(inline="always", **NB_LOOP)
def _row_tables(tab, i):
    """World ``i``'s :class:`EnvTables` of the batch's: its own sensor uniforms ``E[i]`` and
    fault buffers, the task's reference, disturbance, wind and fault tables shared (read only)."""
    return EnvTables(tab.D, tab.Y, _rows(tab.E, i), tab.F, tab.TAU, tab.faults, _rows(tab.fault_work, i), tab.WND)


@njit(**NB_LOOP)
def _step_range(lo, hi, actions, ks, active, codes, c, S, tab):
    """:func:`env_step` of worlds ``lo .. hi - 1`` on their rows of the batch."""
    c, tab = _borrowed(c), _borrowed(tab)
    for i in range(lo, hi):
        if active[i]:
            code = env_step(actions[i], ks[i], c, _rows(S, i), _row_tables(tab, i))
            codes[i] = code
            if code != BAD_COMMAND and code != ALLOCATION:
                ks[i] += 1


@njit(parallel=True, **NB)
def step_worlds(actions, ks, active, codes, box, n_chunks):
    """:func:`env_step` for every world ``i`` with ``active[i]``, in ``n_chunks`` contiguous
    ranges of worlds in parallel over the cores (numba ``prange``): world ``i`` flies
    ``actions[i]`` from its step ``ks[i]`` on row ``i`` of the batch, its code goes to
    ``codes[i]``, its observation, info numbers and check value to its rows of the batch's
    :class:`EnvState`, and ``ks[i]`` advances unless nothing moved. ``box`` is a typed list of
    one ``(EnvConstants, EnvState, EnvTables)``, the state and the sensor and fault tables with a
    leading world axis (:func:`batched`; a parallel loop takes no named tuple), opened once per
    range. Worlds share no buffer they write and nothing is summed across them, so each world's
    numbers do not depend on the number of threads."""
    n = len(ks)
    for ch in prange(n_chunks):
        lo, hi = (ch * n) // n_chunks, ((ch + 1) * n) // n_chunks
        c, S, tab = box[0]
        _step_range(lo, hi, actions, ks, active, codes, c, S, tab)


@njit(**NB)
def step_worlds_serial(actions, ks, active, codes, box, n_chunks):
    """:func:`step_worlds` on one thread (a parallel region's start costs more than a few worlds)."""
    c, S, tab = box[0]
    _step_range(0, len(ks), actions, ks, active, codes, c, S, tab)


@njit(**NB)
def observe_worlds(k, mask, codes, box):
    """:func:`env_observe` at step ``k`` of every world ``i`` with ``mask[i]`` (a reset's first
    observation), its code into ``codes[i]``."""
    c, S, tab = box[0]
    c, tab = _borrowed(c), _borrowed(tab)
    for i in range(len(mask)):
        if mask[i]:
            codes[i] = env_observe(k, c, _rows(S, i), _row_tables(tab, i))
