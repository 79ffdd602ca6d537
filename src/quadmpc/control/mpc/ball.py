"""The thrust ball: Eqs. (16)-(17) as the bound on the thrust *magnitude* (``box="ball"``).

Eq. (16) bounds the collective thrust, T in [T_min, T_max]; with c = a + g z_w - d (the thrust
acceleration, d a known external acceleration) that is ``|c| <= T_max / m``, a ball, not a box.
The per-axis boxes of :mod:`.constraints` are inscribed in it and leave its rim unused: on the
acrobatic loop of Eq. (47), whose bottom needs |c| = 67.1 m/s^2 against T_max / m = 64.7, the
adaptive box gave at most 0.98 of the thrust along the predicted direction and 0.115 of it
across, and the plan-only floor of the feed-forward cost over 4-8 s was [0.0095, 0, 0.044] m^2
(docs/design/robust.md "Thrust ball and the staged Eq. (19) box").

Here the ball is linearised per stage about the thrust direction the previous plan predicts
there (the reference's at the first solve): ``n_s . c_s <= Tm`` (the tangent half-space at
``Tm n_s``), together with the ball's bounding box per axis (``|c_i| <= Tm``; upright also
``c_z >= T_min / m``). The half-space is exact along n_s and admits |c| up to Tm / cos(delta)
at an angle delta from it (0.4 % at 5 degrees); the motor allocation absorbs that. The
half-spaces couple the three axes, so the axes' QPs are solved separately first (the shortcut
and the per-axis QPs of :class:`~quadmpc.control.mpc.LinearMPC`, with the bounding box); only
when their plan leaves a half-space is the coupled QP of the three axes solved (DAQP, 3N
variables), with every per-axis row and the N half-spaces. A per-axis plan that meets the
half-spaces is the coupled QP's solution: it minimises a relaxation of it and is feasible.
"""
from __future__ import annotations

import numpy as np

__all__ = ["predicted_directions", "half_space_rows", "thrust_rate_rows", "tilt_rows", "violates", "solve_coupled",
           "BALL_TOL", "BallConstants", "BallWork", "ball_constants", "ball_work", "thrust_ball_nb"]

BALL_TOL = 1e-9
"""Relative slack (of Tm) within which a per-axis plan counts as inside the half-spaces."""


def predicted_directions(ref_positions, prev_states, Ts, g, offset, magnitudes=False):
    """Unit thrust directions (N, 3) per stage a(k+1) ... a(k+N): the previous plan's
    c = a + g z_w - offset one step on (its states (N+1, 3, 4) at samples 2 ... N, the last
    repeated), or, without one, the reference's (second differences of ``ref_positions``
    (N, 3), the end rows repeated). With ``magnitudes`` also |c| (N,), m/s^2."""
    N = ref_positions.shape[0]
    if prev_states is not None:
        idx = np.minimum(np.arange(N) + 2, N)
        c = prev_states[idx, :, 2].copy()
    else:
        k = np.clip(np.arange(N), 1, N - 2)
        c = (ref_positions[k + 1] - 2.0 * ref_positions[k] + ref_positions[k - 1]) / (Ts * Ts)
    c[:, 2] += g
    c -= np.asarray(offset, dtype=float)
    n = np.linalg.norm(c, axis=1, keepdims=True)
    out = np.where(n > 1e-9, c / np.maximum(n, 1e-300), np.array([0.0, 0.0, 1.0]))
    return (out, n[:, 0]) if magnitudes else out


def half_space_rows(directions, Pa, Ma, x, g, offset, Tm):
    """The N half-spaces ``n_s . c_s <= Tm`` as rows of the coupled QP over [U_x; U_y; U_z]:
    A (N, 3N) and the upper bound b (N,), with c_s = Pa[s] U_i + Ma[s] x_i (+ g on z) - offset_i."""
    N = directions.shape[0]
    A = np.empty((N, 3 * N))
    free = np.zeros(N)
    for i in range(3):
        A[:, i * N:(i + 1) * N] = directions[:, i:i + 1] * Pa
        free += directions[:, i] * (Ma @ x[i] + (g if i == 2 else 0.0) - offset[i])
    return A, Tm - free


