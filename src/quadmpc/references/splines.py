"""Interpolated references: the acrobatic loop of Sec. 4.2.3 (Eq. 47) and user waypoints.

A degree-7 interpolating B-spline (C^6, so snap, the MPC's input, is continuous) through
time-stamped waypoints; outside the waypoint times the first / last waypoint is held with
zero derivatives. Units: s, m, rad; world frame, z up.
"""
from __future__ import annotations

import math

import numpy as np

from ..vehicle import G
from .base import _POS_ORDER, _YAW_ORDER, InvalidReferenceError, Reference, ReferenceSample, _finite, _positive

__all__ = ["AcrobaticLoopReference", "WaypointReference", "SPLINE_DEGREE", "YAW_SPLINE_DEGREE"]

SPLINE_DEGREE = 7
"""Degree of the position spline of interpolated references (C^6: snap is C^2)."""

YAW_SPLINE_DEGREE = 5
"""Degree of the yaw spline (C^4; only yaw, yaw rate and yaw acceleration are used)."""


class _SplineReference(Reference):
    """Interpolating splines through time-stamped waypoints; holds the ends outside."""

    def _setup(self, t, p, yaw):
        self.times = np.asarray(t, dtype=float)
        self.waypoints = np.asarray(p, dtype=float)
        self.yaw_waypoints = np.asarray(yaw, dtype=float)
        n = self.times.size
        self.degree = min(SPLINE_DEGREE, n - 1)
        self.yaw_degree = min(YAW_SPLINE_DEGREE, n - 1)
        # Default (not-a-knot) end conditions: no derivative is imposed at the ends.
        self._p_splines = self._derivative_splines(self.waypoints, self.degree, _POS_ORDER)
        self._yaw_splines = self._derivative_splines(self.yaw_waypoints, self.yaw_degree,
                                                     _YAW_ORDER)

    def _derivative_splines(self, y, k, order):
        """``[f, f', ...]`` up to ``order``; None for a derivative that is identically 0."""
        if k == 0:
            return [None] * (order + 1)
        from scipy.interpolate import make_interp_spline  # heavy (~0.5 s): only when a spline is built
        f = make_interp_spline(self.times, y, k=k)
        return [f] + [f.derivative(nu) if nu <= k else None for nu in range(1, order + 1)]

    def _inside(self, t):
        return self.times[0] <= t <= self.times[-1] and self.times.size > 1

    def sample(self, t: float) -> ReferenceSample:
        t = float(t)
        d = np.zeros((_POS_ORDER + 1, 3))
        y = np.zeros(_YAW_ORDER + 1)
        if self._inside(t):
            for nu, f in enumerate(self._p_splines):
                if f is not None:
                    d[nu] = f(t)
            for nu, f in enumerate(self._yaw_splines):
                if f is not None:
                    y[nu] = f(t)
        else:  # hold the first / last waypoint at rest
            i = 0 if t < self.times[0] else -1
            d[0] = self.waypoints[i]
            y[0] = self.yaw_waypoints[i]
        return ReferenceSample(t=t, p=d[0], v=d[1], a=d[2], j=d[3], s=d[4],
                               yaw=float(y[0]), yaw_rate=float(y[1]), yaw_acc=float(y[2]))

    def sample_many(self, ts):
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        D = np.zeros((_POS_ORDER + 1, ts.size, 3))
        Y = np.zeros((_YAW_ORDER + 1, ts.size))
        inside = (ts >= self.times[0]) & (ts <= self.times[-1]) & (self.times.size > 1)
        ti = ts[inside]
        for nu, f in enumerate(self._p_splines):
            if f is not None:
                D[nu, inside] = f(ti)
        for nu, f in enumerate(self._yaw_splines):
            if f is not None:
                Y[nu, inside] = f(ti)
        before = ~inside & (ts < self.times[0])
        after = ~inside & ~before  # hold the first / last waypoint at rest
        D[0, before], Y[0, before] = self.waypoints[0], self.yaw_waypoints[0]
        D[0, after], Y[0, after] = self.waypoints[-1], self.yaw_waypoints[-1]
        return D, Y

    def positions(self, ts) -> np.ndarray:
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        if self._p_splines[0] is None:
            return np.tile(self.waypoints[0], (ts.size, 1)).reshape(ts.shape + (3,))
        return self._p_splines[0](np.clip(ts, self.times[0], self.times[-1]))

    def yaws(self, ts) -> np.ndarray:
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        if self._yaw_splines[0] is None:
            return np.full(ts.shape, self.yaw_waypoints[0])
        return self._yaw_splines[0](np.clip(ts, self.times[0], self.times[-1]))


