"""Optimisation-based control allocation, Sec. 3.4 (Eq. 43).

The attitude controller asks for a body torque and the position controller for a
thrust; the allocator turns ``b = [tau_x, tau_y, tau_z, T]`` into four motor speeds by
solving the box-constrained weighted least squares of Eq. (43)::

    min_u (b - D u)^T Q (b - D u)   s.t.  omega_min^2 <= u_i <= omega_max^2

with ``D`` the mixer of Eq. (3) and ``u = omega^2`` in RPM^2.

Eq. (43) is printed with ``D omega`` and ``omega_min <= omega <= omega_max``, but
``D`` of Eq. (3) acts on the *squared* speeds. We optimise over ``u = omega^2``; as
the speeds are non-negative and squaring is monotone there, the box on ``omega`` is
exactly the box ``[omega_min^2, omega_max^2]`` on ``u``, and the problem becomes a
convex QP with the unique minimiser returned here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from .._nbvec import NB, npclip, pymax, pymin, set4
from ..interfaces import AllocationError
from ..vehicle import Vehicle

__all__ = ["Allocator", "AllocationResult", "AllocationError", "AllocatorArrays", "DEFAULT_Q",
           "allocate_core", "allocate_nb", "roll_pitch_thrust_nb"]

DEFAULT_Q = (5.0, 5.0, 5.0, 10.0)
"""Diagonal of Q in Eq. (43), Table 2: weights on the squared residuals of tau_x,
tau_y, tau_z (N m) and T (N), in that order."""

_MAX_ITER = 100
"""Cap on active-set iterations; 4 variables need a handful. Reaching it is a bug
and raises :class:`AllocationError` rather than returning a non-optimal point."""

_MULT_RTOL = 1e-12
"""A bound's Lagrange multiplier counts as negative (release the bound) only below
``-_MULT_RTOL`` times the problem's gradient scale; this stops rounding from cycling."""


@dataclass(frozen=True)
class AllocationResult:
    """The solution of Eq. (43) for one demand; arrays are read-only.

    Attributes
    ----------
    omega_sq : numpy.ndarray, shape (4,)
        Squared motor speeds, RPM^2: the exact minimiser of Eq. (43).
    omega : numpy.ndarray, shape (4,)
        Motor speed commands, RPM: ``sqrt(omega_sq)``.
    saturated : bool
        True if any speed sits at ``omega_min`` or ``omega_max`` (a bound is active),
        so the demand is in general not met exactly.
    residual : numpy.ndarray, shape (4,)
        ``b - D omega_sq``: the unmet [tau_x, tau_y, tau_z] (N m) and T (N).
    """

    omega_sq: np.ndarray
    omega: np.ndarray
    saturated: bool
    residual: np.ndarray