def thrust_rate_rows(directions, magnitudes, Pj, Mj, x, vehicle, share, mass=None):
    """The thrust-rate half-spaces ``-J_down <= n_s . j_s <= J_up`` per stage as rows over
    [U_x; U_y; U_z]: A (N, 3N), lower and upper bounds (N,) (m/s^3).

    With first-order motors, omega' = k_m (omega_cmd - omega), four equal rotors at the speed
    omega_s that gives the predicted |c_s| (m |c| = 4 k_f omega^2) can change the thrust at most
    at 8 k_f omega_s k_m (omega_max - omega_s) up and 8 k_f omega_s k_m (omega_s - omega_min)
    down (N/s); ``share`` of that is planned (the rest is the attitude's). The component of the
    jerk along the thrust, n . j, is the rate of |c|: so a plan near full thrust rises no faster
    than the motors can follow (Eqs. 19-20 bound the thrust's second derivative instead).
    ``mass`` (default the vehicle's) is the mass of a vehicle whose thrust is its model's:
    m / s for a thrust s times the model's."""
    v = vehicle
    m = v.mass if mass is None else float(mass)
    N = directions.shape[0]
    w = np.clip(np.sqrt(m * magnitudes / (4.0 * v.k_f)), v.omega_min, v.omega_max)
    up = share * 8.0 * v.k_f * w * v.k_m * (v.omega_max - w) / m
    down = share * 8.0 * v.k_f * w * v.k_m * (w - v.omega_min) / m
    A = np.empty((N, 3 * N))
    free = np.zeros(N)
    for i in range(3):
        A[:, i * N:(i + 1) * N] = directions[:, i:i + 1] * Pj
        free += directions[:, i] * (Mj @ x[i])
    return A, -down - free, up - free


def tilt_rows(ref_positions, prev_states, Ts, g, offset, Pa, Ma, x, tan_max):
    """The tilt half-spaces of upright flight, ``h_s . c_xy <= tan(max_tilt) c_z`` per stage,
    as rows over [U_x; U_y; U_z]: A (N, 3N) and the upper bound b (N,). h_s is the horizontal
    direction of the predicted thrust acceleration (:func:`predicted_directions`' c); where it
    has no horizontal part the row is void (b = inf). Together with the thrust ball this bounds
    the tilt the plan asks for to ``max_tilt`` along the predicted heading of the tilt."""
    dirs = predicted_directions(ref_positions, prev_states, Ts, g, offset)
    N = dirs.shape[0]
    hn = np.hypot(dirs[:, 0], dirs[:, 1])
    h = np.where(hn[:, None] > 1e-6, dirs[:, :2] / np.maximum(hn[:, None], 1e-300), 0.0)
    A = np.empty((N, 3 * N))
    A[:, :N] = h[:, 0:1] * Pa
    A[:, N:2 * N] = h[:, 1:2] * Pa
    A[:, 2 * N:] = -tan_max * Pa
    free = (h[:, 0] * (Ma @ x[0] - offset[0]) + h[:, 1] * (Ma @ x[1] - offset[1])
            - tan_max * (Ma @ x[2] + g - offset[2]))
    b = np.where(hn > 1e-6, -free, np.inf)
    return A, b


def violates(A, b, snaps, Tm, lower=None):
    """Whether the per-axis plan ``snaps`` (N, 3) leaves a coupled row's bounds (beyond
    BALL_TOL Tm): ``A U <= b`` and, if given, ``A U >= lower``."""
    U = np.concatenate([snaps[:, 0], snaps[:, 1], snaps[:, 2]])
    AU = A @ U
    if np.any(AU > b + BALL_TOL * Tm):
        return True
    return lower is not None and bool(np.any(AU < lower - BALL_TOL * Tm))


