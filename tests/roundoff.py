"""Round-off bounds for tests that compare two float64 evaluations of the same formulas.

The error model (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., Ch. 3).
``U = 2^-53`` is the unit round-off of IEEE double. A computed sum or dot product of ``n``
terms satisfies ``|fl(x . y) - x . y| <= gamma(n) sum_i |x_i y_i|`` with
``gamma(n) = n U / (1 - n U)``, whatever the summation order and whether fused multiply-adds
are used (an FMA rounds once where a multiply and an add round twice, which only tightens
the bound). numpy's BLAS (every OpenBLAS kernel: Prescott, Sandybridge, Haswell, SkylakeX),
numpy's SIMD ufuncs (a few ulp at most) and numba's scalar code are all such evaluations,
so two of them differ by at most the sum of their two bounds.

A chain of operations then differs by those local errors, each multiplied by the derivative
of the rest of the chain (first-order analysis). Where every such factor is O(1) the chains
agree to about 1e2 U = 1e-14 relative, and the tests keep a tight relative tolerance with a
wide margin; where a factor is large (a singular branch) the test derives it from the
inputs and adds the product to its tolerance.

The longdouble helpers give a third evaluation in extended precision (64-bit significand
on x86-64), an oracle that depends on no BLAS; tests that need it skip where long double
is plain double.
"""
import math

import numpy as np

U = float(np.finfo(np.float64).eps) / 2.0
"""Unit round-off of IEEE double, 2^-53 = 1.1e-16."""

LONGDOUBLE_U = float(np.finfo(np.longdouble).eps) / 2.0
HAS_EXTENDED = LONGDOUBLE_U < U / 100.0
"""Whether ``np.longdouble`` carries at least 100x more precision than double (x86-64: 2^-64)."""


def gamma(n):
    """gamma_n = n U / (1 - n U): the relative error bound of an n-term sum or dot product."""
    return n * U / (1.0 - n * U)


def dot_error(x, y):
    """Bound on |fl(x . y) - x . y| for one evaluation, any order (Higham Thm 3.1 / Eq. 3.5)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    return gamma(x.size) * float(np.sum(np.abs(x * y)))


def matvec_error(M, v):
    """Per-row bound on |fl(M v) - M v| for one evaluation, any order: gamma_n |M| |v|."""
    M, v = np.asarray(M, float), np.asarray(v, float)
    return gamma(M.shape[1]) * (np.abs(M) @ np.abs(v))


def allocation_tie(D_inv, b, lo, hi):
    """Whether the strict test lo < (D^-1 b)_i < hi of Eq. (43)'s inside check can come out
    either way: some (D^-1 b)_i lies within two evaluations' round-off of a bound.

    Two evaluations of D^-1 b differ by at most 2 gamma_4 |D^-1| |b| per motor, so a motor
    whose exact demand is that close to ``lo`` or ``hi`` (scalars or per-motor arrays, RPM^2)
    may be called saturated by one and not by the other.
    """
    u = np.asarray(D_inv, float) @ np.asarray(b, float)
    tol = 2.0 * matvec_error(D_inv, b)
    lo, hi = np.broadcast_to(lo, 4), np.broadcast_to(hi, 4)
    return bool(np.any(np.minimum(np.abs(u - lo), np.abs(u - hi)) <= tol))


def sqrt_error(u, du):
    """Bound on |sqrt(u + d) - sqrt(u)| for |d| <= du, u >= 0: min(du / (2 sqrt(u)), sqrt(du))."""
    u, du = np.asarray(u, float), np.asarray(du, float)
    with np.errstate(divide="ignore"):
        return np.minimum(np.where(u > 0.0, du / (2.0 * np.sqrt(np.maximum(u, 0.0))), np.inf), np.sqrt(du))


def fsum_matvec(M, v):
    """M v with each row summed by math.fsum (correctly rounded): an order-free reference."""
    return np.array([math.fsum(M[i, k] * v[k] for k in range(len(v))) for i in range(M.shape[0])])