def _validate_Q(Q):
    try:
        q = np.array(Q, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"Q: expected 4 numbers (the diagonal of Q), got {Q!r}") from None
    if q.shape != (4,):
        raise ValueError(f"Q: expected the 4 diagonal weights [tau_x, tau_y, tau_z, T], got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"Q: weights must be finite, got {q.tolist()}")
    if not np.all(q > 0.0):
        raise ValueError(f"Q: weights must be positive, got {q.tolist()}")
    return q


class AllocatorArrays(NamedTuple):
    """The precomputed data of an :class:`~quadmpc.control.allocation.Allocator`.

    Attributes
    ----------
    D_inv : ndarray, shape (4, 4)
        D^-1, [N m, N m, N m, N] -> RPM^2.
    A, A_inv : ndarray, shape (4, 4)
        The scaled problem's matrix sqrt(Q) D omega_max^2 and its inverse.
    w_sqrt : ndarray, shape (4,)
        sqrt of the diagonal of Q.
    faces : ndarray, shape (16, 4, 8)
        For each bit mask F of free variables, the rows (in increasing variable order,
        zero-padded to 4) of M with x_F = M @ [c, x] (mask 0 unused).
    u_lo, u_hi : float
        omega_min^2, omega_max^2, RPM^2.
    scale : float
        u = scale x (omega_max^2).
    norm_A : float
        Spectral norm of A.
    mult_rtol : float
        Relative tolerance on a negative multiplier (allocation._MULT_RTOL).
    max_iter : int
        Active-set iteration cap (allocation._MAX_ITER).
    """

    D_inv: np.ndarray
    A: np.ndarray
    A_inv: np.ndarray
    w_sqrt: np.ndarray
    faces: np.ndarray
    u_lo: float
    u_hi: float
    scale: float
    norm_A: float
    mult_rtol: float
    max_iter: int


class Allocator:
    """Motor-speed allocation by the box-constrained least squares of Eq. (43).

    Everything that does not depend on the demand is computed here, so :meth:`solve`
    costs one 4x4 matrix-vector product (plus the residual) when no motor saturates.

    Parameters
    ----------
    vehicle : quadmpc.vehicle.Vehicle
        Supplies the mixer ``D`` (Eq. 3) and the speed limits ``omega_min``,
        ``omega_max`` (RPM).
    Q : sequence of 4 float, optional
        Diagonal of the weight matrix Q, for [tau_x, tau_y, tau_z, T] (residuals in
        N m and N). Default ``(5, 5, 5, 10)`` from Table 2. Each must be positive and finite.

    Raises
    ------
    TypeError
        If ``vehicle`` is not a :class:`~quadmpc.vehicle.Vehicle`.
    ValueError
        If ``Q`` is not 4 positive finite numbers.

    Notes
    -----
    The demand ``b`` usually lies in the image of the box, and then ``u = D^{-1} b``
    (D is square and invertible for a quadrotor, checked by :class:`Vehicle`) is the
    minimiser with zero residual. Otherwise a primal active-set method (Nocedal and
    Wright, *Numerical Optimization*, Alg. 16.3, specialised to bounds) runs on a
    scaled problem: ``u = omega_max^2 x`` and rows weighted by ``sqrt(Q)``, so that
    the problem is ``min ||A x - c||^2`` over ``x`` in ``[omega_min^2/omega_max^2, 1]``
    with ``A = sqrt(Q) D omega_max^2`` (entries 0.5-50 for the paper's vehicle). It starts from the clipped
    unconstrained solution and stops at the KKT point: the free variables solve the
    least squares on their face (precomputed pseudo-inverses, one per face), the bound
    ones have multipliers of the right sign.
    The Hessian ``A^T A`` is positive definite, so that point is the unique minimiser.
    """

    def __init__(self, vehicle, Q=DEFAULT_Q):
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"vehicle: expected a quadmpc.vehicle.Vehicle, got {type(vehicle).__name__}")
        self._vehicle = vehicle
        self._q = _validate_Q(Q)
        D = np.array(vehicle.mixer, dtype=float)
        self._D = D
        self._u_lo = vehicle.omega_min ** 2
        self._u_hi = vehicle.omega_max ** 2
        scale = self._u_hi
        self._scale = scale
        self._w = np.sqrt(self._q)
        A = (self._w[:, None] * D) * scale                 # sqrt(Q) D omega_max^2
        A_inv = np.linalg.inv(A)
        self._A = A
        self._A_inv = A_inv
        self._D_inv = (A_inv * self._w[None, :]) * scale   # D^{-1} via the well-scaled A
        self._x_lo_list = [self._u_lo / scale] * 4
        self._x_hi_list = [1.0] * 4
        self._norm_A = float(np.linalg.norm(A, 2))
        self._faces = self._face_solvers(A)
        for arr in (self._D, self._q, self._D_inv):
            arr.setflags(write=False)
        faces = np.zeros((16, 4, 8))
        for mask, (free, M) in self._faces.items():
            faces[mask, :len(free)] = M
        self.arrays = AllocatorArrays(np.array(self._D_inv), np.array(A), np.array(A_inv), np.array(self._w),
                                      faces, float(self._u_lo), float(self._u_hi), float(scale),
                                      float(self._norm_A), float(_MULT_RTOL), int(_MAX_ITER))
        """:class:`AllocatorArrays`: the same precomputed numbers for :func:`allocate_core`."""

    @staticmethod
    def _face_solvers(A):
        """For each set F of free variables (bit mask), M with x_F = M @ [c, x].

        On the face where the others are fixed at x_B, the free ones solve the least
        squares ``min ||A_F x_F - (c - A_B x_B)||``, so ``M = [A_F^+, -A_F^+ A_B]``
        padded with zero columns for the free entries of ``x``. The pseudo-inverse of
        the (full column rank) A_F keeps the conditioning at cond(A), not cond(A)^2 as
        the normal equations would. Precomputed once: 15 faces of at most 4x4.
        """
        faces = {}
        for mask in range(1, 16):
            free = [i for i in range(4) if mask >> i & 1]
            fixed = [i for i in range(4) if not mask >> i & 1]
            A_F_pinv = np.linalg.pinv(A[:, free])
            M = np.zeros((len(free), 8))
            M[:, :4] = A_F_pinv
            M[:, [4 + i for i in fixed]] = -A_F_pinv @ A[:, fixed]
            faces[mask] = (tuple(free), M)
        return faces

    # Read-only views ------------------------------------------------------------
    @property
    def vehicle(self):
        """The vehicle whose mixer and limits are used."""
        return self._vehicle

    @property
    def Q(self):
        """Diagonal of Q, shape (4,) (read-only)."""
        return self._q

    @property
    def mixer(self):
        """D of Eq. (3), shape (4, 4), RPM^2 -> [N m, N m, N m, N] (read-only)."""
        return self._D

    @property
    def mixer_inv(self):
        """D^{-1}, shape (4, 4), [N m, N m, N m, N] -> RPM^2 (read-only)."""
        return self._D_inv

    @property
    def omega_sq_bounds(self):
        """(omega_min^2, omega_max^2), RPM^2."""
        return self._u_lo, self._u_hi

    # Solve ------------------------------------------------------------------------
    def solve(self, torque_B, thrust, bounds=None):
        """Motor speeds that best produce a body torque and thrust, Eq. (43).

        Parameters
        ----------
        torque_B : array_like, shape (3,)
            Desired body torque [tau_x, tau_y, tau_z], N m, body frame.
        thrust : float
            Desired collective thrust T along z_b, N.
        bounds : tuple of two array_like, shape (4,), optional
            Per-motor bounds ``(lo, hi)`` on the squared speeds, RPM^2, inside
            ``[omega_min^2, omega_max^2]``: the speeds the motors can reach by the next
            step (:class:`~quadmpc.control.controllers.MotorLead`); default the motor box.

        Returns
        -------
        AllocationResult
            The exact minimiser, its speeds, the saturation flag and the residual.

        Raises
        ------
        ValueError
            If ``torque_B`` is not 3 finite numbers or ``thrust`` not a finite number
            (the message names the argument).
        AllocationError
            If the active-set iteration fails to terminate (not expected to happen).
        """
        b = self._demand(torque_B, thrust)
        u = self._D_inv @ b                               # Eq. (3) inverted
        # strict inequalities: a speed exactly on a limit is reported as saturated
        if bounds is None:
            u_lo, u_hi, lo, hi = self._u_lo, self._u_hi, None, None
            ul = u.tolist()
            inside = min(ul) > u_lo and max(ul) < u_hi
        else:
            u_lo, u_hi = self._bounds(bounds)
            lo, hi = (u_lo / self._scale).tolist(), (u_hi / self._scale).tolist()
            inside = bool(np.all(u > u_lo) and np.all(u < u_hi))
        if inside:
            saturated = False
        else:
            x, state = self._active_set(self._w * b, lo, hi)
            u = x * self._scale
            u = np.where(state < 0, u_lo, np.where(state > 0, u_hi, u))   # bound values exactly
            np.clip(u, u_lo, u_hi, out=u)                 # rounding of free ones
            saturated = bool(state.any())
        residual = b - self._D @ u
        omega = np.sqrt(u)
        for arr in (u, omega, residual):
            arr.setflags(write=False)
        return AllocationResult(omega_sq=u, omega=omega, saturated=saturated, residual=residual)

    @staticmethod
    def _demand(torque_B, thrust):
        """b = [tau_x, tau_y, tau_z, T] as floats, validated (cheap: called at 200 Hz)."""
        tau = np.asarray(torque_B)
        if tau.dtype.kind not in "fiu":              # no strings, None or objects
            raise ValueError(f"torque_B: expected 3 numbers (N m), got {torque_B!r}")
        if tau.shape != (3,):
            raise ValueError(f"torque_B: expected 3 numbers (N m), got shape {tau.shape}")
        tx, ty, tz = (float(t) for t in tau.tolist())
        if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
            raise ValueError(f"torque_B: must be finite, got {[tx, ty, tz]}")
        if isinstance(thrust, (float, int, np.floating, np.integer)) and not isinstance(thrust, bool):
            T = float(thrust)
        else:
            arr = np.asarray(thrust)
            if arr.ndim != 0 or arr.dtype.kind not in "fiu":
                raise ValueError(f"thrust: expected a number (N), got {thrust!r}")
            T = float(arr)
        if not math.isfinite(T):
            raise ValueError(f"thrust: must be finite, got {T}")
        return np.array((tx, ty, tz, T))

    def _bounds(self, bounds):
        """Per-motor bounds (lo, hi), RPM^2, checked: finite, lo <= hi, inside the motor box."""
        try:
            lo, hi = (np.asarray(b, dtype=float).reshape(4) for b in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"bounds: expected (lo, hi), 4 squared speeds each, got {bounds!r}") from None
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)
                and np.all(lo >= self._u_lo * (1 - 1e-12)) and np.all(hi <= self._u_hi * (1 + 1e-12))):
            raise ValueError(f"bounds: need omega_min^2 <= lo <= hi <= omega_max^2, got lo {lo}, hi {hi}")
        return np.maximum(lo, self._u_lo), np.minimum(hi, self._u_hi)

    def _active_set(self, c, lo=None, hi=None):
        """Primal active-set method for min 0.5 ||A x - c||^2, x_lo <= x <= x_hi.

        ``lo``, ``hi``: per-motor bounds on x (lists of 4), default the motor box.
        Returns ``x`` and ``state`` (-1 at lower bound, +1 at upper, 0 free).
        """
        lo = self._x_lo_list if lo is None else lo
        hi = self._x_hi_list if hi is None else hi
        tol = _MULT_RTOL * self._norm_A * (self._norm_A + float(np.linalg.norm(c)))

        # feasible start: the unconstrained minimiser clipped to the box
        x = (self._A_inv @ c).tolist()
        state = [0, 0, 0, 0]
        for i in range(4):
            if x[i] <= lo[i]:
                x[i], state[i] = lo[i], -1
            elif x[i] >= hi[i]:
                x[i], state[i] = hi[i], 1

        for _ in range(_MAX_ITER):
            mask = sum(1 << i for i in range(4) if state[i] == 0)
            if mask:
                idx, M = self._faces[mask]
                # minimiser on the face: least squares in the free variables
                x_new = (M @ np.concatenate((c, x))).tolist()
                alpha, block, side = 1.0, -1, 0
                for k, i in enumerate(idx):           # ratio test against the bounds
                    if x_new[k] < lo[i]:
                        a, s = (lo[i] - x[i]) / (x_new[k] - x[i]), -1
                    elif x_new[k] > hi[i]:
                        a, s = (hi[i] - x[i]) / (x_new[k] - x[i]), 1
                    else:
                        continue
                    a = max(a, 0.0)                   # x_i may sit a rounding outside
                    if a < alpha:
                        alpha, block, side = a, i, s
                if block >= 0:                        # step to the first bound hit
                    for k, i in enumerate(idx):
                        x[i] += alpha * (x_new[k] - x[i])
                    x[block] = lo[block] if side < 0 else hi[block]
                    state[block] = side
                    continue
                for k, i in enumerate(idx):
                    x[i] = x_new[k]
            # at the minimiser of the face: check the bounds' multipliers (KKT)
            grad = (self._A.T @ (self._A @ x - c)).tolist()   # of 0.5 ||A x - c||^2
            j, worst = -1, -tol
            for i in range(4):
                lam = state[i] * -grad[i]             # lower: grad_i >= 0, upper: grad_i <= 0
                if state[i] and lam < worst:
                    j, worst = i, lam
            if j < 0:
                return np.array(x), np.array(state, dtype=np.int8)
            state[j] = 0                              # release the most violated bound
        raise AllocationError(
            f"active-set allocation did not terminate in {_MAX_ITER} iterations "
            f"for demand {(c / self._w).tolist()}; please report this")