def solve_coupled(hessian, q, C, l, u, A, b, max_iter, lower=None):
    """The coupled QP: min sum_i (0.5 U_i' H U_i + q_i' U_i) s.t. l_i <= C U_i <= u_i (each
    axis's rows) and lower <= A [U_x; U_y; U_z] <= b, with DAQP (built for this solve).

    The rows of C that are rows of the identity (Eq. 19's snap box: rows N ... 2N-1 of
    ``LinearMPC.constraint_matrix``) are given to DAQP as simple bounds on U, which it keeps
    out of its dense row work; the others are general rows.

    Returns ``(snaps (N, 3), ok, status text)``.
    """
    import daqp
    N = hessian.shape[0]
    m = C.shape[0]
    simple = np.zeros(m, dtype=bool)
    if m >= 2 * N and np.array_equal(C[N:2 * N], np.eye(N)):
        simple[N:2 * N] = True
    G = C[~simple]
    mg = G.shape[0]
    H3 = np.zeros((3 * N, 3 * N))
    C3 = np.zeros((3 * mg + A.shape[0], 3 * N))
    for i in range(3):
        H3[i * N:(i + 1) * N, i * N:(i + 1) * N] = hessian
        C3[i * mg:(i + 1) * mg, i * N:(i + 1) * N] = G
    C3[3 * mg:] = A
    clip_hi = lambda v: np.minimum(v, 1e30)  # noqa: E731 - DAQP's "no bound" is 1e30
    clip_lo = lambda v: np.maximum(v, -1e30)  # noqa: E731
    low = np.full(A.shape[0], -1e30) if lower is None else clip_lo(lower)
    # simple bounds first (the snaps of x, y, z in U's order), then the general rows
    hi = np.concatenate([clip_hi(np.concatenate([u[i][simple] for i in range(3)])) if simple.any() else np.empty(0),
                         clip_hi(np.concatenate([u[i][~simple] for i in range(3)])), b])
    lo = np.concatenate([clip_lo(np.concatenate([l[i][simple] for i in range(3)])) if simple.any() else np.empty(0),
                         clip_lo(np.concatenate([l[i][~simple] for i in range(3)])), low])
    if not simple.any():
        hi, lo = hi[0:], lo[0:]
    f = np.concatenate([q[0], q[1], q[2]])
    x, _, flag, _ = daqp.solve(H3, f, C3, hi, lo, iter_limit=max_iter)
    x = np.asarray(x, dtype=float)
    ok = flag == 1 and bool(np.all(np.isfinite(x)))
    return x.reshape(3, N).T.copy(), ok, ("solved" if ok else f"coupled QP exit flag {flag}")


# ---------------------------------------------------------------------------------------
# Compiled form (numba): the check of a per-axis plan against the coupled rows, without
# building them (most plans meet them; the rows are built only for the coupled QP).
# ---------------------------------------------------------------------------------------
from numba import njit  # noqa: E402


@njit(cache=True)
def direction_nb(ref, prev_states, have_prev, Ts, g, off, s):
    """predicted_directions' direction and |c| at stage s (a tuple and a float)."""
    N = ref.shape[0]
    if have_prev:
        kp = min(s + 2, N)
        c0, c1, c2 = prev_states[kp, 0, 2], prev_states[kp, 1, 2], prev_states[kp, 2, 2]
    else:
        k = min(max(s, 1), N - 2)
        h2 = Ts * Ts
        c0 = (ref[k + 1, 0] - 2.0 * ref[k, 0] + ref[k - 1, 0]) / h2
        c1 = (ref[k + 1, 1] - 2.0 * ref[k, 1] + ref[k - 1, 1]) / h2
        c2 = (ref[k + 1, 2] - 2.0 * ref[k, 2] + ref[k - 1, 2]) / h2
    c0, c1, c2 = c0 - off[0], c1 - off[1], c2 + g - off[2]
    n = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if n > 1e-9:
        return (c0 / n, c1 / n, c2 / n), n
    return (0.0, 0.0, 1.0), n


