"""What the linear MPC of Sec. 3.1 does when an axis QP (Eq. 21) fails.

The status of every axis's QP is checked. If an axis is not ``"solved"`` (maximum
iterations, infeasible box, inaccurate solution, a solver error) or its solution is not
finite, the axis is first re-solved with the acceleration box (Eq. 17) dropped on the
first 2, 5, 10, N/2 and finally all N stages (the snap box of Eq. 19 alone is always
feasible: U = 0 is in it); only if that fails too does it fall back to the previous
plan's snaps shifted by one step (``u[1:]``, the last one repeated), re-propagated from
the current ``x(k)``, or to zero snap when there is no previous plan (first solve after
:meth:`LinearMPC.reset <quadmpc.control.mpc.LinearMPC.reset>`). The shift assumes
``solve()`` is called every ``Ts``. A hard acceleration box can be infeasible when
``x(k)`` starts outside it or with more jerk than the snap box can stop in time; that is
such a failure. Invalid QP data (a non-finite cost, a NaN bound, ``l > u``) is not
relaxed: it goes straight to the fallback. ``LinearMPC.n_failures`` counts the failed
axis solves, and the :class:`~quadmpc.control.mpc.Plan` carries a readable status, the
number of failed axes and the per-axis solver status.
"""
from __future__ import annotations

import numpy as np

__all__ = ["relaxed_stages", "relax_acceleration_box", "recover_axis", "invalid_qp_data", "shifted"]


def relaxed_stages(N):
    """How many leading stages lose the acceleration box on successive retries."""
    return sorted({min(N, m) for m in (2, 5, 10, N // 2)} | {N})


def relax_acceleration_box(backend, q, l, u, N, has_jerk):
    """Re-solve one axis QP with the acceleration box dropped on its first m stages.

    The hard acceleration box with a bounded snap can be infeasible from the measured
    (a, j): m grows through :func:`relaxed_stages` until the QP is feasible; with m = N
    the snap box alone always is (U = 0 is in it). The jerk box goes with the acceleration
    box on the same stages (the measured jerk may be outside it).

    Parameters
    ----------
    backend : QPSolver
        The axis's solver, reset before each retry.
    q : ndarray, shape (N,)
    l, u : ndarray, shape (2N,) or (3N,)
        The failed QP's vectors (rows: acceleration, snap, jerk boxes).
    N : int
        Horizon, steps.
    has_jerk : bool
        Whether ``l`` and ``u`` carry the jerk-box rows.

    Returns
    -------
    (U, m) or None
        The finite solution and the number of relaxed stages, or None if no retry solved.
    """
    for m in relaxed_stages(N):
        l_r, u_r = l.copy(), u.copy()
        l_r[:m], u_r[:m] = -np.inf, np.inf
        if has_jerk:
            l_r[2 * N:2 * N + m], u_r[2 * N:2 * N + m] = -np.inf, np.inf
        backend.reset()
        try:
            U, ok, _, _ = backend.solve(q, l_r, u_r)
        except (ValueError, RuntimeError, ArithmeticError):
            continue
        if ok and np.all(np.isfinite(U)):
            return U, m
    return None


def recover_axis(backend, q, l, u, N, has_jerk, axis, reason, previous, relax=True):
    """Snaps and status line of an axis whose QP failed (module docstring).

    Parameters
    ----------
    backend, q, l, u, N, has_jerk
        As in :func:`relax_acceleration_box`.
    axis : str
        The axis name ("x", "y", "z") for the status line.
    reason : str
        Why the solve failed (the solver's status text).
    previous : ndarray, shape (N,), or None
        The axis's snaps of the previous plan; None at the first solve after a reset.
    relax : bool
        Whether to try the relaxed acceleration box first (False for invalid QP data).

    Returns
    -------
    snaps : ndarray, shape (N,)
        m/s^4.
    status : str
        ``"<axis>: <reason> -> <what was done>"``, what was done being
        ``"acceleration box relaxed[ on m stages]"``, ``"shifted previous plan"`` or
        ``"zero snap"``.
    """
    if relax and np.isfinite(l[:N]).any():
        found = relax_acceleration_box(backend, q, l, u, N, has_jerk)
        if found is not None:
            U, m = found
            what = "acceleration box relaxed" if m == N else f"acceleration box relaxed on {m} stages"
            return U, f"{axis}: {reason} -> {what}"
    if previous is not None:
        U, what = shifted(previous), "shifted previous plan"
    else:
        U, what = np.zeros(N), "zero snap"
    backend.reset()  # a failed iterate is a poor warm start
    return U, f"{axis}: {reason} -> {what}"


def invalid_qp_data(q, l, u):
    """A reason why (q, l, u) is not a valid QP, or "" if it is."""
    if not np.all(np.isfinite(q)):
        return "invalid QP data: non-finite cost"
    if np.any(np.isnan(l)) or np.any(np.isnan(u)):
        return "invalid QP data: NaN bound"
    if np.any(l > u):
        return "invalid QP data: lower bound above upper bound"
    return ""


def shifted(u):
    """The snaps u[1:] with the last one repeated: the previous plan one step on."""
    return np.concatenate([u[1:], u[-1:]])