class AcrobaticLoopReference(_SplineReference):
    """The acrobatic loop in the x-z plane of Sec. 4.2.3, Eq. (47); yaw 0.

    The waypoints follow Eq. (47) as printed: explicit Euler steps of the loop angle,
    ``beta_{k+1} = beta_k + w_k dt`` with ``w_k = sqrt(v_min^2 + 2 g R (1 + cos beta_k)) / R``
    and ``beta_0 = 0``, at the position-loop period ``dt``;
    ``p_k = [R sin beta_k, 0, R (1 - cos beta_k) + 1]``. The loop repeats until
    ``duration`` (the flight) and on for ``preview`` seconds more: the recursion defines
    the loop for every k, and an MPC that previews the reference beyond the flight's end
    must see the loop go on, not an abrupt stop (docs/design/references-and-paths.md "References"). Velocity up to snap come from a degree-7 (C^6) interpolating B-spline
    through ``(t_k, p_k)`` (``scipy.interpolate.make_interp_spline``, not-a-knot ends),
    chosen so that snap, the MPC input, is continuous.

    The first waypoint already moves at ``sqrt(v_min^2 + 4 g R)`` (10.7 m/s for the
    defaults) while the vehicle starts at rest: this step in velocity and acceleration at
    ``t = 0`` is the paper's and is kept. Before ``t = 0`` (and after ``duration``) the
    reference holds the first (last) waypoint with zero derivatives.

    Parameters
    ----------
    R : float
        Loop radius (m).
    v_min : float
        Speed at the top of the loop (m/s); Eq. (47) requires ``v_min >= sqrt(g R)``.
    dt : float
        Waypoint period (s), the 20 Hz position loop of Sec. 4.2.
    g : float
        Gravitational acceleration (m/s^2).
    duration : float
        The flight's length (s); Table 5 reports 0-8 s.
    preview : float
        Seconds of loop generated beyond ``duration`` (s), at least the MPC's horizon
        N Ts (2.5 s for Table 2); the default covers N = 100 at 20 Hz.

    Attributes
    ----------
    times, betas : numpy.ndarray
        (N,) waypoint times (s) and loop angles ``beta_k`` (rad), 0 to ``duration + preview``.
    waypoints : numpy.ndarray
        (N, 3) waypoint positions (m).

    Raises
    ------
    ValueError
        If ``v_min < sqrt(g R)`` (the vehicle would fall off the top of the loop) or a
        parameter is not positive.
    """

    def __init__(self, R=2.0, v_min=6.0, dt=0.05, g=G, duration=8.0, preview=5.0):
        self.R = _positive("R", R)
        self.v_min = _positive("v_min", v_min)
        self.dt = _positive("dt", dt)
        self.g = _positive("g", g)
        self.duration = _positive("duration", duration)
        self.preview = _finite("preview", preview)
        if self.preview < 0.0:
            raise ValueError(f"preview must be >= 0 s, got {preview!r}")
        if self.v_min < math.sqrt(self.g * self.R):  # Eq. (47), last line
            raise ValueError(f"Eq. (47) needs v_min >= sqrt(g R) = "
                             f"{math.sqrt(self.g * self.R):.4g} m/s, got v_min = {self.v_min:g}")
        n = int(math.floor((self.duration + self.preview) / self.dt + 1e-9)) + 1
        if n < SPLINE_DEGREE + 1:
            raise ValueError(f"duration / dt gives {n} waypoints, the degree-{SPLINE_DEGREE} "
                             f"spline needs at least {SPLINE_DEGREE + 1}")
        beta = np.zeros(n)
        for k in range(n - 1):  # Eq. (47), explicit Euler as printed
            w_k = math.sqrt(self.v_min ** 2 + 2.0 * self.g * self.R * (1.0 + math.cos(beta[k])))
            w_k /= self.R
            beta[k + 1] = beta[k] + w_k * self.dt
        self.betas = beta
        t = self.dt * np.arange(n)
        p = np.stack([self.R * np.sin(beta), np.zeros(n),
                      self.R * (1.0 - np.cos(beta)) + 1.0], axis=-1)  # Eq. (47)
        self._setup(t, p, np.zeros(n))


class WaypointReference(_SplineReference):
    """A user's time-stamped waypoints, interpolated.

    Position: interpolating B-spline of degree ``min(7, n - 1)`` (degree 7 is C^6, so
    snap is continuous; fewer points allow only a lower degree, down to linear for 2
    points, for which acceleration and higher are 0). Yaw: degree ``min(5, n - 1)``
    (only yaw rate and acceleration are needed). The yaw is unwrapped first
    (``numpy.unwrap``): consecutive yaws are taken to differ by less than pi, so a
    wrap from +pi to -pi is not flown as a full turn. Not-a-knot ends; before the first
    and after the last time the reference holds that waypoint with zero derivatives.
    A single waypoint is a constant reference.

    Parameters
    ----------
    t : array_like
        (n,) strictly increasing times (s).
    p : array_like
        (n, 3) positions (m).
    yaw : array_like, optional
        (n,) yaw angles (rad); zeros if omitted.

    Attributes
    ----------
    duration : float
        ``max(t[-1], 0)`` (s): simulations start at ``t = 0``.

    Raises
    ------
    InvalidReferenceError
        On wrong shapes, non-finite values or times not strictly increasing.
    """

    def __init__(self, t, p, yaw=None):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p = np.asarray(p, dtype=float)
        yaw = np.zeros(t.shape) if yaw is None else np.atleast_1d(np.asarray(yaw, dtype=float))
        if t.ndim != 1 or t.size == 0:
            raise InvalidReferenceError(f"t must be a non-empty 1-D array, got shape {t.shape}")
        if p.shape != (t.size, 3):
            raise InvalidReferenceError(f"p must have shape ({t.size}, 3), got {p.shape}")
        if yaw.shape != t.shape:
            raise InvalidReferenceError(f"yaw must have shape {t.shape}, got {yaw.shape}")
        for name, arr in (("t", t), ("p", p), ("yaw", yaw)):
            if not np.all(np.isfinite(arr)):
                raise InvalidReferenceError(f"{name} contains NaN or inf")
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise InvalidReferenceError(f"times must be strictly increasing: t[{i}] = {t[i]:g} "
                                 f"after t[{i - 1}] = {t[i - 1]:g}")
        self.duration = max(float(t[-1]), 0.0)
        self._setup(t, p, np.unwrap(yaw))