@njit(cache=True)
def coupled_violation_nb(states, ref, prev_states, have_prev, Ts, g, off, Tm, rate_share, k_f, mass, k_m, w_min,
                         w_max, tan_tilt, tilt_rows, tol):
    """Whether a plan with ``states`` (N+1, 3, 4) leaves a row of :func:`half_space_rows`,
    :func:`thrust_rate_rows` (``rate_share > 0``) or :func:`tilt_rows` (``tilt_rows``), beyond
    ``tol`` (m/s^2 or m/s^3)."""
    N = ref.shape[0]
    for s in range(N):
        n, mag = direction_nb(ref, prev_states, have_prev, Ts, g, off, s)
        a0, a1, a2 = states[s + 1, 0, 2], states[s + 1, 1, 2], states[s + 1, 2, 2]
        c0, c1, c2 = a0 - off[0], a1 - off[1], a2 + g - off[2]
        if n[0] * c0 + n[1] * c1 + n[2] * c2 > Tm + tol:
            return True
        if rate_share > 0.0:
            w = min(max(np.sqrt(mass * mag / (4.0 * k_f)), w_min), w_max)
            up = rate_share * 8.0 * k_f * w * k_m * (w_max - w) / mass
            down = rate_share * 8.0 * k_f * w * k_m * (w - w_min) / mass
            jn = n[0] * states[s + 1, 0, 3] + n[1] * states[s + 1, 1, 3] + n[2] * states[s + 1, 2, 3]
            if jn > up + tol or jn < -down - tol:
                return True
        if tilt_rows:
            hn = np.sqrt(n[0] * n[0] + n[1] * n[1])
            if hn > 1e-6 and (n[0] * c0 + n[1] * c1) / hn > tan_tilt * c2 + tol:
                return True
    return False


# ---------------------------------------------------------------------------------------
# Compiled form (numba): the coupled QP's rows and its solve, for both solves (LinearMPC.solve
# and the compiled solve): the numpy functions above are their readable reference
# (tests/test_compiled_plan.py compares them).
# ---------------------------------------------------------------------------------------
from typing import NamedTuple  # noqa: E402

from ._kernel import propagate, qp_axis  # noqa: E402
from .daqp_c import DAQP_INF, EXIT_SOLVED, daqp_one_shot, quadprog_nb  # noqa: E402


class BallConstants(NamedTuple):
    """What :func:`thrust_ball_nb` reads: the thrust ball's settings (``thrust_fraction``,
    ``thrust_rate_share``, ``tan(max_tilt)`` and whether the tilt rows apply), the vehicle's
    ``thrust_max`` (N), ``mass`` (kg), ``k_f``, ``k_m``, ``omega_min``, ``omega_max``, the step
    ``Ts`` (s), ``g``, the MPC's Hessian (N, N) and the rows of its constraint matrix that are
    not Eq. (19)'s identity (``general``, (mg, N), with their indices ``general_rows``)."""

    thrust_fraction: float
    thrust_max: float
    mass: float
    rate_share: float
    tan_tilt: float
    tilted: bool
    k_f: float
    k_m: float
    omega_min: float
    omega_max: float
    Ts: float
    g: float
    hessian: np.ndarray
    general: np.ndarray
    general_rows: np.ndarray


class BallWork(NamedTuple):
    """Scratch of :func:`thrust_ball_nb`: the plan's states (N+1, 3, 4), the three axes' QP
    vectors q (3, N), l and u (3, rows), the directions (N, 3) and magnitudes (N,) of the
    predicted thrust, and the coupled QP's DAQP buffers (:class:`~.daqp_c.DAQPOneShot`)."""

    states: np.ndarray
    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    dirs: np.ndarray
    mags: np.ndarray
    qp: object


