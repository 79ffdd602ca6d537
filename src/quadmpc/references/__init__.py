"""Reference trajectories of Sec. 4 (Eqs. 44-47) and user waypoints.

A position reference gives the flat outputs of Eq. (34), ``sigma = [p, psi]``, and
their derivatives: position up to snap (the MPC of Sec. 3.1 plans snap, and Eqs.
(35)-(42) map ``a, j, s`` to ``R^d, w^d, dw^d``) and yaw up to its second derivative.

* Closed-form references (Eq. 45, Eq. 46, a yawing helix) are exact: their formula
  is evaluated on a truncated Taylor series ("jet") ``t + dt`` and the k-th derivative
  is read off as ``k!`` times the k-th coefficient. They are defined for all ``t``.
* Interpolated references (the acrobatic loop of Eq. 47, user waypoints from a CSV
  file) are a degree-7 interpolating B-spline, C^6, so snap is continuous. Outside the
  waypoint times they hold the first / last waypoint with zero derivatives.
* :class:`AttitudeReference` is the attitude-only test of Sec. 4.1 (Eq. 44).

Units: s, m, rad throughout; world frame with z up.
"""
from __future__ import annotations

import csv
import io
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline

from ..so3 import euler_zxy_to_rot
from ..vehicle import G

__all__ = [
    "ReferenceSample", "TabulatedReference", "AttitudeSample", "Reference", "ReferenceError",
    "AggressiveReference", "LemniscateReference", "HelixReference",
    "AcrobaticLoopReference", "WaypointReference", "AttitudeReference",
    "load_waypoints_csv", "SPLINE_DEGREE", "YAW_SPLINE_DEGREE",
]

SPLINE_DEGREE = 7
"""Degree of the position spline of interpolated references (C^6: snap is C^2)."""

YAW_SPLINE_DEGREE = 5
"""Degree of the yaw spline (C^4; only yaw, yaw rate and yaw acceleration are used)."""

_POS_ORDER = 4  # position derivatives up to snap
_YAW_ORDER = 2  # yaw derivatives up to yaw acceleration


class ReferenceError(ValueError):
    """An invalid reference input; for files the message names the file and line."""


@dataclass(frozen=True)
class ReferenceSample:
    """Flat outputs of Eq. (34) and their derivatives at one time.

    Attributes
    ----------
    t : float
        Time (s).
    p, v, a, j, s : numpy.ndarray
        (3,) position (m), velocity (m/s), acceleration (m/s^2), jerk (m/s^3) and
        snap (m/s^4) in the world frame, z up.
    yaw, yaw_rate, yaw_acc : float
        Yaw ``psi`` (rad) and its first two time derivatives (rad/s, rad/s^2).
    """

    t: float
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    s: np.ndarray
    yaw: float
    yaw_rate: float
    yaw_acc: float


@dataclass(frozen=True)
class AttitudeSample:
    """Desired attitude of Sec. 4.1 at one time.

    Attributes
    ----------
    t : float
        Time (s).
    R : numpy.ndarray
        (3, 3) rotation body -> world, ``Rz(psi) Rx(phi) Ry(theta)``.
    w_B : numpy.ndarray
        (3,) body angular velocity in the body frame (rad/s), Eq. (7).
    dw_B : numpy.ndarray
        (3,) its time derivative (rad/s^2).
    euler : numpy.ndarray
        (3,) Z-X-Y Euler angles ``[phi, theta, psi]`` (rad).
    """

    t: float
    R: np.ndarray
    w_B: np.ndarray
    dw_B: np.ndarray
    euler: np.ndarray


# --------------------------------------------------------------------------------------
# Truncated Taylor-series arithmetic
# --------------------------------------------------------------------------------------

