"""Shared parts of the references: the samples crossing the reference/controller border.

A position reference answers ``sample(t)`` with the flat outputs of Eq. (34),
``sigma = [p, psi]``, position up to snap and yaw up to its second derivative (Sec. 3.3);
:class:`AttitudeSample` is the desired attitude of Sec. 4.1. Units: s, m, rad; world
frame with z up.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

__all__ = ["ReferenceSample", "AttitudeSample", "Reference", "TabulatedReference",
           "InvalidReferenceError"]

_POS_ORDER = 4  # position derivatives up to snap
_YAW_ORDER = 2  # yaw derivatives up to yaw acceleration


class InvalidReferenceError(ValueError):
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

    Attributes
    ----------
    D : ndarray, shape (5, n, 3)
        Position and its derivatives up to snap at the grid times (``sample_many``).
    Y : ndarray, shape (3, n)
        Yaw, yaw rate and yaw acceleration at the grid times.
    """

    def __init__(self, reference, t0, dt, n):
        self.reference, self.t0, self.dt, self.n = reference, float(t0), float(dt), int(n)
        self.duration = getattr(reference, "duration", None)
        D, Y = reference.sample_many(self.t0 + self.dt * np.arange(self.n))
        self.D, self.Y = np.ascontiguousarray(D, dtype=float), np.ascontiguousarray(Y, dtype=float)

    def sample(self, t):
        x = (t - self.t0) / self.dt
        k = int(round(x))
        if 0 <= k < self.n and abs(x - k) < 1e-9:
            D, Y = self.D, self.Y
            return ReferenceSample(t=float(t), p=D[0, k], v=D[1, k], a=D[2, k], j=D[3, k], s=D[4, k],
                                   yaw=float(Y[0, k]), yaw_rate=float(Y[1, k]), yaw_acc=float(Y[2, k]))
        return self.reference.sample(t)

    def positions(self, ts):
        return self.reference.positions(ts)

    def derivatives(self, ts):
        """(5, n, 3) position ... snap at the times ``ts`` (n,), each as :meth:`sample` gives
        it: the stored sample at a grid time, the wrapped reference's ``sample`` at any other."""
        ts = np.asarray(ts, dtype=float).ravel()
        x = (ts - self.t0) / self.dt
        k = np.rint(x).astype(np.int64)        # int(round(x)): both round half to even
        on = (k >= 0) & (k < self.n) & (np.abs(x - k) < 1e-9)
        out = np.empty((5, ts.size, 3))
        out[:, on] = self.D[:, k[on]]
        for i in np.flatnonzero(~on):
            s = self.reference.sample(float(ts[i]))
            out[0, i], out[1, i], out[2, i], out[3, i], out[4, i] = s.p, s.v, s.a, s.j, s.s
        return out

    def yaws(self, ts):
        return self.reference.yaws(ts)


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