def ball_constants(settings, vehicle, hessian, constraint_matrix, Ts, g):
    """The :class:`BallConstants` of an MPC with these ``settings`` and matrices."""
    st, v, N = settings, vehicle, settings.N
    if not np.array_equal(constraint_matrix[N:2 * N], np.eye(N)):
        raise ValueError("the thrust ball's coupled QP takes rows N ... 2N-1 as Eq. (19)'s identity")
    rows = np.array([r for r in range(constraint_matrix.shape[0]) if not N <= r < 2 * N], dtype=np.int64)
    tilted = st.max_tilt < 90.0 and not st.inverted
    return BallConstants(float(st.thrust_fraction), float(v.thrust_max), float(v.mass), float(st.thrust_rate_share),
                         float(np.tan(np.radians(st.max_tilt))) if tilted else 0.0, bool(tilted), float(v.k_f),
                         float(v.k_m), float(v.omega_min), float(v.omega_max), float(Ts), float(g),
                         np.ascontiguousarray(hessian), np.ascontiguousarray(constraint_matrix[rows]), rows)


def ball_work(settings, n_rows):
    """Fresh :class:`BallWork` for horizon ``settings.N`` and QPs of ``n_rows`` rows per axis."""
    N = settings.N
    mg = n_rows - N
    n_coupled = 3 * N if settings.thrust_rate_share > 0.0 else 2 * N
    n_coupled += N   # the tilt rows (unused upright at 90 degrees)
    m = 3 * N + 3 * mg + n_coupled
    return BallWork(np.zeros((N + 1, 3, 4)), np.zeros((3, N)), np.zeros((3, n_rows)), np.zeros((3, n_rows)),
                    np.zeros((N, 3)), np.zeros(N), daqp_one_shot(3 * N, m, 3 * N, settings.max_iter))


@njit(cache=True)
def _free_rows(M, x, i, s):
    """Row s of M @ x[i] (M (N, 4)), summed left to right."""
    return M[s, 0] * x[i, 0] + M[s, 1] * x[i, 1] + M[s, 2] * x[i, 2] + M[s, 3] * x[i, 3]