ALLOC_NONFINITE, ALLOC_NOT_TERMINATED = 1, 2
"""Codes of :func:`allocate_core`."""


# ---------------------------------------------------------------------------------------
# Compiled form (numba): Allocator.solve on tuples, the same active-set iteration on the
# same precomputed face pseudo-inverses (Allocator.arrays), ties broken the same way (first
# index wins); sums left to right.
# ---------------------------------------------------------------------------------------
@njit(**NB)
def mat4_vec(M, v):
    """``M @ v`` for a (4, 4) array, each row summed left to right."""
    return (M[0, 0] * v[0] + M[0, 1] * v[1] + M[0, 2] * v[2] + M[0, 3] * v[3],
            M[1, 0] * v[0] + M[1, 1] * v[1] + M[1, 2] * v[2] + M[1, 3] * v[3],
            M[2, 0] * v[0] + M[2, 1] * v[1] + M[2, 2] * v[2] + M[2, 3] * v[3],
            M[3, 0] * v[0] + M[3, 1] * v[1] + M[3, 2] * v[2] + M[3, 3] * v[3])


@njit(**NB)
def active_set_nb(c, A, A_inv, faces, lo, hi, norm_A, mult_rtol, max_iter):
    """Allocator.active_set_nb on tuples: min 0.5 ||A x - c||^2 over x in [lo, hi] (4-tuples).

    Returns ``x`` and ``state`` (-1 at the lower bound, +1 at the upper, 0 free).
    """
    c_norm = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3])
    tol = mult_rtol * norm_A * (norm_A + c_norm)

    # feasible start: the unconstrained minimiser clipped to the box
    x = mat4_vec(A_inv, c)
    # int64 bound flags, not literals: numba compiles set4 once per literal argument
    free, lower, upper = np.int64(0), np.int64(-1), np.int64(1)
    state = (free, free, free, free)
    for i in range(4):
        if x[i] <= lo[i]:
            x = set4(x, i, lo[i])
            state = set4(state, i, lower)
        elif x[i] >= hi[i]:
            x = set4(x, i, hi[i])
            state = set4(state, i, upper)

    for _ in range(max_iter):
        mask = 0
        for i in range(4):
            if state[i] == 0:
                mask |= 1 << i
        if mask:
            M = faces[mask]
            # minimiser on the face, x_new (indexed by variable; rows of M by free rank)
            x_new = (0.0, 0.0, 0.0, 0.0)
            k = 0
            for i in range(4):
                if state[i] == 0:
                    val = (M[k, 0] * c[0] + M[k, 1] * c[1] + M[k, 2] * c[2] + M[k, 3] * c[3]
                           + M[k, 4] * x[0] + M[k, 5] * x[1] + M[k, 6] * x[2] + M[k, 7] * x[3])
                    x_new = set4(x_new, i, val)
                    k += 1
            alpha, block, side = 1.0, lower, free
            for i in range(4):                 # ratio test against the bounds
                if state[i] != 0:
                    continue
                if x_new[i] < lo[i]:
                    a, sd = (lo[i] - x[i]) / (x_new[i] - x[i]), -1
                elif x_new[i] > hi[i]:
                    a, sd = (hi[i] - x[i]) / (x_new[i] - x[i]), 1
                else:
                    continue
                a = pymax(a, 0.0)             # x_i may sit a rounding outside
                if a < alpha:
                    alpha, block, side = a, i, sd
            if block >= 0:                     # step to the first bound hit
                for i in range(4):
                    if state[i] == 0:
                        x = set4(x, i, x[i] + alpha * (x_new[i] - x[i]))
                x = set4(x, block, lo[block] if side < 0 else hi[block])
                state = set4(state, block, side)
                continue
            for i in range(4):
                if state[i] == 0:
                    x = set4(x, i, x_new[i])
        # at the minimiser of the face: the bounds' multipliers (KKT)
        Ax = mat4_vec(A, x)
        r = (Ax[0] - c[0], Ax[1] - c[1], Ax[2] - c[2], Ax[3] - c[3])
        jj, worst = lower, -tol
        for i in range(4):
            grad_i = A[0, i] * r[0] + A[1, i] * r[1] + A[2, i] * r[2] + A[3, i] * r[3]
            lam = float(state[i]) * -grad_i    # lower: grad_i >= 0, upper: grad_i <= 0
            if state[i] != 0 and lam < worst:
                jj, worst = i, lam
        if jj < 0:
            return x, state, True
        state = set4(state, jj, free)         # release the most violated bound
    return x, state, False                     # did not terminate (a bug to report)


