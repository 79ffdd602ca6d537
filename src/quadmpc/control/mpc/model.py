"""The prediction model of Sec. 3.1: Eqs. (8)-(14) for one axis.

The quadruple integrator ``[p, v, a, j]`` with snap input, discretised exactly (Eq. 10),
its condensed prediction ``X = P U + M x(k)`` (Eq. 12) and the snap increments
``Delta U = S U + H u(k-1)`` (Eq. 14). The three world axes share the model.
"""
from __future__ import annotations

import numpy as np

__all__ = ["AXES", "discretize", "prediction_matrices", "increment_matrices", "cached_model"]

AXES = ("x", "y", "z")
"""World axes, in the order of the last-but-one index of every (.., 3, ..) array."""


def discretize(Ts):
    """A (4, 4) and B (4, 1) of Eq. (10) for one axis.

    The exact zero-order-hold discretisation of the quadruple integrator
    ``d/dt [p, v, a, j] = [v, a, j, s]`` with the snap ``s`` constant over ``Ts`` (s).
    """
    A = np.array([[1.0, Ts, Ts ** 2 / 2.0, Ts ** 3 / 6.0],
                  [0.0, 1.0, Ts, Ts ** 2 / 2.0],
                  [0.0, 0.0, 1.0, Ts],
                  [0.0, 0.0, 0.0, 1.0]])  # Eq. (10)
    B = np.array([[Ts ** 4 / 24.0], [Ts ** 3 / 6.0], [Ts ** 2 / 2.0], [Ts]])  # Eq. (10)
    return A, B


def prediction_matrices(A, B, N):
    """P (4N, N) and M (4N, 4) of Eq. (12): ``X = P U + M x(k)`` for one axis."""
    n = A.shape[0]
    powers = [np.eye(n)]
    for _ in range(N):
        powers.append(A @ powers[-1])
    P = np.zeros((n * N, N))
    for i in range(N):          # row block: x(k+i+1)
        for l in range(i + 1):  # column: u(k+l)
            P[n * i:n * (i + 1), l] = (powers[i - l] @ B)[:, 0]  # Eq. (12)
    M = np.vstack(powers[1:])  # Eq. (12)
    return P, M


def increment_matrices(N):
    """S (N, N) and H (N,) of Eq. (14): ``Delta U = S U + H u(k-1)`` for one axis."""
    S = np.eye(N) - np.eye(N, k=-1)  # Eq. (14)
    H = np.zeros(N)
    H[0] = -1.0                      # Eq. (14)
    return S, H


_MODEL_CACHE = {}


def cached_model(Ts):
    """A and B (flattened) of Eq. (10) for ``Ts``, computed once per value (the plans' cache)."""
    key = float(Ts)
    ab = _MODEL_CACHE.get(key)
    if ab is None:
        A, B = discretize(key)
        ab = _MODEL_CACHE[key] = (A, np.ascontiguousarray(B[:, 0]))
    return ab
