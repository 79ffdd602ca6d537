"""The closed loop of :func:`quadmpc.sim.simulate` with the 200 Hz level compiled (issue 5).

:func:`simulate_compiled` flies the same flight as the Python loop of
:func:`~quadmpc.sim.simulate` and returns the same :class:`~quadmpc.sim.FlightResult`
(same log columns and rows, same status strings, same ``wall_time`` meaning), for an
:class:`~quadmpc.control.controllers.MPCController` with ``compiled=True``, the
built-in sensor and the numba plant. ``simulate`` takes this path by itself
(``SimConfig(fast_loop=False)`` forces the Python loop).

Python keeps the 20 Hz position level (Sec. 4.2): at the first attitude step of every
MPC interval it calls ``controller.plan`` with the step's
:class:`~quadmpc.sensors.Measurement`. Everything else is one compiled call per
interval, :func:`_segment`: it runs the interval's ``n_plan`` attitude steps (state
check, true acceleration of Eq. 5, measurement, yaw from the tabulated reference,
:func:`~quadmpc.control._fast.attitude_step`, i.e. flatness, Eq. 27, Eq. 43 and the
motor lead, the motor-command check, the log row, :func:`~quadmpc._plant_kernel.rk4_steps`)
and then the first half of the next interval's first step (state check, acceleration,
measurement), whose measurement Python hands to ``plan``; so ``plan`` and the attitude
step see the same measurement, as in the Python loop.

What is done beforehand so that the numbers are the Python loop's:

* observation errors: the Python loop draws ``rng.uniform(-1, 1, size=15)`` at each
  measured step from ``rng_streams(seed, 1)[0]``; here the whole flight's
  ``(n_steps + 1, 15)`` block is drawn at once from the same generator. numpy's
  ``Generator.uniform`` fills an array from the same stream in C order, so row k holds
  the numbers of step k (``tests/test_loop.py`` checks it). Nothing is drawn for
  ``NO_NOISE``, as in :meth:`Sensor.measure <quadmpc.sensors.Sensor.measure>`.
* disturbances: the Python callables are evaluated per interval at the RK4 stage times of
  :meth:`Plant._disturbance_samples <quadmpc.plant.Plant._disturbance_samples>` (the
  same function, so the same times to the bit); their stage-0 samples are the
  ``disturbance.force(t)`` / ``torque(t)`` of the log and of the true acceleration.
* the reference: the same :class:`~quadmpc.references.TabulatedReference` as
  ``simulate``; its ``_D``, ``_Y`` tables are read directly, and the horizon positions
  of every MPC solve are evaluated in one vectorised call (:class:`_PlanReference`).

The differences from the Python loop are round-off: numpy's ``@`` and ``dot`` (the
attitude noise ``R exp(delta^)``, the thrust, the norms, the Python attitude chain) go
through whatever BLAS numpy meets, with its own summation order; the compiled code sums
left to right. ``tests/test_loop.py`` states the bound and why.

If ``attitude_step`` raises inside the kernel (a non-finite torque or thrust), the
kernel's progress counter tells Python the step, so the log keeps the rows written
before it and the status is the Python loop's ``"controller stopped at t=...: ..."``.

Caveat (numba): ``cache=True`` keys the cache of :func:`_segment` on this file only; a
change to ``control/_fast.py`` or ``_plant_kernel.py`` alone does not recompile it in an
existing ``__pycache__`` (fresh clones, as CI's, are unaffected). Delete
``src/quadmpc/__pycache__/_loop.*`` after editing those kernels.
"""
from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from ._plant_kernel import rk4_steps
from .control._fast import _pymax, _pymin, attitude_step, step_constants
from .control.allocation import AllocationError
from .plant import Plant
from .references import TabulatedReference
from .sensors import Measurement, rng_streams
from .sim import LOG_COLUMNS, FlightLog, FlightResult

__all__ = ["simulate_compiled"]

_NB = dict(cache=True, fastmath=False)  # IEEE arithmetic, as the other kernels

# Return codes of _segment (the reasons of sim._check_state, then the motor check)
_OK, _NONFINITE, _POSITION, _SPEED, _RATE, _BAD_RPM = 0, 1, 2, 3, 4, 5