@njit(**NB)
def allocate_core(tau, thrust, al, u_lo, u_hi):
    """Allocator.solve on tuples: ``al`` the :class:`AllocatorArrays`, ``u_lo``, ``u_hi`` the
    per-motor bounds (4-tuples, RPM^2); returns (omega 4-tuple, saturated, code): code 0, or
    :data:`ALLOC_NONFINITE` (a non-finite demand) or :data:`ALLOC_NOT_TERMINATED` (never
    expected). Kernels called through a function pointer cannot raise, hence the code."""
    w_sqrt, scale = al.w_sqrt, al.scale
    if not (math.isfinite(tau[0]) and math.isfinite(tau[1]) and math.isfinite(tau[2])
            and math.isfinite(thrust)):
        return (0.0, 0.0, 0.0, 0.0), False, ALLOC_NONFINITE
    b = (tau[0], tau[1], tau[2], thrust)
    u = mat4_vec(al.D_inv, b)                                  # Eq. (3) inverted
    inside = True
    for i in range(4):
        if not (u[i] > u_lo[i] and u[i] < u_hi[i]):  # strict: a speed on a limit is saturated
            inside = False
    saturated = False
    if not inside:
        c = (w_sqrt[0] * b[0], w_sqrt[1] * b[1], w_sqrt[2] * b[2], w_sqrt[3] * b[3])
        lo = (u_lo[0] / scale, u_lo[1] / scale, u_lo[2] / scale, u_lo[3] / scale)
        hi = (u_hi[0] / scale, u_hi[1] / scale, u_hi[2] / scale, u_hi[3] / scale)
        x, state, done = active_set_nb(c, al.A, al.A_inv, al.faces, lo, hi, al.norm_A, al.mult_rtol,
                                       al.max_iter)
        if not done:
            return (0.0, 0.0, 0.0, 0.0), False, ALLOC_NOT_TERMINATED
        for i in range(4):
            if state[i] < 0:
                ui = u_lo[i]                                    # bound values exactly
            elif state[i] > 0:
                ui = u_hi[i]
            else:
                ui = npclip(x[i] * scale, u_lo[i], u_hi[i])    # rounding of free ones
            u = set4(u, i, ui)
            if state[i] != 0:
                saturated = True
    return (math.sqrt(u[0]), math.sqrt(u[1]), math.sqrt(u[2]), math.sqrt(u[3])), saturated, 0


