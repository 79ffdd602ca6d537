"""Small vector helpers for numba kernels: 3- and 4-vectors as tuples (registers, no heap).

Every kernel of quadmpc uses these, so each operation has one compiled form: a dot product
sums left to right, a cross product is numpy's ``np.cross`` formula, and ``pymax``/``pymin``
keep Python's ``max``/``min`` semantics (NaN handling). ``NB`` are the options every kernel
is compiled with: cached, IEEE arithmetic (no reassociation, no fused multiply-add).
"""
from __future__ import annotations

import math

from numba import njit

__all__ = ["NB", "NB_LOOP", "argument_layout", "pymax", "pymin", "npclip", "vec3", "dot", "norm", "cross", "mat_cols_vec", "mat_vec",
           "set4", "write3", "write_cols", "copy_into", "fill", "all_finite"]

NB = dict(cache=True, fastmath=False)
"""Options of every quadmpc kernel: cached on disk, IEEE arithmetic."""
NB_LOOP = dict(NB, _nrt=False)
"""Options of the compiled loop and the controllers' step kernels: ``NB`` without numba's
runtime (no reference counts; nothing they call may allocate; docs/design/simulation-loops.md "One controller
interface, one compiled path")."""


@njit(**NB)
def pymax(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a`` (so a NaN ``a`` stays)."""
    return b if b > a else a


@njit(**NB)
def pymin(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@njit(**NB)
def npclip(x, lo, hi):
    """``np.clip`` of a float (NaN propagates)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@njit(**NB)
def vec3(v):
    return (v[0], v[1], v[2])


@njit(**NB)
def dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@njit(**NB)
def norm(u):
    return math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])


@njit(**NB)
def cross(u, v):
    # numpy's np.cross: (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0)
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


@njit(**NB)
def mat_cols_vec(c0, c1, c2, v):
    """``R @ v`` for ``R`` given by its columns ``c0, c1, c2``."""
    return (c0[0] * v[0] + c1[0] * v[1] + c2[0] * v[2],
            c0[1] * v[0] + c1[1] * v[1] + c2[1] * v[2],
            c0[2] * v[0] + c1[2] * v[1] + c2[2] * v[2])


@njit(**NB)
def mat_vec(M, v):
    """``M @ v`` for a (3, 3) array ``M``."""
    return (M[0, 0] * v[0] + M[0, 1] * v[1] + M[0, 2] * v[2],
            M[1, 0] * v[0] + M[1, 1] * v[1] + M[1, 2] * v[2],
            M[2, 0] * v[0] + M[2, 1] * v[1] + M[2, 2] * v[2])


@njit(**NB)
def set4(t, i, v):
    """The 4-tuple ``t`` with entry ``i`` replaced by ``v``."""
    return (v if i == 0 else t[0], v if i == 1 else t[1], v if i == 2 else t[2],
            v if i == 3 else t[3])


@njit(**NB)
def write3(out, v):
    out[0] = v[0]
    out[1] = v[1]
    out[2] = v[2]


@njit(**NB)
def write_cols(out, c0, c1, c2):
    for i in range(3):
        out[i, 0] = c0[i]
        out[i, 1] = c1[i]
        out[i, 2] = c2[i]


@njit(**NB)
def copy_into(dst, src):
    """``dst[...] = src`` for C-contiguous arrays of one size, as a loop: slice assignment
    needs numba's runtime (an overlap check, a temporary), which the loop's kernels are
    compiled without (docs/design/simulation-loops.md "One controller interface, one compiled path")."""
    d, s = dst.reshape(dst.size), src.reshape(src.size)
    for i in range(d.size):
        d[i] = s[i]


@njit(**NB)
def fill(dst, value):
    """``dst[...] = value`` for a C-contiguous array, as a loop (see :func:`copy_into`)."""
    d = dst.reshape(dst.size)
    for i in range(d.size):
        d[i] = value


@njit(**NB)
def all_finite(a):
    """``np.all(np.isfinite(a))`` for a C-contiguous array, without a temporary."""
    d = a.reshape(a.size)
    for i in range(d.size):
        if not math.isfinite(d[i]):
            return False
    return True


def argument_layout(a):
    """What numba's type of the argument ``a`` depends on: an array's dtype, number of
    dimensions, contiguity, writability and alignment; a tuple's class and its items' layouts;
    any other value's class (int, float, bool). A key for compiled entry points chosen in
    Python without numba's ``typeof`` of nested named tuples, which costs milliseconds."""
    import numpy as np
    if isinstance(a, np.ndarray):
        f = a.flags
        return (a.dtype.str, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    if isinstance(a, tuple):
        return (type(a), tuple(argument_layout(x) for x in a))
    return type(a)
