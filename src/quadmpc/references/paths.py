"""Paths: waypoints without times, flown as a minimum-snap trajectory at a mean speed.

A user who has a path (points in space, no times) wants to fly it at some speed.
:class:`PathReference` times it: the minimum-snap trajectory (Mellinger and Kumar 2011)
through every point, at rest (velocity, acceleration and jerk zero) at both ends, with the
time of each segment proportional to its length and the whole scaled so that the mean
speed along the flown curve is the requested one. Snap is the MPC's input (Sec. 3.1) and
Eqs. (35)-(42) need the reference up to snap, so the reference must be at least C^4; the
minimum-snap trajectory is C^6.

**Closed form.** Minimising ``int |p''''(t)|^2 dt`` over curves that pass through the
points at the knot times ``t_i``, with ``p', p'', p'''`` zero at both ends, has a unique
solution: on each segment the Euler-Lagrange equation ``p^(8) = 0`` makes it a polynomial
of degree 7, and at an interior knot (where only the position is fixed) the natural
conditions make ``p^(4), p^(5), p^(6)`` continuous. That is the interpolating spline of
degree 7 with knots at the waypoints and clamped ends, which
``scipy.interpolate.make_interp_spline`` builds by a banded collocation solve (better
conditioned than the per-segment polynomial QP for unequal segments). ``tests/test_paths.py``
checks the identity against an independent piecewise-polynomial QP and by perturbation.
Yaw (optional) likewise: minimum jerk (degree 5, yaw rate and acceleration zero at the
ends) through the unwrapped yaws. docs/design/references-and-paths.md "Paths" has the decisions.

Units: s, m, m/s, rad; world frame, z up.
"""
from __future__ import annotations

import math

import numpy as np

from .base import _POS_ORDER, _YAW_ORDER, InvalidReferenceError
from .splines import SPLINE_DEGREE, _SplineReference

__all__ = ["PathReference", "path_reference", "DEFAULT_PATH_SPEED", "TIME_SPLITS"]

DEFAULT_PATH_SPEED = 1.0
"""Mean speed of a path when none is given, m/s (``--speed``)."""

_YAW_DEGREE = 5          # minimum jerk for yaw (only yaw, its rate and acceleration are used)
_GAUSS_NODES = 16        # Gauss-Legendre nodes per piece for the arc length ...
_GAUSS_PIECES = 16       # ... and pieces per knot interval (|v| may nearly vanish inside one)

TIME_SPLITS = ("sqrt-length", "length")
"""How the duration is split among the segments: in proportion to the square root of each
segment's length (default), or to its length (docs/design/references-and-paths.md "Paths" compares the two)."""

assert SPLINE_DEGREE == 7  # minimum snap is degree 2 * 4 - 1


