"""Compiled hot path of :class:`quadmpc.control.mpc.LinearMPC` (numba).

* :func:`unconstrained` -- the unconstrained minimiser of the three axis QPs of
  Eq. (21), ``U* = K_ref Gamma + K_x x(k) + K_u u(k-1)``, and per axis whether it
  satisfies the per-stage acceleration bounds (N, 3) (Eq. 17, on ``a(k+1) = Pa U + Ma x(k)``) and the
  snap box (Eq. 19). Where it does it is the exact solution of the constrained QP.
* :func:`propagate` -- the plan's states ``x(k+1) = A x(k) + B u(k)`` (Eq. 9).

The readable equivalents are the matrix expressions in ``linear_mpc.py`` and ``plan.py``;
the tests compare the plans of both paths.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["unconstrained", "propagate"]


@njit(cache=True)
def _affine_row(r, i, M_ref, M_x, m_u, ref, x, u_prev):
    """Row r, axis i of M_ref Gamma + M_x x(k) + m_u u(k-1): the shape both the unconstrained
    minimiser (the gains K) and the QP's linear term (Eq. 21) share."""
    acc = m_u[r] * u_prev[i]
    for c in range(4):
        acc += M_x[r, c] * x[i, c]
    for c in range(M_ref.shape[1]):
        acc += M_ref[r, c] * ref[c, i]
    return acc


@njit(cache=True)
def unconstrained(K_ref, K_x, K_u, Pa, Ma, lo, hi, S, ref, x, u_prev, U, free, Pj, Mj, J, has_jerk):
    """U* per axis and whether it meets every bound: snap ``|U| <= S``, acceleration
    ``lo <= Pa U + Ma x <= hi`` and, if ``has_jerk``, jerk ``|Pj U + Mj x| <= J``."""
    N = K_ref.shape[0]
    for i in range(3):
        for r in range(N):
            U[r, i] = _affine_row(r, i, K_ref, K_x, K_u, ref, x, u_prev)
        ok = True
        for r in range(N):
            if abs(U[r, i]) > S[r, i]:
                ok = False
                break
        if ok:
            for r in range(N):
                a = Ma[r, 0] * x[i, 0] + Ma[r, 1] * x[i, 1] + Ma[r, 2] * x[i, 2] + Ma[r, 3] * x[i, 3]
                for c in range(r + 1):   # Pa is lower triangular: a(k+r+1) depends on u(k) ... u(k+r)
                    a += Pa[r, c] * U[c, i]
                if a < lo[r, i] or a > hi[r, i]:
                    ok = False
                    break
        if ok and has_jerk:
            for r in range(N):
                jr = Mj[r, 0] * x[i, 0] + Mj[r, 1] * x[i, 1] + Mj[r, 2] * x[i, 2] + Mj[r, 3] * x[i, 3]
                for c in range(r + 1):   # lower triangular as Pa
                    jr += Pj[r, c] * U[c, i]
                if abs(jr) > J[r, i]:
                    ok = False
                    break
        free[i] = ok


@njit(cache=True)
def propagate(x0, snaps, A, B, states):
    N = snaps.shape[0]
    for i in range(3):
        for c in range(4):
            states[0, i, c] = x0[i, c]
    for k in range(N):
        for i in range(3):
            u = snaps[k, i]
            for r in range(4):
                acc = B[r] * u
                for c in range(4):
                    acc += A[r, c] * states[k, i, c]
                states[k + 1, i, r] = acc


@njit(cache=True)
def snap_bounds(w, wd, k_f, mass, k_m, w_min, w_max):
    """S_hi and S_lo of Eq. (19) with Eq. (20), as in ``constraints.snap_bound``."""
    hi = 0.0
    lo = 0.0
    for i in range(4):
        d2 = wd[i] * wd[i]
        hi += w[i] * k_m * (w_max - w[i]) + d2
        lo += w[i] * k_m * (w_min - w[i]) + d2
    k = 2.0 * k_f / mass
    return k * hi, k * lo


@njit(cache=True)
def predicted_thrust_accel(ref, prev_states, have_prev, Ts, g, out, use_ref=True):
    """|c| per stage and axis (N, 3), as ``LinearMPC.predicted_thrust_accel``: the larger of
    the reference's second differences (plus g on z) and the previous plan's c one step on
    (its states (N+1, 3, 4) at samples 2 ... N, the last repeated), in ``out``. Without
    ``use_ref`` (and with a previous plan) the plan's alone."""
    N = ref.shape[0]
    h2 = Ts * Ts
    for r in range(N):
        k = min(max(r, 1), N - 2)
        kp = min(r + 2, N)
        for i in range(3):
            c = 0.0
            if use_ref or not have_prev:
                c = (ref[k + 1, i] - 2.0 * ref[k, i] + ref[k - 1, i]) / h2
                if i == 2:
                    c += g
                c = abs(c)
            if have_prev:
                cp = prev_states[kp, i, 2] + (g if i == 2 else 0.0)
                c = max(c, abs(cp))
            out[r, i] = c