# ---------------------------------------------------------------------------
# Small kernels: the Python functions of so3, plant and sensors, in their order
# ---------------------------------------------------------------------------
@njit(**_NB)
def _quat_to_rot(x, out):
    """so3.quat_to_rot of the quaternion ``x[6:10]``."""
    w, qx, y, z = x[6], x[7], x[8], x[9]
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (qx * y - w * z)
    out[0, 2] = 2.0 * (qx * z + w * y)
    out[1, 0] = 2.0 * (qx * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (qx * qx + z * z)
    out[1, 2] = 2.0 * (y * z - w * qx)
    out[2, 0] = 2.0 * (qx * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * qx)
    out[2, 2] = 1.0 - 2.0 * (qx * qx + y * y)


@njit(**_NB)
def _exp_so3(p0, p1, p2, out):
    """so3.exp_so3: ``I + a K + b K K`` (Rodrigues, series below theta^2 = 1e-12)."""
    theta2 = p0 * p0 + p1 * p1 + p2 * p2
    if theta2 < 1e-12:
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    K = ((0.0, -p2, p1), (p2, 0.0, -p0), (-p1, p0, 0.0))
    for i in range(3):
        for j in range(3):
            kk = K[i][0] * K[0][j] + K[i][1] * K[1][j] + K[i][2] * K[2][j]
            out[i, j] = ((1.0 if i == j else 0.0) + a * K[i][j]) + b * kk


@njit(**_NB)
def _euler_zxy(R, out, i0):
    """so3.rot_to_euler_zxy of ``R`` into ``out[i0:i0 + 3]``."""
    phi = math.asin(_pymin(1.0, _pymax(-1.0, R[2, 1])))
    if abs(math.cos(phi)) > 1e-9:
        theta = math.atan2(-R[2, 0], R[2, 2])
        psi = math.atan2(-R[0, 1], R[1, 1])
    else:
        theta = math.atan2(R[0, 2], R[0, 0])
        psi = 0.0
    out[i0], out[i0 + 1], out[i0 + 2] = phi, theta, psi


@njit(**_NB)
def _check(x, max_position, max_speed, max_rate, value):
    """sim._check_state as a code; ``value[0]`` gets the speed or rate it reports."""
    for i in range(17):
        if not math.isfinite(x[i]):
            return _NONFINITE
    if max(abs(x[0]), abs(x[1]), abs(x[2])) > max_position:
        return _POSITION
    speed = math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5])
    if speed > max_speed:
        value[0] = speed
        return _SPEED
    rate = math.sqrt(x[10] * x[10] + x[11] * x[11] + x[12] * x[12])
    if rate > max_rate:
        value[0] = rate
        return _RATE
    return _OK


# ---------------------------------------------------------------------------
# One MPC interval of attitude steps
# ---------------------------------------------------------------------------
@njit(**_NB)
def _sense(k, s, x, E, noisy, amp, F, mass, g, mixer, max_position, max_speed, max_rate,
           R, a_true, p_m, v_m, a_m, R_m, w_m, value):
    """The first half of step ``k`` of simulate's loop: sim._check_state (returns its code),
    Plant.acceleration into ``a_true``, Sensor.measure (pre-drawn row ``E[k]``) into
    ``p_m, v_m, a_m, R_m, w_m``; ``R`` gets the true attitude."""
    code = _check(x, max_position, max_speed, max_rate, value)
    if code != _OK:
        return code
    # Plant.acceleration: Eq. (5), T R z_b / m - g z_w plus the external force
    f = F[s, 0]
    T = (mixer[3, 0] * (x[13] * x[13]) + mixer[3, 1] * (x[14] * x[14])
         + mixer[3, 2] * (x[15] * x[15]) + mixer[3, 3] * (x[16] * x[16]))
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    a_true[0] = (T * (2.0 * (qx * qz + qw * qy)) + f[0]) / mass
    a_true[1] = (T * (2.0 * (qy * qz - qw * qx)) + f[1]) / mass
    a_true[2] = (T * (1.0 - 2.0 * (qx * qx + qy * qy)) + f[2]) / mass - g
    _quat_to_rot(x, R)
    if not noisy:
        for i in range(3):
            p_m[i], v_m[i], a_m[i], w_m[i] = x[i], x[3 + i], a_true[i], x[10 + i]
        R_m[:, :] = R
        return _OK
    e = E[k]
    for i in range(3):
        p_m[i] = x[i] + amp[0] * e[i]
        v_m[i] = x[3 + i] + amp[1] * e[3 + i]
        a_m[i] = a_true[i] + amp[2] * e[6 + i]
        w_m[i] = x[10 + i] + amp[4] * e[12 + i]
    Ex = np.empty((3, 3))
    _exp_so3(amp[3] * e[9], amp[3] * e[10], amp[3] * e[11], Ex)
    for i in range(3):
        for j in range(3):
            R_m[i, j] = R[i, 0] * Ex[0, j] + R[i, 1] * Ex[1, j] + R[i, 2] * Ex[2, j]
    return _OK


