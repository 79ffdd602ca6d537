""":meth:`LinearMPC.solve <quadmpc.control.mpc.LinearMPC.solve>` as one compiled function.

:func:`solve_mpc_nb` is the same solve, step for step, for the settings it covers
(:func:`compiled_solve_unsupported` names the others): the input check, Eq. (19)'s S
(:func:`~._kernel.snap_bounds`), the stage bounds (the fixed acceleration box of Eq. 17 and the
isotropic, thrust-aligned or staged snap box), the unconstrained shortcut (:func:`~._kernel.unconstrained`:
where U* meets every bound it is the constrained optimum), the QP vectors of the other axes
(:func:`~._kernel.qp_axis`), DAQP through its C library (:mod:`.daqp_c`), the relaxation of the
acceleration box and the fallback of :mod:`.fallback`, and the plan's states (Eq. 9,
:func:`~._kernel.propagate`). It calls the same compiled pieces and the same C solver on the same
numbers in the same order as the Python solve, so its plans equal the Python solve's bit for bit;
the Python solve stays the readable reference (tests/test_compiled_plan.py compares them).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..._nbvec import NB
from ._kernel import predicted_thrust_accel, propagate, qp_axis, snap_bounds, staged_limits, thrust_aligned_limits, \
    tracking_vector_nb, unconstrained
from .ball import BallConstants, BallWork, thrust_ball_nb
from .daqp_c import DAQPFunctions, DAQPModels, clock_nb, new_model_nb, solve_nb

__all__ = ["MPCConstants", "MPCSolveState", "solve_mpc_nb", "solve_mpc_full_nb", "reset_mpc_nb",
           "reset_mpc_on_nb", "compiled_solve_unsupported",
           "SNAP_ISOTROPIC", "SNAP_THRUST_ALIGNED", "SNAP_STAGED", "SOLVE_OK"]

SNAP_ISOTROPIC, SNAP_THRUST_ALIGNED, SNAP_STAGED = range(3)
"""``MPCSettings.snap_box`` as the compiled solve reads it."""
SNAP_BOXES = {"isotropic": SNAP_ISOTROPIC, "thrust-aligned": SNAP_THRUST_ALIGNED, "staged": SNAP_STAGED}
SOLVE_OK = -1
REF_DERIVATIVES = 7
"""Index of ``ref_derivatives`` in :data:`~quadmpc.interfaces.PLAN_INPUTS`."""
"""Return value of a solve whose inputs are finite; otherwise the index of the first non-finite
input among :data:`~quadmpc.interfaces.PLAN_INPUTS`, as ``LinearMPC.solve`` names it."""


def compiled_solve_unsupported(settings):
    """Why :func:`solve_mpc_nb` cannot stand in for ``LinearMPC.solve`` with ``settings``, or ""."""
    if settings.solver != "daqp":
        return f"solver {settings.solver!r} (the compiled solve calls DAQP)"
    if settings.box not in ("fixed", "ball"):
        return f"box {settings.box!r}"
    if settings.rate_limit > 0.0:
        return "a jerk box (rate_limit)"
    return ""


class MPCConstants(NamedTuple):
    """What :func:`solve_mpc_nb` reads and never writes (``LinearMPC``'s matrices and settings).

    ``K_ref``, ``K_x``, ``K_u``: the unconstrained minimiser's gains; ``Pa``, ``Ma``, ``Pj``,
    ``Mj``: the acceleration and jerk rows of Eq. (12); ``q_ref``, ``q_x``, ``q_u``: Eq. (21)'s
    linear-term maps; ``accel_lo``, ``accel_hi`` (N, 3) the fixed box, m/s^2; ``no_jerk`` (N, 3)
    inf; ``A`` (4, 4), ``B`` (4,) Eq. (10); ``Ts`` (s), ``g`` (m/s^2); the vehicle's ``k_f``,
    ``mass``, ``k_m``, ``omega_min``, ``omega_max`` (Eq. 19); ``rot`` (rad/s^2) the snap box's
    rotation limit ``rotation_share * alpha_max``; ``snap_box`` (:data:`SNAP_BOXES`);
    ``shortcut``; ``relaxed`` the stages :func:`~.fallback.relaxed_stages` drops; ``fns`` DAQP's
    C functions; ``tracking`` the reference feed-forward cost (``cost="reference"``: ``q_ref``
    maps [R; U_ref], :meth:`~.linear_mpc.LinearMPC.tracking_vector`); ``ball`` the thrust ball
    (``box="ball"``, :func:`~.ball.thrust_ball_nb` with ``ball_k``)."""

    K_ref: np.ndarray
    K_x: np.ndarray
    K_u: np.ndarray
    Pa: np.ndarray
    Ma: np.ndarray
    Pj: np.ndarray
    Mj: np.ndarray
    q_ref: np.ndarray
    q_x: np.ndarray
    q_u: np.ndarray
    accel_lo: np.ndarray
    accel_hi: np.ndarray
    no_jerk: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Ts: float
    g: float
    k_f: float
    mass: float
    k_m: float
    omega_min: float
    omega_max: float
    rot: float
    snap_box: int
    shortcut: bool
    relaxed: np.ndarray
    fns: DAQPFunctions
    tracking: bool
    ball: bool
    ball_k: BallConstants


class MPCSolveState(NamedTuple):
    """What :func:`solve_mpc_nb` carries from one solve to the next, and its scratch.

    Attributes
    ----------
    models : DAQPModels
        The three axes' DAQP workspaces (their working sets are the warm start).
    have_prev : (1,)
        1 once a plan was made since the last reset.
    prev_snaps : (N, 3), m/s^4; u_prev : (3,)
        The last plan's snaps and its first snap u(k-1).
    states : (N+1, 3, 4)
        The last plan's states (Eq. 9), per axis [p, v, a, j]; ``no_states`` zeros.
    counts : (3,)
        Failed axis solves and solves since the reset; failed axes of the last solve.
    solve_time : (1,) s
        Wall time of the last solve (NaN without a clock).
    x, c, limits, lo, hi, snaps, free, q, l, u, l_r, u_r, U, ts : scratch
    """

    models: DAQPModels
    have_prev: np.ndarray
    prev_snaps: np.ndarray
    u_prev: np.ndarray
    states: np.ndarray
    no_states: np.ndarray
    counts: np.ndarray
    solve_time: np.ndarray
    x: np.ndarray
    c: np.ndarray
    limits: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    snaps: np.ndarray
    free: np.ndarray
    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    l_r: np.ndarray
    u_r: np.ndarray
    U: np.ndarray
    ts: np.ndarray
    u_ref_prev: np.ndarray
    has_u_ref: np.ndarray
    cost: np.ndarray
    d: np.ndarray
    off: np.ndarray
    no_D: np.ndarray
    ball: BallWork


def mpc_solve_state(models, N, n_cost, ball):
    """A :class:`MPCSolveState` for horizon ``N`` around ``models``, ``n_cost`` reference rows of
    the linear term (N, or 5N with the feed-forward cost) and the thrust ball's scratch ``ball``
    (reset it before use).

    Besides :class:`MPCSolveState`'s: ``u_ref_prev`` (3,) the reference's snap before the next
    solve (m/s^4) and ``has_u_ref`` (1,) whether there is one (the feed-forward cost's d =
    u(k-1) - u_ref(k-1)); scratch ``cost`` (n_cost, 3), ``d`` (3,), ``off`` (3,), ``no_D``."""
    m = 2 * N
    return MPCSolveState(models, np.zeros(1), np.zeros((N, 3)), np.zeros(3), np.zeros((N + 1, 3, 4)),
                         np.zeros((N + 1, 3, 4)), np.zeros(3), np.full(1, np.nan), np.zeros((3, 4)),
                         np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3)),
                         np.zeros(3, dtype=np.bool_),
                         np.zeros(N), np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(N),
                         np.zeros(2, dtype=np.int64), np.zeros(3), np.zeros(1), np.zeros((n_cost, 3)), np.zeros(3),
                         np.zeros(3), np.zeros((1, 1, 1)), ball)


@njit(**NB)
def reset_mpc_nb(k, s):
    """``LinearMPC.reset()``: no previous plan, u(k-1) = 0, zero counters, fresh DAQP workspaces.
    Returns the lowest setup flag (negative: a setup failed)."""
    s.have_prev[0] = 0.0
    s.u_prev[:] = 0.0
    s.has_u_ref[0] = 0.0
    s.counts[:] = 0.0
    worst = 1
    for i in range(3):
        worst = min(worst, new_model_nb(k.fns, s.models, i))
    return worst


@njit(**NB)
def reset_mpc_on_nb(k, s, u_prev):
    """``LinearMPC.reset(u_prev)``: as :func:`reset_mpc_nb`, with the snap applied before the next
    solve ``u_prev`` (3,), m/s^4, the reference's own (``u_ref_prev`` too)."""
    worst = reset_mpc_nb(k, s)
    for i in range(3):
        s.u_prev[i] = u_prev[i]
        s.u_ref_prev[i] = u_prev[i]
    s.has_u_ref[0] = 1.0
    return worst


@njit(**NB)
def _finite3(a):
    return np.isfinite(a[0]) and np.isfinite(a[1]) and np.isfinite(a[2])


@njit(**NB)
def _check_inputs(p, v, a, j, ref, rpm, rate):
    """The index of the first non-finite input (``_inputs``' order), or SOLVE_OK."""
    if not _finite3(p):
        return 0
    if not _finite3(v):
        return 1
    if not _finite3(a):
        return 2
    if not _finite3(j):
        return 3
    for r in range(ref.shape[0]):
        if not _finite3(ref[r]):
            return 4
    for i in range(4):
        if not np.isfinite(rpm[i]):
            return 5
    for i in range(4):
        if not np.isfinite(rate[i]):
            return 6
    return SOLVE_OK


@njit(**NB)
def _valid_qp(q, l, u):
    """Not ``fallback.invalid_qp_data``: a finite cost, no NaN bound, l <= u."""
    for r in range(q.shape[0]):
        if not np.isfinite(q[r]):
            return False
    for r in range(l.shape[0]):
        if np.isnan(l[r]) or np.isnan(u[r]) or l[r] > u[r]:
            return False
    return True


@njit(**NB)
def _finite(U):
    for r in range(U.shape[0]):
        if not np.isfinite(U[r]):
            return False
    return True


@njit(**NB)
def _recover_axis(k, s, i, N, relax):
    """``fallback.recover_axis`` for axis ``i`` (no jerk box): the relaxed acceleration box on
    successive stages, else the previous plan shifted, else zero snap; the snaps into
    ``s.snaps[:, i]``."""
    md, fns = s.models, k.fns
    any_finite = False
    for r in range(N):
        if np.isfinite(s.l[r]):
            any_finite = True
            break
    if relax and any_finite:
        for n_relaxed in k.relaxed:
            for r in range(s.l.shape[0]):
                s.l_r[r], s.u_r[r] = s.l[r], s.u[r]
            for r in range(n_relaxed):
                s.l_r[r] = -np.inf
                s.u_r[r] = np.inf
            new_model_nb(fns, md, i)                  # backend.reset()
            ok, _, _, _ = solve_nb(fns, md, i, s.q, s.l_r, s.u_r, s.U)
            if ok and _finite(s.U):
                for r in range(N):
                    s.snaps[r, i] = s.U[r]
                return
    if s.have_prev[0] != 0.0:       # fallback.shifted
        for r in range(N - 1):
            s.snaps[r, i] = s.prev_snaps[r + 1, i]
        s.snaps[N - 1, i] = s.prev_snaps[N - 1, i]
    else:
        for r in range(N):
            s.snaps[r, i] = 0.0
    new_model_nb(fns, md, i)                          # a failed iterate is a poor warm start


@njit(**NB)
def solve_mpc_nb(t, p, v, a, j, ref, rpm, rate, k, s, has_offset, offset):
    """``LinearMPC.solve(t, p, v, a, j, ref, rpm, rate, accel_offset=offset if has_offset else
    None)`` for the settings of ``k`` (:func:`solve_mpc_full_nb` without ``ref_derivatives`` and
    ``thrust_scale``)."""
    return solve_mpc_full_nb(t, p, v, a, j, ref, s.no_D, rpm, rate, k, s, has_offset, offset, 1.0)


@njit(**NB)
def solve_mpc_full_nb(t, p, v, a, j, ref, D, rpm, rate, k, s, has_offset, offset, scale):
    """``LinearMPC.solve(t, p, v, a, j, ref, rpm, rate, accel_offset=offset if has_offset else
    None, ref_derivatives=D, thrust_scale=scale)`` for the settings of ``k``: the plan's snaps
    into ``s.snaps``, its states into ``s.states``, the counters into ``s.counts``. Returns
    SOLVE_OK or the index of the first non-finite input of
    :data:`~quadmpc.interfaces.PLAN_INPUTS` (then nothing is changed); ``D`` (5, N+1, 3) is
    read only with the feed-forward cost (``k.tracking``)."""
    t_start = clock_nb(k.fns, s.ts)
    N = s.snaps.shape[0]
    bad = _check_inputs(p, v, a, j, ref, rpm, rate)
    if bad != SOLVE_OK:
        return bad
    if k.tracking:      # LinearMPC._cost_inputs: [R; U_ref] and d = u(k-1) - u_ref(k-1)
        if not tracking_vector_nb(D, k.Ts, s.cost):
            return REF_DERIVATIVES
        cost_ref = s.cost
        for i in range(3):
            u_ref_prev = s.u_ref_prev[i] if s.has_u_ref[0] != 0.0 else s.cost[4 * N, i]
            s.d[i] = s.u_prev[i] - u_ref_prev
    else:
        cost_ref = ref
        for i in range(3):
            s.d[i] = s.u_prev[i]
    x = s.x
    for i in range(3):
        x[i, 0], x[i, 1], x[i, 2], x[i, 3] = p[i], v[i], a[i], j[i]
    S_hi, S_lo = snap_bounds(rpm, rate, k.k_f, k.mass, k.k_m, k.omega_min, k.omega_max)
    S_half = max(S_hi, -S_lo, 0.0)                    # constraints.snap_bound
    have = s.have_prev[0] != 0.0
    S_stage = s.limits
    if k.snap_box == SNAP_ISOTROPIC:                  # LinearMPC.stage_bounds
        S_stage[:] = S_half
    else:
        predicted_thrust_accel(ref, s.states if have else s.no_states, have, k.Ts, k.g, s.c, True)
        if k.snap_box == SNAP_STAGED:
            staged_limits(s.c, s.states if have else s.no_states, have, k.g, k.k_f, k.mass, k.k_m, k.omega_min,
                          k.omega_max, k.rot, S_stage)
        else:
            thrust_aligned_limits(s.c, S_half, k.rot, S_stage)
    lo, hi, J = k.accel_lo, k.accel_hi, k.no_jerk
    scaled = scale != 1.0
    if scaled or has_offset:     # the bounds on c = a + g z_w scale with the thrust, then shift by the offset
        for r in range(N):
            for i in range(3):
                gz = k.g if i == 2 else 0.0
                l_, h_ = k.accel_lo[r, i], k.accel_hi[r, i]
                if scaled:
                    l_, h_ = (l_ + gz) * scale - gz, (h_ + gz) * scale - gz
                    S_stage[r, i] = S_stage[r, i] * scale
                if has_offset:
                    l_, h_ = l_ + offset[i], h_ + offset[i]
                s.lo[r, i], s.hi[r, i] = l_, h_
        lo, hi = s.lo, s.hi
    for i in range(3):
        s.off[i] = offset[i] if has_offset else 0.0
    snaps, free = s.snaps, s.free
    if k.shortcut:      # without an active constraint the unconstrained minimiser is the exact solution
        unconstrained(k.K_ref, k.K_x, k.K_u, k.Pa, k.Ma, lo, hi, S_stage, cost_ref, x, s.d, snaps, free, k.Pj,
                      k.Mj, J, False)
    else:
        free[:] = False
    n_failed = 0
    for i in range(3):
        if free[i]:
            continue
        qp_axis(i, x, cost_ref, s.d, k.q_ref, k.q_x, k.q_u, k.Ma, lo, hi, S_stage, s.q, s.l, s.u, k.Mj, J)
        valid = _valid_qp(s.q, s.l, s.u)
        ok = False
        if valid:
            ok, _, _, _ = solve_nb(k.fns, s.models, i, s.q, s.l, s.u, s.U)
            ok = ok and _finite(s.U)
        if ok:
            for r in range(N):
                snaps[r, i] = s.U[r]
            continue
        _recover_axis(k, s, i, N, valid)
        n_failed += 1
    if k.ball and n_failed == 0:     # LinearMPC._thrust_ball
        ok, _ = thrust_ball_nb(k.ball_k, s.ball, k.fns, snaps, x, ref, s.off, cost_ref, s.d, k.q_ref, k.q_x, k.q_u,
                               k.Pa, k.Ma, k.Pj, k.Mj, lo, hi, S_stage, J, s.states if have else s.no_states, have,
                               k.A, k.B, scale)
        if not ok:
            n_failed += 1
    s.counts[0] += n_failed
    s.counts[1] += 1.0
    s.counts[2] = n_failed
    for r in range(N):
        for i in range(3):
            s.prev_snaps[r, i] = snaps[r, i]
    for i in range(3):
        s.u_prev[i] = snaps[0, i]
    if k.tracking:
        for i in range(3):
            s.u_ref_prev[i] = s.cost[4 * N, i]
        s.has_u_ref[0] = 1.0
    propagate(x, snaps, k.A, k.B, s.states)          # Eq. (9): the plan's states
    s.have_prev[0] = 1.0
    s.solve_time[0] = clock_nb(k.fns, s.ts) - t_start
    return SOLVE_OK
