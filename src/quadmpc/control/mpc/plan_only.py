"""The plan-only floor: the vehicle follows the MPC's own model (Eq. 9) exactly.

What the MPC of Sec. 3.1 and its weights alone give, the floor under every closed loop.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .constraints import motor_inputs_for_thrust

__all__ = ["PlanOnlyResult", "simulate_plan_only"]


class PlanOnlyResult(NamedTuple):
    """A plan-only run; unpacks as ``ts, positions, status_counts``.

    Attributes
    ----------
    ts : ndarray, shape (n,)
        Log times, s.
    positions : ndarray, shape (n, 3)
        Positions of the model at ``ts``, m.
    status_counts : dict
        How many plans ended with each :attr:`Plan.status`.
    """

    ts: np.ndarray
    positions: np.ndarray
    status_counts: dict


def simulate_plan_only(mpc, reference, t_final, p0=None, dt_log=0.005):
    """The plan-only floor: the vehicle follows the MPC's own model exactly.

    Every ``Ts`` the MPC replans from the model state and the first snap is applied,
    ``x(k+1) = A x(k) + B u(k)`` (Eq. 9); the positions at ``dt_log`` in between come
    from the plan's exact polynomial. The motor inputs of the snap box are the equal
    speeds producing the planned thrust ``m |a + g z_w|`` and their rates from
    ``d|c|/dt = (c . j) / |c|`` (:func:`motor_inputs_for_thrust`).

    Parameters
    ----------
    mpc : LinearMPC
        Reset before the run.
    reference : object
        ``reference.positions(ts)`` gives the reference positions (n, 3), m, at times ts (s);
        with the feed-forward cost (``cost="reference"``) ``reference.sample_many(ts)`` its
        derivatives too.
    t_final : float
        Duration, s.
    p0 : array_like, shape (3,), optional
        Start position, m, at rest; default the reference position at t = 0.
    dt_log : float
        Log interval, s; ``Ts`` should be a whole multiple of it.

    Returns
    -------
    PlanOnlyResult
    """
    Ts, N = mpc.settings.Ts, mpc.settings.N
    n_log = int(round(Ts / dt_log))
    if n_log < 1 or not math.isclose(n_log * dt_log, Ts, rel_tol=1e-9):
        raise ValueError(f"dt_log: Ts ({Ts}) must be a whole multiple of dt_log ({dt_log})")
    if p0 is None:
        p0 = np.asarray(reference.positions(np.array([0.0])), dtype=float)[0]
    x = np.zeros((3, 4))
    x[:, 0] = np.asarray(p0, dtype=float)
    mpc.reset()
    n_steps = int(math.floor(t_final / Ts + 1e-9))
    ts = np.arange(n_steps * n_log + 1) * dt_log
    positions = np.empty((ts.size, 3))
    counts = {}
    offsets = np.arange(1, N + 1) * Ts
    tracking = mpc.settings.cost == "reference"   # the feed-forward cost reads the derivatives too
    for k in range(n_steps):
        t = k * Ts
        rpm, rate = motor_inputs_for_thrust(mpc.vehicle, x[:, 2], x[:, 3])
        extra = {"ref_derivatives": reference.sample_many(t + np.arange(N + 1) * Ts)[0]} if tracking else {}
        plan = mpc.solve(t, x[:, 0], x[:, 1], x[:, 2], x[:, 3],
                         reference.positions(t + offsets), rpm, rate, **extra)
        counts[plan.status] = counts.get(plan.status, 0) + 1
        positions[k * n_log:(k + 1) * n_log] = plan.evaluate(ts[k * n_log:(k + 1) * n_log])[0]
        x = x @ mpc.A.T + plan.first_snap[:, None] * mpc.B[:, 0]  # Eq. (9)
    positions[-1] = x[:, 0]
    return PlanOnlyResult(ts, positions, counts)