@njit(**_NB)
def _segment(k0, k1, n_steps, dt_att, x, E, noisy, amp, D, Y, YL, F, TAU,
             max_position, max_speed, max_rate, n_sub, dt_phys,
             mass, g, J, Jinv, mixer, k_m, w_min, w_max,
             t0, Ts, states, snaps, y_buf, rpm_pred, rpm_rate,
             solver_ok, solve_ms, mpc_failures,
             R, a_true, p_m, v_m, a_m, R_m, w_m, log, prog, value, consts):
    """Steps ``k0 .. k1 - 1`` of simulate's loop, then the first half of step ``k1``.

    On entry the measurement buffers (``R ... w_m``, see :func:`_sense`) hold step
    ``k0``'s, as Python's ``controller.plan`` saw them, and ``x`` (17,) is the state at
    ``k0 dt_att``; on return they hold step ``k1``'s (``k1 <= n_steps``) for the next
    plan. ``k0 == k1`` only senses. ``F``, ``TAU`` (k1 - k0 + 1, 2 n_sub + 1, 3) are the
    disturbance at the RK4 stage times of steps ``k0 .. k1``.

    ``prog[0]`` is set to each step as it starts (so the rows written are ``log[:prog[0]]``
    if ``attitude_step`` raises), ``prog[1]`` to 1 once ``attitude_step`` has succeeded
    (``MPCController._have_prev``). Returns ``_OK`` or the code of the check that
    stopped the flight at step ``prog[0]``; ``value[0]`` is the speed or rate it reports.
    """
    rpm, torque, R_des = np.empty(4), np.empty(3), np.empty((3, 3))
    w_des, dw_des, p_des, v_des, a_des = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for k in range(k0, k1):
        prog[0] = k
        s = k - k0
        if k > k0:
            code = _sense(k, s, x, E, noisy, amp, F, mass, g, mixer, max_position, max_speed,
                          max_rate, R, a_true, p_m, v_m, a_m, R_m, w_m, value)
            if code != _OK:
                return code
        t = k * dt_att
        # MPCController._update_compiled
        thrust, saturated = attitude_step(
            t, R_m, w_m, Y[0, k], Y[1, k], Y[2, k], YL[0, k], YL[1, k], YL[2, k],
            t0, Ts, states, snaps, prog[1] != 0, y_buf, rpm_pred, rpm_rate,
            rpm, torque, R_des, w_des, dw_des, p_des, v_des, a_des, *consts)
        prog[1] = 1
        for i in range(4):
            if not math.isfinite(rpm[i]):
                return _BAD_RPM
        # sim._row
        r = log[k]
        r[0] = t
        for i in range(13):
            r[1 + i] = x[i]
        r[14], r[15], r[16], r[17] = D[0, k, 0], D[0, k, 1], D[0, k, 2], Y[0, k]
        for i in range(4):
            r[18 + i] = x[13 + i]
        for i in range(3):
            r[22 + i] = F[s, 0, i]
            r[25 + i] = TAU[s, 0, i]
            r[28 + i] = a_true[i]
        _euler_zxy(R, r, 31)
        for i in range(3):
            r[34 + i], r[37 + i], r[40 + i] = p_m[i], v_m[i], a_m[i]
        _euler_zxy(R_m, r, 43)
        for i in range(3):
            r[46 + i] = w_m[i]
            r[49 + i], r[52 + i], r[55 + i] = p_des[i], v_des[i], a_des[i]
        _euler_zxy(R_des, r, 58)
        for i in range(3):
            r[61 + i], r[64 + i] = w_des[i], dw_des[i]
        r[67] = thrust
        for i in range(3):
            r[68 + i] = torque[i]
        for i in range(4):
            r[71 + i] = rpm[i]
        r[75], r[76], r[77], r[78] = solver_ok, solve_ms, 1.0 if saturated else 0.0, mpc_failures
        if k == n_steps:
            return _OK
        x[:] = rk4_steps(x, rpm, dt_phys, n_sub, F[s], TAU[s], mass, g, J, Jinv, mixer, k_m,
                         w_min, w_max)
    prog[0] = k1
    return _sense(k1, k1 - k0, x, E, noisy, amp, F, mass, g, mixer, max_position, max_speed,
                  max_rate, R, a_true, p_m, v_m, a_m, R_m, w_m, value)