@njit(**NB)
def allocate_nb(torque, thrust, al, out_omega):
    """Motor speeds of Eq. (43): Allocator.solve, the same active-set iteration.

    Parameters
    ----------
    torque : ndarray, shape (3,)
        Desired body torque, N m.
    thrust : float
        Desired collective thrust, N.
    al : AllocatorArrays
        The allocator's precomputed data (:attr:`Allocator.arrays`).
    out_omega : ndarray, shape (4,)
        Written: motor speeds, RPM.

    Returns
    -------
    saturated : bool
        A bound is active (Allocator.solve's ``saturated``).

    Raises
    ------
    ValueError
        Non-finite demand (as Allocator.solve).
    AllocationError
        The iteration did not terminate within ``max_iter``.
    """
    lo, hi = al.u_lo, al.u_hi
    om, sat, code = allocate_core((torque[0], torque[1], torque[2]), thrust, al, (lo, lo, lo, lo),
                                  (hi, hi, hi, hi))
    if code == ALLOC_NONFINITE:
        raise ValueError("allocation: torque_B and thrust must be finite")
    if code == ALLOC_NOT_TERMINATED:
        raise AllocationError("active-set allocation did not terminate; please report this")
    for i in range(4):
        out_omega[i] = om[i]
    return sat


@njit(**NB)
def roll_pitch_thrust_nb(tau_x, tau_y, thrust, al, raise_to):
    """The collective thrust (N) Eq. (43) is asked for so that the rotors can give the roll and
    pitch torques ``tau_x``, ``tau_y`` (N m; no yaw torque) with every squared speed within
    [omega_min^2, omega_max^2]: ``thrust`` where they can; above the thrusts at which they can,
    the highest of those; below them, the lowest, but raised at most to ``raise_to`` (N, the
    weight for ``robust``). Where no thrust gives the torques (beyond the rotors), ``thrust``.

    Motor i's squared speed at thrust T is u0_i + T d_i, u0 = D^-1 [tau_x, tau_y, 0, 0] and
    d = D^-1 [0, 0, 0, 1]: an affine function of T, so each motor's range of thrusts is an
    interval and the thrusts that give the torques are their intersection.
    """
    D = al.D_inv
    lo, hi = -math.inf, math.inf
    for i in range(4):
        u0 = D[i, 0] * tau_x + D[i, 1] * tau_y
        d = D[i, 3]
        if d > 0.0:
            lo = pymax(lo, (al.u_lo - u0) / d)
            hi = pymin(hi, (al.u_hi - u0) / d)
        elif d < 0.0:
            lo = pymax(lo, (al.u_hi - u0) / d)
            hi = pymin(hi, (al.u_lo - u0) / d)
    if lo > hi:
        return thrust
    if thrust < lo:
        return pymax(thrust, pymin(lo, raise_to))
    return pymin(thrust, hi)