@njit(cache=True)
def all_finite(x, ref, rpm, rate):
    """Whether every entry of the solve's inputs is finite."""
    for a in (x.ravel(), ref.ravel(), rpm, rate):
        for v in a:
            if not np.isfinite(v):
                return False
    return True


@njit(cache=True)
def thrust_aligned_limits(c, S, rot, out):
    """Snap half-widths ``S |d_i| + |c| rot sqrt(1 - d_i^2)`` (N, 3), d = c / |c|."""
    N = c.shape[0]
    for r in range(N):
        n = np.sqrt(c[r, 0] * c[r, 0] + c[r, 1] * c[r, 1] + c[r, 2] * c[r, 2])
        m = max(n, 1e-9)
        for i in range(3):
            d = c[r, i] / m
            out[r, i] = S * d + n * rot * np.sqrt(min(max(1.0 - d * d, 0.0), 1.0))


@njit(cache=True)
def qp_axis(i, x, ref, u_prev, q_ref, q_x, q_u, Ma, lo, hi, S, q, l, u, Mj, J):
    """q (N,), l and u (2N or 3N,) of axis ``i``'s QP, as ``LinearMPC.qp_vectors``: Eq. (21)'s
    linear term, the acceleration bounds of Eq. (17) less the free response, Eq. (19), and
    (when ``l`` has 3N rows) the jerk box less the free response."""
    N = q_ref.shape[0]
    jerk = l.shape[0] > 2 * N
    for r in range(N):
        q[r] = _affine_row(r, i, q_ref, q_x, q_u, ref, x, u_prev)
        a_free = Ma[r, 0] * x[i, 0] + Ma[r, 1] * x[i, 1] + Ma[r, 2] * x[i, 2] + Ma[r, 3] * x[i, 3]
        l[r] = lo[r, i] - a_free
        u[r] = hi[r, i] - a_free
        l[N + r] = -S[r, i]
        u[N + r] = S[r, i]
        if jerk:
            j_free = Mj[r, 0] * x[i, 0] + Mj[r, 1] * x[i, 1] + Mj[r, 2] * x[i, 2] + Mj[r, 3] * x[i, 3]
            l[2 * N + r] = -J[r, i] - j_free
            u[2 * N + r] = J[r, i] - j_free


@njit(cache=True)
def staged_limits(c, prev_states, have_prev, g, k_f, mass, k_m, w_min, w_max, rot, out):
    """The "staged" thrust-aligned snap half-widths (N, 3) in ``out``: per stage Eq. (19)'s S at
    the equal motor speeds of |c| (``c`` the per-axis predicted |c|, (N, 3)) and the rate of the
    previous plan's |c| one step on (zero without one), as ``constraints.staged_snap_bounds``,
    then ``S |d_i| + |c| rot sqrt(1 - d_i^2)``."""
    N = c.shape[0]
    k = 8.0 * k_f / mass
    for r in range(N):
        n = np.sqrt(c[r, 0] * c[r, 0] + c[r, 1] * c[r, 1] + c[r, 2] * c[r, 2])
        rate = 0.0
        if have_prev:
            kp = min(r + 2, N)
            p0, p1, p2 = prev_states[kp, 0, 2], prev_states[kp, 1, 2], prev_states[kp, 2, 2] + g
            pn = max(np.sqrt(p0 * p0 + p1 * p1 + p2 * p2), 1e-9)
            rate = (p0 * prev_states[kp, 0, 3] + p1 * prev_states[kp, 1, 3] + p2 * prev_states[kp, 2, 3]) / pn
        w = min(max(np.sqrt(mass * n / (4.0 * k_f)), max(w_min, 1e-9)), w_max)
        wd = mass * rate / (8.0 * k_f * w)
        hi = k * (w * k_m * (w_max - w) + wd * wd)
        lo = k * (w * k_m * (w_min - w) + wd * wd)
        S = max(max(hi, -lo), 0.0)
        m = max(n, 1e-9)
        for i in range(3):
            d = c[r, i] / m
            out[r, i] = S * d + n * rot * np.sqrt(min(max(1.0 - d * d, 0.0), 1.0))


@njit(cache=True)
def tracking_vector_nb(D, Ts, out):
    """``LinearMPC.tracking_vector`` into ``out`` (5N, 3): rows 4i ... 4i+3 the reference's
    [p, v, a, j] at stage i+1 (D[0:4, i+1]), rows 4N + i its mean snap (D[3, i+1] - D[3, i]) / Ts.
    Returns False (``out`` incomplete) if a value is not finite."""
    N = D.shape[1] - 1
    for i in range(N):
        for c in range(4):
            for a in range(3):
                v = D[c, i + 1, a]
                if not np.isfinite(v):
                    return False
                out[4 * i + c, a] = v
    for a in range(3):
        if not np.isfinite(D[3, 0, a]):
            return False
    for i in range(N):
        for a in range(3):
            out[4 * N + i, a] = (D[3, i + 1, a] - D[3, i, a]) / Ts
    return True
