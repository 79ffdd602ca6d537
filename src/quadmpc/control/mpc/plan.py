"""The MPC's plan (Sec. 3.1): per-axis quadruple-integrator trajectories, Eq. (9), with
piecewise-constant snap, evaluated exactly between samples (docs/design/mpc.md "Plan evaluation between MPC
samples")."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..._nbvec import NB, write3
from ._kernel import propagate
from .model import cached_model

__all__ = ["Plan", "plan_core", "plan_eval"]


@dataclass(frozen=True)
class Plan:
    """One MPC solution: per-axis quadruple-integrator trajectories with piecewise-constant snap.

    Attributes
    ----------
    t0 : float
        Time of x(k), s.
    Ts : float
        Interval of each constant snap, s.
    x0 : ndarray, shape (3, 4)
        Per axis [p, v, a, j] at t0 (m, m/s, m/s^2, m/s^3).
    snaps : ndarray, shape (N, 3)
        Snap over [t0 + k Ts, t0 + (k+1) Ts), m/s^4.
    status : str
        "solved", or the failed axes with their solver status and fallback.
    n_failed_axes : int
        Axes whose QP failed and which use the fallback.
    axis_status : tuple of str
        Solver status text per axis.
    iterations : tuple of int
        Solver iterations per axis.
    solve_time : float
        Wall time of the whole :meth:`LinearMPC.solve` (3 axes, vectors included), s.
    accel_lo, accel_hi : ndarray, shape (N, 3)
        Acceleration bounds used at the stages a(k+1) ... a(k+N), m/s^2.
    snap_bound : float
        S of Eq. (19) at this solve, m/s^4.
    snap_limits : ndarray, shape (N, 3)
        Half-widths of the snap box used per stage and axis, m/s^4 (``snap_bound`` everywhere
        for the isotropic box).
    jerk_limits : ndarray, shape (N, 3), or None
        Half-widths of the jerk box at j(k+1) ... j(k+N), m/s^3 (``MPCSettings.rate_limit``);
        None without one.
    """

    t0: float
    Ts: float
    x0: np.ndarray
    snaps: np.ndarray
    status: str
    n_failed_axes: int
    axis_status: tuple
    iterations: tuple
    solve_time: float
    accel_lo: np.ndarray
    accel_hi: np.ndarray
    snap_bound: float
    snap_limits: np.ndarray = None
    jerk_limits: np.ndarray = None
    _states: np.ndarray = field(init=False, repr=False, compare=False)

    @classmethod
    def _owned(cls, t0, Ts, x0, snaps, *, status, n_failed_axes, axis_status, iterations, solve_time,
               accel_lo, accel_hi, snap_bound, snap_limits, jerk_limits=None):
        """A plan from arrays the caller hands over (no copies; the MPC's fast path)."""
        plan = object.__new__(cls)
        A, B = cached_model(Ts)
        states = np.empty((snaps.shape[0] + 1, 3, 4))
        propagate(x0, snaps, A, B, states)  # Eq. (9), per axis
        for arr in (x0, snaps, accel_lo, accel_hi, snap_limits, states):
            arr.setflags(write=False)
        if jerk_limits is not None:
            jerk_limits.setflags(write=False)
        plan.__dict__.update(t0=t0, Ts=Ts, x0=x0, snaps=snaps, status=status, n_failed_axes=n_failed_axes,
                             axis_status=axis_status, iterations=iterations, solve_time=solve_time,
                             accel_lo=accel_lo, accel_hi=accel_hi, snap_bound=snap_bound,
                             snap_limits=snap_limits, jerk_limits=jerk_limits,
                             _states=states)  # frozen: no setattr after this
        return plan

    def __post_init__(self):
        x0 = np.array(self.x0, dtype=float)
        snaps = np.array(self.snaps, dtype=float)
        A, B = cached_model(self.Ts)
        states = np.empty((snaps.shape[0] + 1, 3, 4))
        propagate(x0, snaps, A, B, states)  # Eq. (9), per axis
        for name, val in (("x0", x0), ("snaps", snaps), ("_states", states),
                          ("accel_lo", np.array(self.accel_lo, dtype=float)),
                          ("accel_hi", np.array(self.accel_hi, dtype=float))):
            val.setflags(write=False)
            object.__setattr__(self, name, val)

    @property
    def N(self):
        """Horizon, steps."""
        return self.snaps.shape[0]

    @property
    def first_snap(self):
        """u(k), the snap applied until the next solve, m/s^4, shape (3,)."""
        return self.snaps[0]

    def states(self):
        """Predicted states at t0 + k Ts, k = 0 ... N: shape (N+1, 3, 4), per axis [p, v, a, j]."""
        return self._states.copy()

    def evaluate(self, t):
        """Position, velocity, acceleration, jerk and snap of the plan at time ``t`` (s).

        Exact: over ``[t0 + k Ts, t0 + (k+1) Ts)`` the snap is constant and ``p`` a
        quartic. Beyond the horizon the last snap is held; before ``t0`` the first
        interval's polynomial is extended.

        Parameters
        ----------
        t : float or array_like, shape (n,)

        Returns
        -------
        p, v, a, j, s : ndarray, shape (3,) or (n, 3)
            m, m/s, m/s^2, m/s^3, m/s^4.
        """
        t_arr = np.asarray(t, dtype=float)
        scalar = t_arr.ndim == 0
        t_arr = np.atleast_1d(t_arr)
        N = self.N
        # a time within round-off of a sample belongs to the interval it starts
        k = np.clip(np.floor((t_arr - self.t0) / self.Ts + 1e-9).astype(int), 0, N)
        tau = (t_arr - (self.t0 + k * self.Ts))[:, None]
        x = self._states[k]                     # (n, 3, 4)
        s = self.snaps[np.minimum(k, N - 1)]    # (n, 3)
        p0, v0, a0, j0 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        p = p0 + tau * (v0 + tau * (a0 / 2.0 + tau * (j0 / 6.0 + tau * s / 24.0)))
        v = v0 + tau * (a0 + tau * (j0 / 2.0 + tau * s / 6.0))
        a = a0 + tau * (j0 + tau * s / 2.0)
        j = j0 + tau * s
        out = (p, v, a, j, s.copy())
        return tuple(o[0] for o in out) if scalar else out


# ---------------------------------------------------------------------------------------
# Compiled form (numba): Plan.evaluate at one time, the same Horner forms, for the kernels.
# ---------------------------------------------------------------------------------------
@njit(**NB)
def plan_core(t, t0, Ts, states, snaps):
    """(p, v, a, j, s) of the plan at ``t``, each a 3-tuple (world frame)."""
    N = snaps.shape[0]
    # a time within round-off of a sample belongs to the interval it starts
    kf = math.floor((t - t0) / Ts + 1e-9)
    if not kf >= 0.0:   # also NaN: numpy's int cast gives INT_MIN there, clipped to 0
        kf = 0.0
    if kf > N:
        kf = float(N)
    k = int(kf)
    tau = t - (t0 + k * Ts)
    ks = min(k, N - 1)
    x_ = np.int64(0)   # int64 axes: one compiled plan_axis_nb (not one per literal)
    px, vx, ax, jx, sx = plan_axis_nb(states, snaps, k, ks, x_, tau)
    py, vy, ay, jy, sy = plan_axis_nb(states, snaps, k, ks, x_ + 1, tau)
    pz, vz, az, jz, sz = plan_axis_nb(states, snaps, k, ks, x_ + 2, tau)
    return (px, py, pz), (vx, vy, vz), (ax, ay, az), (jx, jy, jz), (sx, sy, sz)


@njit(**NB)
def plan_axis_nb(states, snaps, k, ks, i, tau):
    """One axis of Plan.evaluate: exactly its Horner forms."""
    p0, v0, a0, j0 = states[k, i, 0], states[k, i, 1], states[k, i, 2], states[k, i, 3]
    s = snaps[ks, i]
    p = p0 + tau * (v0 + tau * (a0 / 2.0 + tau * (j0 / 6.0 + tau * s / 24.0)))
    v = v0 + tau * (a0 + tau * (j0 / 2.0 + tau * s / 6.0))
    a = a0 + tau * (j0 + tau * s / 2.0)
    j = j0 + tau * s
    return p, v, a, j, s


@njit(**NB)
def plan_eval(t, t0, Ts, states, snaps, out_p, out_v, out_a, out_j, out_s):
    """Position, velocity, acceleration, jerk and snap of a plan at ``t``: Plan.evaluate.

    Parameters
    ----------
    t : float
        Time, s.
    t0, Ts : float
        The plan's start time and sample interval, s.
    states : ndarray, shape (N+1, 3, 4)
        Per sample k and axis (x, y, z): [p, v, a, j] at t0 + k Ts (``Plan.states()``).
    snaps : ndarray, shape (N, 3)
        Snap over [t0 + k Ts, t0 + (k+1) Ts), m/s^4 (``Plan.snaps``).
    out_p, out_v, out_a, out_j, out_s : ndarray, shape (3,)
        Written: m, m/s, m/s^2, m/s^3, m/s^4 (world frame).
    """
    p, v, a, j, s = plan_core(t, t0, Ts, states, snaps)
    write3(out_p, p)
    write3(out_v, v)
    write3(out_a, a)
    write3(out_j, j)
    write3(out_s, s)