# ---------------------------------------------------------------------------
# Python side
# ---------------------------------------------------------------------------
def _reason(code, t, value, cfg):
    """The status string of sim._check_state (codes 1-4) or of the motor check (5)."""
    if code == _NONFINITE:
        return f"non-finite state at t={t:.3f} s"
    if code == _POSITION:
        return f"diverged at t={t:.3f} s: position beyond {cfg.max_position:g} m"
    if code == _SPEED:
        return f"diverged at t={t:.3f} s: speed {value:.3g} m/s above {cfg.max_speed:g}"
    if code == _RATE:
        return f"diverged at t={t:.3f} s: body rate {value:.3g} rad/s above {cfg.max_rate:g}"
    return f"controller stopped at t={t:.3f} s: non-finite motor command"


def _lead_yaws(reference, lead_time, dt, n):
    """(3, n) yaw, yaw rate, yaw acceleration at ``k dt + lead_time`` as the controller
    samples them (``reference.sample``: the table on the grid, the reference off it)."""
    Y = np.empty((3, n))
    for k in range(n):
        s = reference.sample(k * dt + lead_time)
        Y[:, k] = s.yaw, s.yaw_rate, s.yaw_acc
    return Y


class _PlanReference:
    """The flight's :class:`~quadmpc.references.TabulatedReference` with the horizon
    positions of every ``MPCController.plan`` computed up front in one vectorised call.

    ``plan`` at ``t`` asks ``positions(t + Ts * arange(1, N + 1))``; that block is
    precomputed for each plan time (the same floats, and ``positions`` is elementwise),
    and handed out only when the asked times equal it bit for bit; other times go to
    the reference. Saves one reference evaluation per MPC step (10-15 % of the loop).
    """

    def __init__(self, tab, plan_times, Ts, N):
        self._tab = tab
        self.duration = tab.duration
        self.sample, self.yaws = tab.sample, tab.yaws
        self._ts = plan_times[:, None] + Ts * np.arange(1, N + 1)  # MPCController.plan's ts
        self._pos = tab.positions(self._ts.ravel()).reshape(self._ts.shape + (3,))
        self.i = 0  # the current plan

    def positions(self, ts):
        ts = np.asarray(ts, dtype=float)
        if ts.shape == self._ts.shape[1:] and np.array_equal(ts, self._ts[self.i]):
            return self._pos[self.i].copy()
        return self._tab.positions(ts)