def _clamped(degree):
    """``bc_type`` of make_interp_spline: derivatives 1 ... (degree - 1) / 2 zero at both ends."""
    zero = [(nu, 0.0) for nu in range(1, (degree - 1) // 2 + 1)]
    return zero, zero


class PathReference(_SplineReference):
    """Points in space flown as a minimum-snap trajectory at a mean speed.

    The trajectory passes through every point (at its knot time, to round-off), starts and
    ends at rest (velocity, acceleration and jerk zero), and is C^6. The time of segment
    ``i`` is proportional to ``sqrt(L_i)``, ``L_i = |p_{i+1} - p_i|`` (or to ``L_i`` with
    ``time_split="length"``); all times are then scaled together so that the length of the
    flown curve divided by the duration is ``speed`` (a common time scale leaves the
    minimum-snap curve's shape unchanged: its cost scales by ``c^-7`` for every candidate
    alike). Before ``t = 0`` and after the end the reference holds the first / last point
    at rest.

    Parameters
    ----------
    points : array_like
        (n, 3) positions (m), n >= 2; consecutive points must differ.
    speed : float
        Mean speed along the flown curve, m/s (> 0). Because the path starts and ends at
        rest, the peak speed is higher: 35/16 = 2.19 times the mean on a straight line.
    yaw : array_like, optional
        (n,) yaw at each point (rad), unwrapped (consecutive yaws taken to differ by less
        than pi) and interpolated with minimum jerk; zeros if omitted.
    time_split : str
        One of :data:`TIME_SPLITS`: segment times in proportion to ``sqrt(L_i)`` (default;
        splits with short and long segments side by side stay close to the polyline) or
        to ``L_i`` (constant speed along the polyline, which swings wide of it there).

    Attributes
    ----------
    times : numpy.ndarray
        (n,) the knot time of each point, s (``times[0] = 0``).
    waypoints : numpy.ndarray
        (n, 3) the points.
    duration : float
        ``times[-1]``, s.
    speed : float
        The requested mean speed, m/s.
    length : float
        Length of the flown curve, m (at least the polyline's).

    Raises
    ------
    InvalidReferenceError
        Wrong shapes, fewer than two points, NaN or inf, two consecutive points at the same
        position, a speed that is not a positive finite number, or an unknown time split.
    """

    def __init__(self, points, speed=DEFAULT_PATH_SPEED, yaw=None, time_split="sqrt-length"):
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InvalidReferenceError(f"path points must have shape (n, 3), got {p.shape}")
        n = p.shape[0]
        if n < 2:
            raise InvalidReferenceError(f"a path needs at least 2 points, got {n}")
        yaw = np.zeros(n) if yaw is None else np.atleast_1d(np.asarray(yaw, dtype=float))
        if yaw.shape != (n,):
            raise InvalidReferenceError(f"yaw must have shape ({n},), got {yaw.shape}")
        for name, arr in (("points", p), ("yaw", yaw)):
            if not np.all(np.isfinite(arr)):
                raise InvalidReferenceError(f"path {name} contain NaN or inf")
        try:
            speed = float(speed)
        except (TypeError, ValueError):
            raise InvalidReferenceError(f"speed must be a number of m/s, got {speed!r}") from None
        if not (math.isfinite(speed) and speed > 0.0):
            raise InvalidReferenceError(f"speed must be a positive finite number of m/s, got {speed!r}")
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        same = np.flatnonzero(seg == 0.0)
        if same.size:
            i = int(same[0])
            raise InvalidReferenceError(f"path points {i} and {i + 1} are the same position {p[i].tolist()}; "
                                        f"consecutive points must differ")
        if time_split not in TIME_SPLITS:
            raise InvalidReferenceError(f"time_split: expected one of {', '.join(TIME_SPLITS)}, got {time_split!r}")
        self.speed, self.time_split = speed, time_split
        # the split first, at the mean speed along the polyline ...
        share = np.sqrt(seg) if time_split == "sqrt-length" else seg
        t_first = np.concatenate([[0.0], np.cumsum(share)]) * (float(np.sum(seg)) / float(np.sum(share)) / speed)
        self._build(t_first, p, np.unwrap(yaw))
        # ... then one common scale so that the flown curve's length / duration is the speed
        self.length = self.curve_length()
        self._build(t_first * (self.length / float(np.sum(seg))), p, np.unwrap(yaw))
        self.duration = float(self.times[-1])

    def curve_length(self, t0=None, t1=None, n_nodes=_GAUSS_NODES, n_pieces=_GAUSS_PIECES):
        """Length of the curve flown from ``t0`` to ``t1`` (default: the whole path), m.

        Composite Gauss-Legendre quadrature of ``|v(t)|``, ``n_nodes`` nodes on each of
        ``n_pieces`` pieces of every knot interval: ``|v|`` is the norm of a degree-6
        polynomial there, smooth except where the velocity nearly vanishes (the resting ends,
        and sharp turns with uneven segments), which the pieces resolve.
        """
        t0 = self.times[0] if t0 is None else float(t0)
        t1 = self.times[-1] if t1 is None else float(t1)
        x, w = np.polynomial.legendre.leggauss(int(n_nodes))
        knots = np.unique(np.clip(self.times, t0, t1))
        knots = np.concatenate([np.linspace(a, b, int(n_pieces), endpoint=False)
                                for a, b in zip(knots[:-1], knots[1:])] + [knots[-1:]])
        a, b = knots[:-1], knots[1:]
        ts = (0.5 * (b - a)[:, None] * (x[None, :] + 1.0) + a[:, None]).ravel()
        speed = np.linalg.norm(self._p_splines[1](ts), axis=-1).reshape(len(a), -1)
        return float(np.sum(0.5 * (b - a) * (speed @ w)))

    def _build(self, t, p, yaw):
        self.times, self.waypoints, self.yaw_waypoints = t, p, yaw
        self.degree, self.yaw_degree = SPLINE_DEGREE, _YAW_DEGREE
        self._p_splines = self._derivative_splines(p, SPLINE_DEGREE, _POS_ORDER)
        self._yaw_splines = self._derivative_splines(yaw, _YAW_DEGREE, _YAW_ORDER)

    def _derivative_splines(self, y, k, order):
        from scipy.interpolate import make_interp_spline
        f = make_interp_spline(self.times, y, k=k, bc_type=_clamped(k))
        return [f] + [f.derivative(nu) for nu in range(1, order + 1)]


def path_reference(points, speed=DEFAULT_PATH_SPEED, yaw=None, time_split="sqrt-length"):
    """A :class:`PathReference`: fly ``points`` (n, 3, m) as a minimum-snap trajectory at a
    mean ``speed`` (m/s), at rest at both ends; ``yaw`` (n,) rad, optional; ``time_split``
    one of :data:`TIME_SPLITS`."""
    return PathReference(points, speed=speed, yaw=yaw, time_split=time_split)