@njit(cache=True)
def thrust_ball_nb(kb, w, fns, snaps, x, ref, off, cost_ref, u_prev, q_ref, q_x, q_u, Pa, Ma, Pj, Mj, lo, hi,
                   S_stage, J_stage, prev_states, have_prev, A, B, scale):
    """``LinearMPC._thrust_ball``: if the per-axis plan ``snaps`` (N, 3) leaves a half-space of
    the thrust ball (or a thrust-rate or tilt row) beyond BALL_TOL, replace it in place by the
    coupled QP's solution (:func:`solve_coupled` on the rows of :func:`half_space_rows`,
    :func:`thrust_rate_rows`, :func:`tilt_rows`). Returns (ok, DAQP exit flag): ok False means
    the coupled solve failed and the per-axis plan is kept (flag 1 with no violation)."""
    N = snaps.shape[0]
    Tm = scale * kb.thrust_fraction * kb.thrust_max / kb.mass
    mass = kb.mass / scale
    propagate(x, snaps, A, B, w.states)
    if not coupled_violation_nb(w.states, ref, prev_states, have_prev, kb.Ts, kb.g, off, Tm, kb.rate_share, kb.k_f,
                                mass, kb.k_m, kb.omega_min, kb.omega_max, kb.tan_tilt, kb.tilted, BALL_TOL * Tm):
        return True, EXIT_SOLVED
    b = w.qp
    n3 = 3 * N
    G = kb.general
    mg = G.shape[0]
    for s in range(N):    # predicted_directions, with magnitudes
        d, n = direction_nb(ref, prev_states, have_prev, kb.Ts, kb.g, off, s)
        w.dirs[s, 0], w.dirs[s, 1], w.dirs[s, 2] = d[0], d[1], d[2]
        w.mags[s] = n
    for i in range(3):    # each axis's QP vectors
        qp_axis(i, x, cost_ref, u_prev, q_ref, q_x, q_u, Ma, lo, hi, S_stage, w.q[i], w.l[i], w.u[i], Mj, J_stage)
    b.H[:, :] = 0.0
    b.A[:, :] = 0.0
    for i in range(3):    # block diagonal H, the axes' general rows
        for r in range(N):
            for c in range(N):
                b.H[i * N + r, i * N + c] = kb.hessian[r, c]
        for r in range(mg):
            for c in range(N):
                b.A[i * mg + r, i * N + c] = G[r, c]
    # bounds: the simple bounds (Eq. 19's rows, x, y, z in U's order), then the general rows, clipped
    for i in range(3):
        for r in range(N):
            hi_ = w.u[i, N + r]
            lo_ = w.l[i, N + r]
            b.bupper[i * N + r] = hi_ if hi_ < DAQP_INF else DAQP_INF
            b.blower[i * N + r] = lo_ if lo_ > -DAQP_INF else -DAQP_INF
        for r in range(mg):
            row = kb.general_rows[r]
            hi_ = w.u[i, row]
            lo_ = w.l[i, row]
            b.bupper[n3 + i * mg + r] = hi_ if hi_ < DAQP_INF else DAQP_INF
            b.blower[n3 + i * mg + r] = lo_ if lo_ > -DAQP_INF else -DAQP_INF
    row = 3 * mg          # the coupled rows: the half-spaces n_s . c_s <= Tm
    m = n3 + row
    for s in range(N):
        free = 0.0
        for i in range(3):
            di = w.dirs[s, i]
            for c in range(N):
                b.A[row + s, i * N + c] = di * Pa[s, c]
            free += di * (_free_rows(Ma, x, i, s) + (kb.g if i == 2 else 0.0) - off[i])
        b.bupper[m + s] = Tm - free
        b.blower[m + s] = -DAQP_INF
    row += N
    m += N
    if kb.rate_share > 0.0:   # the motors' thrust rate
        for s in range(N):
            wv = min(max(np.sqrt(mass * w.mags[s] / (4.0 * kb.k_f)), kb.omega_min), kb.omega_max)
            up = kb.rate_share * 8.0 * kb.k_f * wv * kb.k_m * (kb.omega_max - wv) / mass
            down = kb.rate_share * 8.0 * kb.k_f * wv * kb.k_m * (wv - kb.omega_min) / mass
            free = 0.0
            for i in range(3):
                di = w.dirs[s, i]
                for c in range(N):
                    b.A[row + s, i * N + c] = di * Pj[s, c]
                free += di * _free_rows(Mj, x, i, s)
            lo_ = -down - free
            b.bupper[m + s] = up - free
            b.blower[m + s] = lo_ if lo_ > -DAQP_INF else -DAQP_INF
        row += N
        m += N
    if kb.tilted:             # the tilt half-spaces
        t = kb.tan_tilt
        for s in range(N):
            d0, d1 = w.dirs[s, 0], w.dirs[s, 1]
            hn = np.hypot(d0, d1)
            h0, h1 = (d0 / max(hn, 1e-300), d1 / max(hn, 1e-300)) if hn > 1e-6 else (0.0, 0.0)
            for c in range(N):
                b.A[row + s, c] = h0 * Pa[s, c]
                b.A[row + s, N + c] = h1 * Pa[s, c]
                b.A[row + s, 2 * N + c] = -t * Pa[s, c]
            free = (h0 * (_free_rows(Ma, x, 0, s) - off[0]) + h1 * (_free_rows(Ma, x, 1, s) - off[1])
                    - t * (_free_rows(Ma, x, 2, s) + kb.g - off[2]))
            b.bupper[m + s] = -free if hn > 1e-6 else np.inf
            b.blower[m + s] = -DAQP_INF
        row += N
        m += N
    for i in range(3):
        for r in range(N):
            b.f[i * N + r] = w.q[i, r]
    flag = quadprog_nb(fns, b, m)
    ok = flag == EXIT_SOLVED
    for r in range(n3):
        if not np.isfinite(b.x[r]):
            ok = False
    if ok:
        for i in range(3):
            for r in range(N):
                snaps[r, i] = b.x[i * N + r]
    return ok, flag