class _Jet:
    """Truncated Taylor series ``sum_k c[k] dt^k`` (k = 0..order), elementwise on arrays.

    Closed-form references are written once, in plain arithmetic plus :func:`_sin`,
    :func:`_cos`, :func:`_sqrt`; called with an ndarray they give positions, called with
    ``_Jet.variable(t)`` they give exact derivatives ``k! c[k]``.
    """

    __slots__ = ("c",)
    __array_ufunc__ = None  # make numpy scalars defer to our reflected operators

    def __init__(self, c):
        self.c = np.asarray(c, dtype=float)

    @classmethod
    def variable(cls, t, order):
        t = np.asarray(t, dtype=float)
        c = np.zeros((order + 1,) + t.shape)
        c[0] = t
        if order >= 1:
            c[1] = 1.0
        return cls(c)

    @classmethod
    def constant(cls, value, order):
        value = np.asarray(value, dtype=float)
        c = np.zeros((order + 1,) + value.shape)
        c[0] = value
        return cls(c)

    @property
    def order(self):
        return self.c.shape[0] - 1

    def _coeffs(self, other):
        """Coefficients of ``self`` and ``other`` truncated to a common order."""
        if isinstance(other, _Jet):
            n = min(self.order, other.order) + 1
            return self.c[:n], other.c[:n]
        b = np.zeros_like(self.c)
        b[0] = other
        return self.c, b

    def __add__(self, other):
        a, b = self._coeffs(other)
        return _Jet(a + b)

    __radd__ = __add__

    def __sub__(self, other):
        a, b = self._coeffs(other)
        return _Jet(a - b)

    def __rsub__(self, other):
        a, b = self._coeffs(other)
        return _Jet(b - a)

    def __neg__(self):
        return _Jet(-self.c)

    def __mul__(self, other):
        if not isinstance(other, _Jet):
            return _Jet(self.c * other)
        a, b = self._coeffs(other)
        out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
        for k in range(out.shape[0]):  # Cauchy product
            for i in range(k + 1):
                out[k] += a[i] * b[k - i]
        return _Jet(out)

    __rmul__ = __mul__

    def __truediv__(self, other):
        if not isinstance(other, _Jet):
            return _Jet(self.c / other)
        a, b = self._coeffs(other)
        q = np.zeros(np.broadcast_shapes(a.shape, b.shape))
        for k in range(q.shape[0]):  # from a = q * b
            acc = a[k] - sum(b[i] * q[k - i] for i in range(1, k + 1))
            q[k] = acc / b[0]
        return _Jet(q)

    def __rtruediv__(self, other):
        return _Jet.constant(np.broadcast_to(other, self.c.shape[1:]), self.order) / self

    def sin_cos(self):
        u = self.c
        s = np.zeros_like(u)
        c = np.zeros_like(u)
        s[0], c[0] = np.sin(u[0]), np.cos(u[0])
        for k in range(1, u.shape[0]):  # from s' = c u', c' = -s u'
            s[k] = sum(i * u[i] * c[k - i] for i in range(1, k + 1)) / k
            c[k] = -sum(i * u[i] * s[k - i] for i in range(1, k + 1)) / k
        return _Jet(s), _Jet(c)

    def sqrt(self):
        u = self.c
        r = np.zeros_like(u)
        r[0] = np.sqrt(u[0])
        for k in range(1, u.shape[0]):  # from r * r = u
            acc = u[k] - sum(r[i] * r[k - i] for i in range(1, k))
            r[k] = acc / (2.0 * r[0])
        return _Jet(r)

    def derivative(self):
        """Jet of ``d/dt``, one order lower."""
        k = np.arange(1, self.order + 1).reshape((-1,) + (1,) * (self.c.ndim - 1))
        return _Jet(k * self.c[1:])

    def derivatives(self):
        """``[f, f', ..., f^(order)]`` (axis 0)."""
        fact = np.array([math.factorial(k) for k in range(self.order + 1)], dtype=float)
        return fact.reshape((-1,) + (1,) * (self.c.ndim - 1)) * self.c


def _sin(x):
    return x.sin_cos()[0] if isinstance(x, _Jet) else np.sin(x)


def _cos(x):
    return x.sin_cos()[1] if isinstance(x, _Jet) else np.cos(x)


def _sqrt(x):
    return x.sqrt() if isinstance(x, _Jet) else np.sqrt(x)


def _as_jet(x, order):
    return x if isinstance(x, _Jet) else _Jet.constant(x, order)


# --------------------------------------------------------------------------------------
# Base classes
# --------------------------------------------------------------------------------------

class Reference(ABC):
    """A position-and-yaw reference: the flat outputs of Eq. (34) as functions of time.

    Attributes
    ----------
    duration : float
        Natural length of the flight (s), the default final time of a simulation that
        starts at ``t = 0``.
    """

    duration: float

    @abstractmethod
    def sample(self, t: float) -> ReferenceSample:
        """Position up to snap and yaw up to yaw acceleration at time ``t`` (s)."""

    @abstractmethod
    def positions(self, ts) -> np.ndarray:
        """(len(ts), 3) positions (m) at the times ``ts`` (s), vectorised."""

    @abstractmethod
    def yaws(self, ts) -> np.ndarray:
        """(len(ts),) yaw angles (rad) at the times ``ts`` (s), vectorised."""

    def sample_many(self, ts):
        """``(D, Y)``: D (5, n, 3) position up to snap, Y (3, n) yaw up to yaw acceleration,
        at the times ``ts``; the same numbers as :meth:`sample` at each time."""
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        out = [self.sample(t) for t in ts]
        D = np.array([[getattr(o, k) for o in out] for k in ("p", "v", "a", "j", "s")]).reshape(5, ts.size, 3)
        Y = np.array([[getattr(o, k) for o in out] for k in ("yaw", "yaw_rate", "yaw_acc")]).reshape(3, ts.size)
        return D, Y


