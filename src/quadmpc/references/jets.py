"""Truncated Taylor-series ("jet") arithmetic for exact derivatives of closed forms.

The closed-form references of Eqs. (44)-(46) are evaluated on ``t + dt`` as a jet; the
k-th time derivative is ``k!`` times the k-th coefficient (snap for the MPC of Sec. 3.1,
angular acceleration for Eq. 7).
"""
from __future__ import annotations

import math

import numpy as np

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
