"""Closed-form references of Sec. 4: Eq. (44) (attitude), Eq. (45), Eq. (46) and a helix.

Each formula is evaluated on a jet (:mod:`.jets`), so position up to snap and yaw up to
yaw acceleration are exact; defined for all ``t``. Units: s, m, rad; world frame, z up.
"""
from __future__ import annotations

import numpy as np

from ..so3 import euler_zxy_to_rot
from .base import _POS_ORDER, _YAW_ORDER, AttitudeSample, Reference, ReferenceSample, _finite, _positive
from .jets import _as_jet, _cos, _Jet, _sin

__all__ = ["AggressiveReference", "LemniscateReference", "HelixReference", "AttitudeReference"]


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