class TabulatedReference:
    """A reference with its samples on a time grid computed once (:meth:`Reference.sample_many`).

    ``sample(t)`` at a grid time ``t0 + k dt`` returns the stored sample; any other time,
    and ``positions``/``yaws``, go to the wrapped reference. The simulator wraps position
    references this way, so a flight costs one vectorised evaluation of the reference.
    """

    def __init__(self, reference, t0, dt, n):
        self.reference, self.t0, self.dt, self.n = reference, float(t0), float(dt), int(n)
        self.duration = getattr(reference, "duration", None)
        D, Y = reference.sample_many(self.t0 + self.dt * np.arange(self.n))
        self._D, self._Y = D, Y

    def sample(self, t):
        x = (t - self.t0) / self.dt
        k = int(round(x))
        if 0 <= k < self.n and abs(x - k) < 1e-9:
            D, Y = self._D, self._Y
            return ReferenceSample(t=float(t), p=D[0, k], v=D[1, k], a=D[2, k], j=D[3, k], s=D[4, k],
                                   yaw=float(Y[0, k]), yaw_rate=float(Y[1, k]), yaw_acc=float(Y[2, k]))
        return self.reference.sample(t)

    def positions(self, ts):
        return self.reference.positions(ts)

    def yaws(self, ts):
        return self.reference.yaws(ts)


class _ClosedFormReference(Reference):
    """A reference given by a formula of ``t``, valid for any ``t`` (no clamping)."""

    def _position(self, t):
        """``(x, y, z)`` of ``t`` (ndarray or _Jet); a component may be a float."""
        raise NotImplementedError

    def _yaw(self, t):
        return 0.0

    def sample(self, t: float) -> ReferenceSample:
        t = float(t)
        tj = _Jet.variable(t, _POS_ORDER)
        d = np.stack([_as_jet(c, _POS_ORDER).derivatives() for c in self._position(tj)],
                     axis=-1)  # (5, 3): p, v, a, j, s
        y = _as_jet(self._yaw(_Jet.variable(t, _YAW_ORDER)), _YAW_ORDER).derivatives()
        return ReferenceSample(t=t, p=d[0], v=d[1], a=d[2], j=d[3], s=d[4],
                               yaw=float(y[0]), yaw_rate=float(y[1]), yaw_acc=float(y[2]))

    def sample_many(self, ts):
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        def table(value, order):  # a constant component has no time axis: broadcast it
            d = _as_jet(value, order).derivatives()
            return np.broadcast_to(d.reshape(order + 1, -1), (order + 1, ts.size))

        tj = _Jet.variable(ts, _POS_ORDER)
        D = np.stack([table(c, _POS_ORDER) for c in self._position(tj)], axis=-1)  # (5, n, 3)
        Y = table(self._yaw(_Jet.variable(ts, _YAW_ORDER)), _YAW_ORDER)
        return np.array(D), np.array(Y)

    def positions(self, ts) -> np.ndarray:
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        return np.stack([np.broadcast_to(np.asarray(c, dtype=float), ts.shape)
                         for c in self._position(ts)], axis=-1)

    def yaws(self, ts) -> np.ndarray:
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        return np.array(np.broadcast_to(np.asarray(self._yaw(ts), dtype=float), ts.shape))