def simulate_compiled(vehicle, controller, reference, x0, config, noise, disturbance, seed):
    """:func:`quadmpc.sim.simulate` for a compiled :class:`MPCController` and the built-in
    sensor, with the attitude level and the plant in one compiled call per MPC interval.

    Parameters and result as :func:`~quadmpc.sim.simulate` (no ``sensor``): the same log
    to round-off and the same status. ``reference`` must be a position reference
    (``sample_many``), ``controller`` an ``MPCController`` with ``compiled`` true.
    """
    cfg = config
    if cfg.plant_backend != "numba":
        raise ValueError(f"simulate_compiled needs plant_backend 'numba', got {cfg.plant_backend!r}")
    if not getattr(controller, "compiled", False):
        raise ValueError("simulate_compiled needs an MPCController with compiled=True")
    from .control.controllers import MPCController
    overridden = [f for f in ("plan", "update", "_update_compiled")
                  if getattr(type(controller), f, None) is not getattr(MPCController, f)]
    if overridden:  # the kernel runs MPCController's own attitude step, not the override
        raise TypeError(f"{type(controller).__name__} overrides {', '.join(overridden)}: the compiled "
                        "loop would not call it; fly it with SimConfig(fast_loop=False)")
    plant = Plant(vehicle, cfg.dt_physics, disturbance, backend="numba")
    n_sub = int(round(cfg.dt_attitude / cfg.dt_physics))
    n_plan = int(round(cfg.dt_position / cfg.dt_attitude))
    n_steps = int(round(cfg.t_final / cfg.dt_attitude))
    dt = cfg.dt_attitude
    reference = TabulatedReference(reference, 0.0, dt, n_steps + 1)
    controller.reset()
    x = np.array(x0, dtype=float)
    wall0 = time.perf_counter()

    noisy = not noise.is_zero
    if noisy:  # row k: the 15 numbers Sensor.measure draws at step k
        E = rng_streams(seed, 1)[0].uniform(-1.0, 1.0, size=(n_steps + 1, 15))
    else:
        E = np.zeros((1, 15))
    amp = np.array([noise.position, noise.velocity, noise.acceleration, noise.attitude, noise.rate],
                   dtype=float)
    st = controller.mpc.settings
    plan_ref = _PlanReference(reference, np.arange(0, n_steps + 1, n_plan) * dt, st.Ts, st.N)
    if controller._consts is None:
        controller._consts = tuple(step_constants(controller))
    consts = controller._consts
    D, Y = reference._D, reference._Y
    YL = _lead_yaws(reference, controller.lead_time, dt, n_steps + 1) if controller.lead_time else Y
    m = controller.motors
    m.rpm, m.rate = np.ascontiguousarray(m.rpm, dtype=float), np.ascontiguousarray(m.rate, dtype=float)
    y_buf = controller._y_buf = np.ascontiguousarray(controller._y_buf, dtype=float)
    quiet = disturbance.force_W is None and disturbance.torque_B is None
    n_stage = 2 * n_sub + 1
    zeros = np.zeros((n_plan + 1, n_stage, 3))

    def stage_samples(k0, k1):  # force and torque of steps k0 .. k1 at their RK4 stage times
        if quiet:
            return zeros, zeros
        F, TAU = np.empty((k1 - k0 + 1, n_stage, 3)), np.empty((k1 - k0 + 1, n_stage, 3))
        for s, k in enumerate(range(k0, k1 + 1)):
            F[s], TAU[s] = plant._disturbance_samples(k * dt, n_sub)
        return F, TAU

    R, R_m = np.empty((3, 3)), np.empty((3, 3))
    a_true, p_m, v_m, a_m, w_m = (np.empty(3) for _ in range(5))
    log = np.empty((n_steps + 1, len(LOG_COLUMNS)))
    prog = np.array([0, int(bool(controller._have_prev))], dtype=np.int64)
    value = np.zeros(1)
    fixed = (n_steps, dt, x, E, noisy, amp, D, Y, YL)
    limits = (cfg.max_position, cfg.max_speed, cfg.max_rate, n_sub, cfg.dt_physics, *plant._consts)
    buffers = (R, a_true, p_m, v_m, a_m, R_m, w_m, log, prog, value, consts)

    status, n_rows = "ok", n_steps + 1
    code = _segment(0, 0, *fixed, *stage_samples(0, 0), *limits, *_NO_PLAN, y_buf, m.rpm, m.rate,
                    0.0, 0.0, 0.0, *buffers)  # senses step 0
    for i_plan, k0 in enumerate(range(0, n_steps + 1, n_plan)):
        if code != _OK:  # the check of step prog[0] (k0) failed
            break
        t = k0 * dt
        meas = Measurement(t, p_m.copy(), v_m.copy(), a_m.copy(), R_m.copy(), w_m.copy())
        plan_ref.i = i_plan
        try:
            controller.plan(t, meas, plan_ref)
        except (FloatingPointError, AllocationError) as e:
            status, n_rows = f"controller stopped at t={t:.3f} s: {e}", k0
            break
        k1 = min(k0 + n_plan, n_steps + 1)
        plan, fp = controller.plan_, controller._fast_plan
        try:
            code = _segment(k0, k1, *fixed, *stage_samples(k0, min(k1, n_steps)), *limits, *fp,
                            y_buf, m.rpm, m.rate, float(plan.status == "solved"),
                            1e3 * plan.solve_time, float(controller.mpc.n_failures), *buffers)
        except (FloatingPointError, AllocationError) as e:  # raised by attitude_step at step prog[0]
            k = int(prog[0])
            status, n_rows = f"controller stopped at t={k * dt:.3f} s: {e}", k
            break
        finally:
            controller._have_prev = bool(prog[1])
    if code != _OK:
        k = int(prog[0])
        status, n_rows = _reason(code, k * dt, float(value[0]), cfg), k
    wall = time.perf_counter() - wall0
    data = log[:n_rows] if n_rows == len(log) else log[:n_rows].copy()
    return FlightResult(FlightLog(data), status, getattr(controller, "name", ""), wall)


# Plan arguments of the sensing-only call (k0 == k1: never read)
_NO_PLAN = (0.0, 1.0, np.zeros((2, 3, 4)), np.zeros((1, 3)))