def _positive(name, value):
    value = float(value)
    if not (np.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def _finite(name, value):
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


# --------------------------------------------------------------------------------------
# Closed-form references
# --------------------------------------------------------------------------------------

class AggressiveReference(_ClosedFormReference):
    """The aggressive trajectory of Sec. 4.2.1, Eq. (45); yaw 0, 20 s.

    ``x = 3 cos(2 pi t / 5)``, ``y = 2 sin(2 pi t / 5)``, ``z = 4 - 2 cos(2 pi t / 5)`` (m).
    """

    def __init__(self):
        self.duration = 20.0
        self.omega = 2.0 * np.pi / 5.0  # rad/s

    def _position(self, t):
        wt = self.omega * t
        c, s = _cos(wt), _sin(wt)
        return 3.0 * c, 2.0 * s, 4.0 - 2.0 * c  # Eq. (45)


class LemniscateReference(_ClosedFormReference):
    """The lemniscate of Bernoulli of Sec. 4.2.2, Eq. (46); yaw 0, 12 s.

    Parameters
    ----------
    R : float
        Size parameter (m); the curve passes through ``[0, +-R, z]``.
    w : float
        Angular rate of the parameter (rad/s); one lap takes ``2 pi / w``.
    z : float
        Constant altitude (m).
    """

    def __init__(self, R=4.0, w=np.pi / 3.0, z=1.0):
        self.R = _positive("R", R)
        self.w = _positive("w", w)
        self.z = _finite("z", z)
        self.duration = 12.0

    def _position(self, t):
        wt = self.w * t
        c, s = _cos(wt), _sin(wt)
        den = s * s + 1.0
        return -self.R * c * s / den, self.R * c / den, self.z  # Eq. (46)


class HelixReference(_ClosedFormReference):
    """A climbing, yawing helix (not from the paper; exercises yaw in flatness tests).

    ``x = r cos(w t)``, ``y = r sin(w t)``, ``z = z0 + climb t``, ``yaw = yaw_rate t``;
    10 s.

    Parameters
    ----------
    radius : float
        Helix radius ``r`` (m).
    omega : float
        Angular rate about the z axis ``w`` (rad/s).
    climb : float
        Vertical speed (m/s).
    yaw_rate : float
        Constant yaw rate (rad/s).
    z0 : float
        Altitude at ``t = 0`` (m).
    """

    def __init__(self, radius=2.0, omega=1.0, climb=0.5, yaw_rate=0.5, z0=1.0):
        self.radius = _positive("radius", radius)
        self.omega = _finite("omega", omega)
        self.climb = _finite("climb", climb)
        self.yaw_rate = _finite("yaw_rate", yaw_rate)
        self.z0 = _finite("z0", z0)
        self.duration = 10.0

    def _position(self, t):
        wt = self.omega * t
        return self.radius * _cos(wt), self.radius * _sin(wt), self.z0 + self.climb * t

    def _yaw(self, t):
        return self.yaw_rate * t


# --------------------------------------------------------------------------------------
# Interpolated references
# --------------------------------------------------------------------------------------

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
    must see the loop go on, not an abrupt stop (docs/design.md "References"). Velocity up to snap come from a degree-7 (C^6) interpolating B-spline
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
    ReferenceError
        On wrong shapes, non-finite values or times not strictly increasing.
    """

    def __init__(self, t, p, yaw=None):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p = np.asarray(p, dtype=float)
        yaw = np.zeros(t.shape) if yaw is None else np.atleast_1d(np.asarray(yaw, dtype=float))
        if t.ndim != 1 or t.size == 0:
            raise ReferenceError(f"t must be a non-empty 1-D array, got shape {t.shape}")
        if p.shape != (t.size, 3):
            raise ReferenceError(f"p must have shape ({t.size}, 3), got {p.shape}")
        if yaw.shape != t.shape:
            raise ReferenceError(f"yaw must have shape {t.shape}, got {yaw.shape}")
        for name, arr in (("t", t), ("p", p), ("yaw", yaw)):
            if not np.all(np.isfinite(arr)):
                raise ReferenceError(f"{name} contains NaN or inf")
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ReferenceError(f"times must be strictly increasing: t[{i}] = {t[i]:g} "
                                 f"after t[{i - 1}] = {t[i - 1]:g}")
        self.duration = max(float(t[-1]), 0.0)
        self._setup(t, p, np.unwrap(yaw))


_CSV_COLUMNS = ("t", "x", "y", "z", "yaw")
_CSV_REQUIRED = ("t", "x", "y", "z")


def load_waypoints_csv(path) -> WaypointReference:
    """Read time-stamped waypoints from a CSV file.

    The first non-blank line is a header naming the columns ``t, x, y, z`` and
    optionally ``yaw`` in any order (case and surrounding spaces ignored); each further
    non-blank line is one waypoint: ``t`` in s, ``x, y, z`` in m (world frame, z up),
    ``yaw`` in rad (0 if the column is absent). Lines starting with ``#`` are comments.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.

    Returns
    -------
    WaypointReference

    Raises
    ------
    ReferenceError
        For an unreadable or empty file, a header with a missing, unknown or repeated
        column, a row with the wrong number of fields, a non-numeric, NaN or inf field,
        fewer than 2 rows, or times not strictly increasing. The message is one line,
        ``"<path>, line <n>: <what is wrong>"``.
    """
    path = Path(path)

    def fail(line, msg):
        return ReferenceError(f"{path}, line {line}: {msg}")

    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ReferenceError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise fail(raw[:exc.start].count(b"\n") + 1, "not UTF-8 text") from None

    columns = None
    rows, lines = [], []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        for fields in reader:
            line = reader.line_num
            if (not fields or (len(fields) == 1 and not fields[0].strip())
                    or fields[0].lstrip().startswith("#")):
                continue
            if columns is None:
                columns = [f.strip().lower() for f in fields]
                header_line = line
                for name in columns:
                    if name not in _CSV_COLUMNS:
                        raise fail(line, f"unknown column {name!r} in header, expected "
                                         f"t, x, y, z and optionally yaw")
                    if columns.count(name) > 1:
                        raise fail(line, f"column {name!r} appears twice in header")
                missing = [c for c in _CSV_REQUIRED if c not in columns]
                if missing:
                    raise fail(line, f"header lacks column(s) {', '.join(missing)}")
                continue
            if len(fields) != len(columns):
                raise fail(line, f"expected {len(columns)} fields ({', '.join(columns)}), "
                                 f"found {len(fields)}")
            values = {}
            for name, field in zip(columns, fields):
                try:
                    value = float(field)
                except ValueError:
                    raise fail(line, f"{name} = {field.strip()!r} is not a number") from None
                if not math.isfinite(value):
                    raise fail(line, f"{name} = {field.strip()!r} is not finite")
                values[name] = value
            if rows and values["t"] <= rows[-1][0]:
                raise fail(line, f"time t = {values['t']:g} is not greater than "
                                 f"t = {rows[-1][0]:g} on line {lines[-1]}")
            rows.append([values[c] if c in values else 0.0 for c in _CSV_COLUMNS])
            lines.append(line)
    except csv.Error as exc:
        raise fail(reader.line_num, f"malformed CSV ({exc})") from None

    if columns is None:
        raise fail(1, "empty file, expected a header line 't, x, y, z[, yaw]'")
    if len(rows) < 2:
        raise fail(lines[-1] if lines else header_line,
                   f"need at least 2 waypoint rows, found {len(rows)}")
    data = np.array(rows)
    return WaypointReference(data[:, 0], data[:, 1:4], data[:, 4])


# --------------------------------------------------------------------------------------
# Attitude reference of Sec. 4.1
# --------------------------------------------------------------------------------------

class AttitudeReference:
    """The attitude-tracking test of Sec. 4.1, Eq. (44); 10 s.

    ``phi = A sin(W t)``, ``theta = A cos(W t)``, ``psi = 0`` (Z-X-Y Euler angles,
    ``R = Rz(psi) Rx(phi) Ry(theta)``). Body rates follow Eq. (7); their derivative is
    the exact time derivative of Eq. (7), computed with Taylor-series arithmetic.

    Parameters
    ----------
    amplitude : float
        ``A`` (rad), pi/9 in Eq. (44).
    omega : float
        ``W`` (rad/s), pi in Eq. (44).
    """

    def __init__(self, amplitude=np.pi / 9.0, omega=np.pi):
        self.amplitude = _finite("amplitude", amplitude)
        self.omega = _finite("omega", omega)
        self.duration = 10.0

    def _euler(self, t):
        wt = self.omega * t
        return self.amplitude * _sin(wt), self.amplitude * _cos(wt), 0.0 * t  # Eq. (44)

    def sample(self, t: float) -> AttitudeSample:
        """Desired attitude, body rates (rad/s) and body angular acceleration (rad/s^2)."""
        t = float(t)
        phi, theta, psi = self._euler(_Jet.variable(t, 2))
        rates = [e.derivative() for e in (phi, theta, psi)]  # order-1 jets
        sp, cp = phi.sin_cos()
        st, ct = theta.sin_cos()
        E = ((ct, 0.0, -cp * st),  # Eq. (7)
             (0.0, 1.0, sp),
             (st, 0.0, cp * ct))
        w = []
        for row in E:
            acc = _Jet.constant(0.0, 1)
            for e, r in zip(row, rates):
                acc = acc + e * r
            w.append(acc.derivatives())
        w = np.array(w)  # (3, 2): w_B, dw_B
        euler = np.array([phi.c[0], theta.c[0], psi.c[0]])
        return AttitudeSample(t=t, R=euler_zxy_to_rot(*euler), w_B=w[:, 0], dw_B=w[:, 1],
                              euler=euler)
