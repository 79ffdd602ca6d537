"""Linear MPC of the position loop: Sec. 3.1 (Eqs. 8-21) and Table 2.

Each world axis (x, y, z) has its own quadruple integrator, state ``[p, v, a, j]``
(m, m/s, m/s^2, m/s^3) and input snap (m/s^4), sampled every ``Ts`` (Eqs. 8-10).
The three axes share one model, one cost and the same constraint matrix, so
:class:`LinearMPC` builds one condensed QP (Eqs. 12-15 and 21) once and keeps a
persistent solver per axis; every :meth:`LinearMPC.solve` changes only the vectors
``q``, ``l`` and ``u``.

Decisions where the paper is ambiguous (docs/design.md "MPC constraints"):

* **Acceleration box (Eqs. 16-17).** Eq. (17) as printed freezes ``z_b`` at hover
  and would forbid any lateral acceleration. Here the thrust acceleration
  ``c = a + g z_w`` is boxed instead: with ``Tm = thrust_fraction * thrust_max / m``
  and unit shares ``(sx, sy, sz)``, ``|a_x| <= sx Tm``, ``|a_y| <= sy Tm`` and
  ``c_z`` in ``[thrust_min / m, sz Tm]`` (upright) or ``[-sz Tm, sz Tm]``
  (``inverted``, acrobatic flight). Every corner of the box has
  ``|c| <= Tm <= thrust_max / m``, so every planned acceleration is producible by a
  total thrust in ``[4 k_f omega_min^2, 4 k_f omega_max^2]``; upright, ``|c| >=
  c_z >= thrust_min / m`` too. In inverted mode the box contains ``c = 0``, which
  is within ``thrust_min / m`` (about 0.05 m/s^2 for Table 1) of producible.
  The box constrains ``a(k+1) ... a(k+N)``.
* **Snap box (Eqs. 18-20).** Eq. (19) projected on ``z_b`` frozen at hover would zero
  the lateral snap. Here Eq. (19) with Eq. (20) bounds the second derivative of the
  thrust magnitude (``|z_b| = 1``)::

      S_hi = (2/m) sum_i k_f (omega_i k_m (omega_max - omega_i) + omega_dot_i^2)
      S_lo = (2/m) sum_i k_f (omega_i k_m (omega_min - omega_i) + omega_dot_i^2)

  and every snap ``u(k+i)`` of every axis is boxed in ``[-S, S]`` with
  ``S = max(S_hi, -S_lo, 0)`` (isotropic reading). Speeds are in RPM and rates in
  RPM/s, as everywhere in quadmpc; ``k_m (omega_max - omega_i)`` is read as the
  largest motor acceleration, as Eq. (20) prints it.

Failure handling: the status of every axis's QP is checked. If an axis is not
``"solved"`` (maximum iterations, infeasible box, inaccurate solution, a solver
error) or its solution is not finite, the axis is first re-solved with the
acceleration box dropped (the snap box alone is always feasible); only if that
fails too does it fall back to the previous plan's
snaps shifted by one step (``u[1:]``, the last one repeated), re-propagated from
the current ``x(k)``, or to zero snap when there is no previous plan (first solve
after :meth:`LinearMPC.reset`). ``LinearMPC.n_failures`` counts the failed axis
solves, and the :class:`Plan` carries a readable status, the number of failed axes
and the per-axis solver status. The shift assumes ``solve()`` is called every ``Ts``.
A hard acceleration box can be infeasible when ``x(k)`` starts outside it or with
more jerk than the snap box can stop in time; that is such a failure.
"""
from __future__ import annotations

import contextlib
import io
import math
import sys
import time
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from quadmpc.vehicle import G

from ._kernel import (all_finite, predicted_thrust_accel, qp_axis, propagate, snap_bounds,
                          thrust_aligned_limits, unconstrained)

__all__ = [
    "MPCSettings", "LinearMPC", "Plan", "PlanOnlyResult", "simulate_plan_only",
    "discretize", "prediction_matrices", "increment_matrices", "accel_box", "adaptive_accel_box",
    "snap_bound",
    "motor_inputs_for_thrust", "QPSolver", "OSQPSolver", "OSQPFreshSolver", "DAQPSolver", "SOLVERS",
    "AXES", "NonFiniteInput",
]

AXES = ("x", "y", "z")
"""World axes, in the order of the last-but-one index of every (.., 3, ..) array."""


# ---------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MPCSettings:
    """Settings of :class:`LinearMPC`, validated on creation (Table 2 defaults).

    Attributes
    ----------
    Ts : float
        Sampling time, s (20 Hz planning, Sec. 4).
    N : int
        Prediction horizon, steps (Table 2).
    g1 : float
        Tracking-error weight of stages 1 ... N-1, 1/m^2 (G1 of Table 2).
    g1_terminal : float
        Tracking-error weight of the terminal stage N, 1/m^2 (G1 of Table 2).
    g2_first : float
        Weight of the first snap increment u(k) - u(k-1), s^8/m^2 (G2 of Table 2).
    g2 : float
        Weight of the other snap increments, s^8/m^2 (G2 of Table 2).
    thrust_fraction : float
        Share of thrust_max the acceleration box may use, in (0, 1].
    box_shares : tuple of float
        (sx, sy, sz): the box half-widths as shares of the usable thrust acceleration;
        positive, norm <= 1 so every box corner is producible.
    inverted : bool
        Allow negative thrust-acceleration z components (acrobatic flight).
    box : str
        "fixed": the same acceleration box at every stage, shares ``box_shares``;
        "adaptive": per stage, shares fitted around a predicted thrust acceleration
        (:func:`adaptive_accel_box`), still with every corner producible.
    snap_box : str
        "isotropic": every axis's snap within +-S of Eq. (19); "thrust-aligned": per stage
        and axis ``S |d_i| + S_rot sqrt(1 - d_i^2)`` with ``d`` the predicted thrust
        direction -- Eq. (19) bounds the snap along the thrust, the rest is the thrust
        turning, bounded by ``S_rot = |c| rotation_share * alpha_max`` (docs/design.md
        "Snap box").
    rotation_share : float
        Share of the largest roll/pitch angular acceleration the rotors can give that the
        plan may ask of the thrust direction (thrust-aligned snap box).
    rate_limit : float
        Largest rate (1/s) at which the plan may change its thrust acceleration c relative to
        its size: a per-stage jerk box ``|j_i| <= rate_limit |c|`` with c predicted from the
        previous plan, which bounds both the thrust direction's turning rate (rad/s) and the
        thrust's relative rate; 0 (default) for none. It keeps plans from swinging a small
        thrust through large angles near free fall (docs/design.md "Jerk box").
    solver : str
        QP backend, a key of :data:`SOLVERS`: "daqp" (default, exact dual active set),
        "osqp" (the paper's solver, persistent workspace and warm start) or
        "osqp-fresh" (the paper's setup: OSQP at its default settings, built afresh
        and solved cold at every step; the benchmark's reference).
    shortcut : bool
        Try the unconstrained minimiser first (a precomputed linear gain); when it
        satisfies every constraint it is the exact solution and the QP is skipped.
    eps_abs : float
        OSQP absolute tolerance.
    eps_rel : float
        OSQP relative tolerance.
    max_iter : int
        Iteration limit of the QP backend (OSQP ADMM iterations, DAQP active-set changes).
    polish : bool
        OSQP solution polishing (an active-set refinement of the ADMM solution).
    polish_refine_iter : int
        OSQP iterative-refinement steps of the polished solution.
    scaling : int
        OSQP Ruiz-equilibration iterations (the condensed Hessian is badly scaled).
    warm_start : bool
        Start each solve from the previous solution shifted by one step.

    Notes
    -----
    The condensed Hessian has a condition number of about 6.5e5 (late snaps barely
    move positions within the horizon), and OSQP's defaults (eps 1e-3, no polishing)
    give first snaps off by up to 100 % against an exact solve. With eps 1e-7,
    polishing and 30 refinement steps (3 are not enough for polishing to succeed
    here), the first snap is within 1.1e-4 of DAQP's (relative, floor 1 m/s^4) on
    plan-only runs of Eq. (45), the lemniscate and 3 m / 10 m steps; the whole
    sequence is within 2e-6, except on the saturated 10 m step, where polishing can
    miss a degenerate active set (2e-3). Median 1.1 ms for the three axes.
    DAQP is exact and about 0.3 ms.
    """

    Ts: float = 0.05
    N: int = 50
    g1: float = 20.0
    g1_terminal: float = 200.0
    g2_first: float = 0.01
    g2: float = 0.005
    thrust_fraction: float = 0.9
    box_shares: tuple = (0.5, 0.5, 0.7071067811865476)
    inverted: bool = False
    box: str = "fixed"
    snap_box: str = "thrust-aligned"
    rotation_share: float = 0.25
    rate_limit: float = 0.0
    solver: str = "daqp"
    shortcut: bool = True
    eps_abs: float = 1e-7
    eps_rel: float = 1e-7
    max_iter: int = 10000
    polish: bool = True
    polish_refine_iter: int = 30
    scaling: int = 10
    warm_start: bool = True

    def __post_init__(self):
        def number(name, positive=True):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)):
                raise ValueError(f"{name}: expected a number, got {val!r}")
            if not math.isfinite(val):
                raise ValueError(f"{name}: must be finite, got {val}")
            if positive and val <= 0.0:
                raise ValueError(f"{name}: must be positive, got {val}")
            if not positive and val < 0.0:
                raise ValueError(f"{name}: must be >= 0, got {val}")
            object.__setattr__(self, name, float(val))

        def integer(name, minimum):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)):
                raise ValueError(f"{name}: expected an integer, got {val!r}")
            if val < minimum:
                raise ValueError(f"{name}: must be >= {minimum}, got {val}")
            object.__setattr__(self, name, int(val))

        def flag(name):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name}: expected True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))

        for name in ("Ts", "g1", "g1_terminal", "g2_first", "g2", "thrust_fraction", "eps_abs",
                     "rotation_share"):
            number(name)
        number("eps_rel", positive=False)
        number("rate_limit", positive=False)
        if self.thrust_fraction > 1.0:
            raise ValueError(f"thrust_fraction: must be <= 1, got {self.thrust_fraction}")
        integer("N", 2)
        integer("max_iter", 1)
        integer("polish_refine_iter", 0)
        integer("scaling", 0)
        for name in ("inverted", "polish", "warm_start", "shortcut"):
            flag(name)
        try:
            shares = tuple(float(s) for s in self.box_shares)
        except (TypeError, ValueError):
            raise ValueError(f"box_shares: expected three numbers, got {self.box_shares!r}") from None
        if len(shares) != 3 or not all(math.isfinite(s) and s > 0.0 for s in shares):
            raise ValueError(f"box_shares: expected three positive finite numbers, got {self.box_shares!r}")
        if math.fsum(s * s for s in shares) > 1.0 + 1e-12:
            raise ValueError(f"box_shares: norm must be <= 1 (corners producible), got {math.hypot(*shares)}")
        object.__setattr__(self, "box_shares", shares)
        if self.snap_box not in ("isotropic", "thrust-aligned"):
            raise ValueError(f"snap_box: expected 'isotropic' or 'thrust-aligned', got {self.snap_box!r}")
        if self.box not in ("fixed", "adaptive"):
            raise ValueError(f"box: expected 'fixed' or 'adaptive', got {self.box!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver: unknown solver {self.solver!r} (known: {', '.join(SOLVERS)})")


# ---------------------------------------------------------------------------
# Model and condensed prediction
# ---------------------------------------------------------------------------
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


def accel_box(vehicle, settings):
    """Bounds on the acceleration a (m/s^2), shapes (3,): the reinterpreted Eqs. (16)-(17).

    ``|a_x| <= sx Tm``, ``|a_y| <= sy Tm`` and ``c_z = a_z + g`` in
    ``[thrust_min / m, sz Tm]`` (upright) or ``[-sz Tm, sz Tm]`` (inverted), with
    ``Tm = thrust_fraction * thrust_max / m`` (module docstring).
    """
    Tm = settings.thrust_fraction * vehicle.thrust_max / vehicle.mass
    sx, sy, sz = settings.box_shares
    cz_lo = -sz * Tm if settings.inverted else vehicle.thrust_min / vehicle.mass
    lo = np.array([-sx * Tm, -sy * Tm, cz_lo - G])
    hi = np.array([sx * Tm, sy * Tm, sz * Tm - G])
    return lo, hi


def adaptive_accel_box(vehicle, settings, c_pred):
    """Per-stage bounds on a (m/s^2), shapes (N, 3), fitted around predicted thrust
    accelerations ``c_pred`` (N, 3) (docs/design.md "Adaptive acceleration box").

    With ``Tm`` as in :func:`accel_box` and ``d = |c_pred| / Tm`` (scaled to norm
    ``ADAPTIVE_MAX_SHARE`` when larger), the shares are ``s_i = sqrt(d_i^2 + (1 - |d|^2) / 3)``:
    the predicted vector fits in the box and the remaining budget is spread evenly, so
    ``|s| = 1`` and every corner is producible, as for the fixed box. The z bounds follow
    :func:`accel_box` (``c_z >= thrust_min / m`` upright).
    """
    Tm = settings.thrust_fraction * vehicle.thrust_max / vehicle.mass
    d = np.abs(np.asarray(c_pred, dtype=float)) / Tm
    norm = np.sqrt(np.sum(d * d, axis=1, keepdims=True))
    d = np.where(norm > ADAPTIVE_MAX_SHARE, d * (ADAPTIVE_MAX_SHARE / np.maximum(norm, 1e-300)), d)
    slack = 1.0 - np.sum(d * d, axis=1, keepdims=True)
    shares = np.sqrt(d * d + slack / 3.0)
    hi = shares * Tm
    lo = -hi
    if not settings.inverted:
        lo[:, 2] = vehicle.thrust_min / vehicle.mass
    hi[:, 2] -= G
    lo[:, 2] -= G
    return lo, hi


ADAPTIVE_MAX_SHARE = 0.98
"""Largest share of the usable thrust a predicted vector may take in the adaptive box; the
rest keeps every axis of the box at least sqrt(0.04 / 3) = 0.115 of it wide."""


def snap_bound(vehicle, motor_rpm, motor_rate):
    """Half-width S of the per-axis snap box (m/s^4), Eqs. (18)-(20) on the thrust magnitude.

    Parameters
    ----------
    vehicle : Vehicle
    motor_rpm : array_like, shape (4,)
        Motor speeds omega_i, RPM.
    motor_rate : array_like, shape (4,)
        Motor accelerations omega_dot_i, RPM/s.

    Returns
    -------
    S, S_hi, S_lo : float
        ``S = max(S_hi, -S_lo, 0)`` and the two bounds of Eq. (19), m/s^4.
    """
    w = np.asarray(motor_rpm, dtype=float)
    wd = np.asarray(motor_rate, dtype=float)
    # (2/m) sum_i k_f (omega_i omega_ddot_i + omega_dot_i^2), Eq. (19), with the extreme
    # motor accelerations k_m (omega_max - omega_i), k_m (omega_min - omega_i) of Eq. (20)
    S_hi, S_lo = snap_bounds(w, wd, vehicle.k_f, vehicle.mass, vehicle.k_m, vehicle.omega_min,
                             vehicle.omega_max)
    return max(S_hi, -S_lo, 0.0), S_hi, S_lo


def motor_inputs_for_thrust(vehicle, a, j):
    """Equal motor speeds (RPM) and rates (RPM/s) producing the thrust of acceleration ``a``.

    The thrust is ``T = m |c|`` with ``c = a + g z_w`` (Eq. 5), shared by four equal
    rotors, ``T = 4 k_f omega^2``; its rate is ``dT/dt = m (c . j) / |c|``, so
    ``omega_dot = dT/dt / (8 k_f omega)``. The speed is clipped to
    ``[omega_min, omega_max]`` (which also keeps the rate finite at ``c = 0``).

    Parameters
    ----------
    a, j : array_like, shape (3,)
        Acceleration (m/s^2) and jerk (m/s^3) in the world frame.
    """
    c = np.asarray(a, dtype=float) + np.array([0.0, 0.0, G])
    norm_c = float(np.linalg.norm(c))
    T = vehicle.mass * norm_c
    w = min(max(math.sqrt(T / (4.0 * vehicle.k_f)), vehicle.omega_min), vehicle.omega_max)
    dT = vehicle.mass * float(c @ np.asarray(j, dtype=float)) / norm_c if norm_c > 0.0 else 0.0
    wd = dT / (8.0 * vehicle.k_f * w) if w > 0.0 else 0.0
    return np.full(4, w), np.full(4, wd)


# ---------------------------------------------------------------------------
# QP backends:  min 0.5 U' H U + q' U  s.t.  l <= A U <= u
# ---------------------------------------------------------------------------
class QPSolver(Protocol):
    """A persistent QP: matrices set once, vectors changed at every solve."""

    def setup(self, H, A):
        """Set the Hessian H (n, n) and the constraint matrix A (m, n), dense arrays."""

    def solve(self, q, l, u):
        """Solve; returns ``(x, status_ok, status_text, iterations)``."""

    def reset(self):
        """Forget the warm start."""

    def warm_start(self, x):
        """Start the next solve from the primal guess ``x`` (may be ignored)."""

    uses_primal_guess: bool
    """Whether :meth:`warm_start` is used (the shifted previous plan is built only then)."""


class OSQPSolver:
    """OSQP 1.x backend: one persistent workspace, ``update(q=, l=, u=)`` per solve."""

    uses_primal_guess = True

    def __init__(self, settings):
        self.settings = settings
        self._solver = None
        self._x_guess = None

    def _osqp_settings(self):
        s = self.settings
        return dict(verbose=False, eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter,
                    polishing=s.polish, polish_refine_iter=s.polish_refine_iter,
                    scaling=s.scaling, warm_starting=s.warm_start)

    def setup(self, H, A):
        n, m = H.shape[0], A.shape[0]
        self._m = m
        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(sp.csc_matrix(H), format="csc"), np.zeros(n), sp.csc_matrix(A),
                           np.full(m, -np.inf), np.full(m, np.inf), **self._osqp_settings())

    def reset(self):
        self._x_guess = None
        if self._solver is not None:
            n = self._solver.n
            self._solver.warm_start(x=np.zeros(n), y=np.zeros(self._m))

    def warm_start(self, x):
        self._x_guess = np.asarray(x, dtype=float)

    def solve(self, q, l, u):
        self._solver.update(q=q, l=l, u=u)
        if self._x_guess is not None:
            self._solver.warm_start(x=self._x_guess)
            self._x_guess = None
        # OSQP 1.x prints one line per solve through sys.stdout even when not verbose
        with contextlib.redirect_stdout(io.StringIO()) as out:
            res = self._solver.solve(raise_error=False)
        _pass_on(out.getvalue())
        ok = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        return np.array(res.x, dtype=float), bool(ok), str(res.info.status), int(res.info.iter)


class OSQPFreshSolver(OSQPSolver):
    """The paper's setup as a reference: OSQP at its default settings, the QP built afresh
    and solved cold at every step (no warm start, no persistent workspace)."""

    def setup(self, H, A):
        self._H = sp.triu(sp.csc_matrix(H), format="csc")
        self._A = sp.csc_matrix(A)

    def reset(self):
        pass

    def warm_start(self, x):
        pass

    def solve(self, q, l, u):
        solver = osqp.OSQP()
        solver.setup(self._H, q, self._A, l, u, verbose=False)
        with contextlib.redirect_stdout(io.StringIO()) as out:
            res = solver.solve(raise_error=False)
        _pass_on(out.getvalue())
        ok = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        return np.array(res.x, dtype=float), bool(ok), str(res.info.status), int(res.info.iter)


_OSQP_CHATTER = "Polishing not needed - no active set detected at optimal point"


def _pass_on(text):
    """Print what OSQP wrote except its unguarded polishing note (osqp/osqp#785)."""
    rest = "".join(line for line in text.splitlines(keepends=True) if not line.startswith(_OSQP_CHATTER))
    if rest:
        sys.stdout.write(rest)


_DAQP_EXIT = {1: "solved", 2: "solved (soft constraints violated)", -1: "primal infeasible",
              -2: "cycling", -3: "unbounded", -4: "maximum iterations reached",
              -5: "nonconvex", -6: "initial point infeasible"}


class DAQPSolver:
    """DAQP backend (dual active set, exact up to round-off): a persistent ``daqp.Model``.

    ``daqp`` is imported on setup, so it is needed only when this backend is chosen.
    """

    uses_primal_guess = False

    def __init__(self, settings):
        self.settings = settings
        self._model = None

    def setup(self, H, A):
        import daqp

        self._daqp = daqp
        self._H = np.ascontiguousarray(H, dtype=float)
        self._A = np.ascontiguousarray(A, dtype=float)
        self._new_model()

    def _new_model(self):
        m, n = self._A.shape
        self._model = self._daqp.Model()
        flag, _ = self._model.setup(self._H, np.zeros(n), self._A, np.full(m, 1e30), np.full(m, -1e30))
        if flag < 0:
            raise RuntimeError(f"DAQP setup failed (exit flag {flag})")
        self._model.settings = {"iter_limit": self.settings.max_iter}

    def reset(self):
        """Nothing to forget: DAQP is exact from any starting working set, and rebuilding the
        model costs about 1.4 ms. A failed solve is retried once on a fresh model instead."""

    def warm_start(self, x):
        """DAQP warm-starts from its previous active set; a primal guess is not used."""

    def solve(self, q, l, u):
        # DAQP wants finite bounds; 1e30 is its "no bound".
        l = np.maximum(np.asarray(l, dtype=float), -1e30)
        u = np.minimum(np.asarray(u, dtype=float), 1e30)
        flag = self._model.update(f=np.asarray(q, dtype=float), bupper=u, blower=l)
        if flag < 0:
            return np.full(self._A.shape[1], np.nan), False, f"update failed (exit flag {flag})", 0
        x, _, exitflag, info = self._model.solve()
        if exitflag != 1 and exitflag != -1:  # not infeasible: retry once from scratch
            self._new_model()
            self._model.update(f=np.asarray(q, dtype=float), bupper=u, blower=l)
            x, _, exitflag, info = self._model.solve()
        ok = exitflag == 1
        text = _DAQP_EXIT.get(int(exitflag), f"exit flag {exitflag}")
        return np.array(x, dtype=float), ok, text, int(info["iterations"])


SOLVERS = {"daqp": DAQPSolver, "osqp": OSQPSolver, "osqp-fresh": OSQPFreshSolver}
"""QP backends by name; each takes an :class:`MPCSettings` and follows :class:`QPSolver`."""


# ---------------------------------------------------------------------------
# Plan
# ---------------------------------------------------------------------------
_MODEL_CACHE = {}


def _model(Ts):
    """A and B (flattened) of Eq. (10) for ``Ts``, computed once per value."""
    key = float(Ts)
    ab = _MODEL_CACHE.get(key)
    if ab is None:
        A, B = discretize(key)
        ab = _MODEL_CACHE[key] = (A, np.ascontiguousarray(B[:, 0]))
    return ab


@dataclass(frozen=True)
class Plan:
    """One MPC solution: per-axis quadruple-integrator trajectories with piecewise-constant snap.

    Attributes
    ----------
    t0 : float
        Time of x(k), s.
    Ts : float
        Interval of each constant snap, s.
    x0 : ndarray, shape (3, 4)
        Per axis [p, v, a, j] at t0 (m, m/s, m/s^2, m/s^3).
    snaps : ndarray, shape (N, 3)
        Snap over [t0 + k Ts, t0 + (k+1) Ts), m/s^4.
    status : str
        "solved", or the failed axes with their solver status and fallback.
    n_failed_axes : int
        Axes whose QP failed and which use the fallback.
    axis_status : tuple of str
        Solver status text per axis.
    iterations : tuple of int
        Solver iterations per axis.
    solve_time : float
        Wall time of the whole :meth:`LinearMPC.solve` (3 axes, vectors included), s.
    accel_lo, accel_hi : ndarray, shape (N, 3)
        Acceleration bounds used at the stages a(k+1) ... a(k+N), m/s^2.
    snap_bound : float
        S of Eq. (19) at this solve, m/s^4.
    snap_limits : ndarray, shape (N, 3)
        Half-widths of the snap box used per stage and axis, m/s^4 (``snap_bound`` everywhere
        for the isotropic box).
    jerk_limits : ndarray, shape (N, 3), or None
        Half-widths of the jerk box at j(k+1) ... j(k+N), m/s^3 (``MPCSettings.rate_limit``);
        None without one.
    """

    t0: float
    Ts: float
    x0: np.ndarray
    snaps: np.ndarray
    status: str
    n_failed_axes: int
    axis_status: tuple
    iterations: tuple
    solve_time: float
    accel_lo: np.ndarray
    accel_hi: np.ndarray
    snap_bound: float
    snap_limits: np.ndarray = None
    jerk_limits: np.ndarray = None
    _states: np.ndarray = field(init=False, repr=False, compare=False)

    @classmethod
    def _owned(cls, t0, Ts, x0, snaps, status, n_failed_axes, axis_status, iterations, solve_time,
               accel_lo, accel_hi, snap_bound, snap_limits, jerk_limits=None):
        """A plan from arrays the caller hands over (no copies; the MPC's fast path)."""
        plan = object.__new__(cls)
        A, B = _model(Ts)
        states = np.empty((snaps.shape[0] + 1, 3, 4))
        propagate(x0, snaps, A, B, states)  # Eq. (9), per axis
        for arr in (x0, snaps, accel_lo, accel_hi, snap_limits, states):
            arr.setflags(write=False)
        if jerk_limits is not None:
            jerk_limits.setflags(write=False)
        plan.__dict__.update(t0=t0, Ts=Ts, x0=x0, snaps=snaps, status=status, n_failed_axes=n_failed_axes,
                             axis_status=axis_status, iterations=iterations, solve_time=solve_time,
                             accel_lo=accel_lo, accel_hi=accel_hi, snap_bound=snap_bound,
                             snap_limits=snap_limits, jerk_limits=jerk_limits,
                             _states=states)  # frozen: no setattr after this
        return plan

    def __post_init__(self):
        x0 = np.array(self.x0, dtype=float)
        snaps = np.array(self.snaps, dtype=float)
        A, B = _model(self.Ts)
        states = np.empty((snaps.shape[0] + 1, 3, 4))
        propagate(x0, snaps, A, B, states)  # Eq. (9), per axis
        for name, val in (("x0", x0), ("snaps", snaps), ("_states", states),
                          ("accel_lo", np.array(self.accel_lo, dtype=float)),
                          ("accel_hi", np.array(self.accel_hi, dtype=float))):
            val.setflags(write=False)
            object.__setattr__(self, name, val)

    @property
    def N(self):
        """Horizon, steps."""
        return self.snaps.shape[0]

    @property
    def first_snap(self):
        """u(k), the snap applied until the next solve, m/s^4, shape (3,)."""
        return self.snaps[0]

    def states(self):
        """Predicted states at t0 + k Ts, k = 0 ... N: shape (N+1, 3, 4), per axis [p, v, a, j]."""
        return self._states.copy()

    def evaluate(self, t):
        """Position, velocity, acceleration, jerk and snap of the plan at time ``t`` (s).

        Exact: over ``[t0 + k Ts, t0 + (k+1) Ts)`` the snap is constant and ``p`` a
        quartic. Beyond the horizon the last snap is held; before ``t0`` the first
        interval's polynomial is extended.

        Parameters
        ----------
        t : float or array_like, shape (n,)

        Returns
        -------
        p, v, a, j, s : ndarray, shape (3,) or (n, 3)
            m, m/s, m/s^2, m/s^3, m/s^4.
        """
        t_arr = np.asarray(t, dtype=float)
        scalar = t_arr.ndim == 0
        t_arr = np.atleast_1d(t_arr)
        N = self.N
        # a time within round-off of a sample belongs to the interval it starts
        k = np.clip(np.floor((t_arr - self.t0) / self.Ts + 1e-9).astype(int), 0, N)
        tau = (t_arr - (self.t0 + k * self.Ts))[:, None]
        x = self._states[k]                     # (n, 3, 4)
        s = self.snaps[np.minimum(k, N - 1)]    # (n, 3)
        p0, v0, a0, j0 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        p = p0 + tau * (v0 + tau * (a0 / 2.0 + tau * (j0 / 6.0 + tau * s / 24.0)))
        v = v0 + tau * (a0 + tau * (j0 / 2.0 + tau * s / 6.0))
        a = a0 + tau * (j0 + tau * s / 2.0)
        j = j0 + tau * s
        out = (p, v, a, j, s.copy())
        return tuple(o[0] for o in out) if scalar else out


# ---------------------------------------------------------------------------
# The controller
# ---------------------------------------------------------------------------
class LinearMPC:
    """The LMPC of Sec. 3.1: three identical condensed QPs (x, y, z), built once.

    Parameters
    ----------
    vehicle : Vehicle
        Mass, thrust limits and motor model for the constraints.
    settings : MPCSettings

    Attributes
    ----------
    A, B : ndarray
        Eq. (10), shapes (4, 4) and (4, 1).
    P, M : ndarray
        Eq. (12), shapes (4N, N) and (4N, 4).
    S, H : ndarray
        Eq. (14), shapes (N, N) and (N,).
    hessian : ndarray, shape (N, N)
        ``2 (P' E' G1 E P + S' G2 S)``, Eq. (21) in the solver's ``0.5 U' H U`` form.
    constraint_matrix : ndarray, shape (2N, N), or (3N, N) with a jerk box
        Rows 0 ... N-1: a(k+1) ... a(k+N) (Eq. 17); rows N ... 2N-1: U (Eq. 19); rows
        2N ... 3N-1: j(k+1) ... j(k+N) (``rate_limit``).
    n_failures : int
        Failed axis solves since the last :meth:`reset`.
    n_solves : int
        Calls of :meth:`solve` since the last :meth:`reset`.
    """

    def __init__(self, vehicle, settings=MPCSettings()):
        if not isinstance(settings, MPCSettings):
            raise TypeError(f"settings: expected MPCSettings, got {type(settings).__name__}")
        self.vehicle = vehicle
        self.settings = settings
        N = settings.N
        self.A, self.B = discretize(settings.Ts)
        self.P, self.M = prediction_matrices(self.A, self.B, N)
        self.S, self.H = increment_matrices(N)
        self._Pp, self._Mp = self.P[0::4], self.M[0::4]  # Eq. (13): E selects positions
        self._Pa = np.ascontiguousarray(self.P[2::4])     # accelerations a(k+1) ... a(k+N)
        self._Ma = np.ascontiguousarray(self.M[2::4])
        self._Pj = np.ascontiguousarray(self.P[3::4])     # jerks j(k+1) ... j(k+N)
        self._Mj = np.ascontiguousarray(self.M[3::4])
        self._has_jerk = settings.rate_limit > 0.0
        g1 = np.full(N, settings.g1)
        g1[-1] = settings.g1_terminal                     # Table 2
        g2 = np.full(N, settings.g2)
        g2[0] = settings.g2_first                         # Table 2
        self._g1, self._g2 = g1, g2
        G1Pp = g1[:, None] * self._Pp
        self.hessian = 2.0 * (self._Pp.T @ G1Pp + self.S.T @ (g2[:, None] * self.S))  # Eq. (21)
        self.hessian = 0.5 * (self.hessian + self.hessian.T)
        # q = -2 Pp' G1 (Gamma - Mp x) + 2 S' G2 H u(k-1), Eq. (21)
        self._q_ref = -2.0 * G1Pp.T                        # (N, N), times Gamma
        self._q_x = 2.0 * G1Pp.T @ self._Mp                # (N, 4), times x(k)
        self._q_u = 2.0 * self.S.T @ (g2 * self.H)         # (N,), times u(k-1)
        self._q_ref, self._q_x = np.ascontiguousarray(self._q_ref), np.ascontiguousarray(self._q_x)
        rows = [self._Pa, np.eye(N)] + ([self._Pj] if self._has_jerk else [])
        self.constraint_matrix = np.vstack(rows)
        # The unconstrained minimiser U* = -H^-1 q is linear in (Gamma, x, u(k-1)): three gains.
        chol = scipy.linalg.cho_factor(self.hessian)
        self._K_ref = -scipy.linalg.cho_solve(chol, self._q_ref)   # (N, N), times Gamma
        self._K_x = -scipy.linalg.cho_solve(chol, self._q_x)       # (N, 4), times x(k)
        self._K_u = -scipy.linalg.cho_solve(chol, self._q_u)       # (N,), times u(k-1)
        self._K_ref, self._K_x = np.ascontiguousarray(self._K_ref), np.ascontiguousarray(self._K_x)
        lo, hi = accel_box(vehicle, settings)
        if hi[2] <= lo[2]:
            raise ValueError("box_shares: sz * thrust_fraction * thrust_max is below thrust_min")
        self._accel_lo, self._accel_hi = np.tile(lo, (N, 1)), np.tile(hi, (N, 1))  # per stage
        self._no_jerk = np.full((N, 3), np.inf)
        # largest roll/pitch angular acceleration the rotors can give (each torque row of the
        # mixer at its extreme speeds), rad/s^2: the thrust-aligned snap box's rotation limit
        D = vehicle.mixer[:2]
        tau = np.sum(np.maximum(D * vehicle.omega_max ** 2, D * vehicle.omega_min ** 2), axis=1)
        self._alpha_max = float(np.min(tau / np.diag(vehicle.inertia)[:2]))
        for arr in (self._accel_lo, self._accel_hi):
            arr.setflags(write=False)
        self._solvers = []
        for _ in AXES:
            backend = SOLVERS[settings.solver](settings)
            backend.setup(self.hessian, self.constraint_matrix)
            self._solvers.append(backend)
        self.reset()

    def reset(self):
        """Forget the previous plan, the previous snap u(k-1), the warm starts and the counters."""
        self._prev_snaps = None
        self._prev_states = None
        self._no_states = np.zeros((self.settings.N + 1, 3, 4))
        self._u_prev = np.zeros(3)
        self.n_failures = 0
        self.n_solves = 0
        for backend in self._solvers:
            backend.reset()

    def predicted_thrust_accel(self, ref_positions, use_ref=True):
        """|c| per stage and axis (N, 3) expected at a(k+1) ... a(k+N): the larger of the
        reference's (second differences of ``ref_positions``, the end rows repeated) and
        the previous plan's, one step on; c = a + g z_w. Without ``use_ref`` the previous
        plan's alone (the reference's at the first solve)."""
        ref = np.ascontiguousarray(ref_positions, dtype=float)
        out = np.empty_like(ref)
        have = self._prev_states is not None
        predicted_thrust_accel(ref, self._prev_states if have else self._no_states, have, self.settings.Ts, G, out,
                               use_ref)
        return out

    def stage_bounds(self, ref_positions, S):
        """Acceleration bounds (N, 3) each and snap half-widths (N, 3) for the next solve,
        from the settings ``box`` and ``snap_box`` and the Eq. (19) bound ``S``."""
        st = self.settings
        if st.box == "fixed" and st.snap_box == "isotropic":
            return self._accel_lo, self._accel_hi, np.full((st.N, 3), S)
        c = self.predicted_thrust_accel(ref_positions)
        lo, hi = ((self._accel_lo, self._accel_hi) if st.box == "fixed"
                  else adaptive_accel_box(self.vehicle, st, c))
        if st.snap_box == "isotropic":
            return lo, hi, np.full((st.N, 3), S)
        limits = np.empty_like(c)
        thrust_aligned_limits(c, S, st.rotation_share * self._alpha_max, limits)
        return lo, hi, limits

    def jerk_bounds(self, ref_positions):
        """Jerk half-widths (N, 3), m/s^3, of the jerk box (``rate_limit``): per stage and axis
        ``rate_limit |c|`` with c the previous plan's thrust acceleration one step on (the
        reference's at the first solve), at least ``thrust_min / m``."""
        c = self.predicted_thrust_accel(ref_positions, use_ref=False)
        n = np.maximum(np.sqrt(np.sum(c * c, axis=1)), self.vehicle.thrust_min / self.vehicle.mass)
        return np.repeat((self.settings.rate_limit * n)[:, None], 3, axis=1)

    def qp_vectors(self, p, v, a, j, ref_positions, snap_half_width, accel_lo=None, accel_hi=None,
                   jerk_half_width=None):
        """q (3, N), l (3, 2N), u (3, 2N) of the three axis QPs at the current state.

        Parameters as in :meth:`solve`; ``snap_half_width`` is S, m/s^4, a number or per
        stage and axis (N, 3); ``accel_lo`` and ``accel_hi`` (N, 3) the per-stage
        acceleration bounds (default: the fixed box).
        """
        accel_lo = self._accel_lo if accel_lo is None else accel_lo
        accel_hi = self._accel_hi if accel_hi is None else accel_hi
        N = self.settings.N
        x = np.stack([p, v, a, j], axis=1)                               # (3, 4)
        gamma = np.asarray(ref_positions, dtype=float).T                 # (3, N)
        q = gamma @ self._q_ref.T + x @ self._q_x.T + self._u_prev[:, None] * self._q_u
        a_free = x @ self._Ma.T                                          # (3, N)
        n_rows = 2 * N if jerk_half_width is None else 3 * N
        l = np.empty((3, n_rows))
        u = np.empty((3, n_rows))
        l[:, :N] = accel_lo.T - a_free                                  # Eq. (17)
        u[:, :N] = accel_hi.T - a_free
        S = np.broadcast_to(np.asarray(snap_half_width, dtype=float), (N, 3)).T
        l[:, N:2 * N] = -S                                              # Eq. (19)
        u[:, N:2 * N] = S
        if jerk_half_width is None:
            return q, l, u
        j_free = x @ self._Mj.T                                          # (3, N)
        J = np.asarray(jerk_half_width, dtype=float).T
        l[:, 2 * N:] = -J - j_free                                      # the jerk box
        u[:, 2 * N:] = J - j_free
        return q, l, u

    def solve(self, t, p, v, a, j, ref_positions, motor_rpm, motor_rate, accel_offset=None):
        """Plan the next N snaps per axis from the current state.

        Parameters
        ----------
        t : float
            Current time, s.
        p, v, a, j : array_like, shape (3,)
            Position (m), velocity (m/s), acceleration (m/s^2) and jerk (m/s^3) in the
            world frame; the jerk is the caller's (the previous plan's at ``t``).
        ref_positions : array_like, shape (N, 3)
            Reference positions at t + Ts, ..., t + N Ts, m (Gamma of Eq. 11).
        motor_rpm, motor_rate : array_like, shape (4,)
            Motor speeds (RPM) and their rates (RPM/s) for the snap box (Eq. 19).
        accel_offset : array_like, shape (3,), optional
            A known external acceleration f / m (m/s^2, world frame) that the thrust does not
            have to produce: the planned kinematic acceleration is a = c - g z_w + offset,
            so the acceleration bounds, which bound the thrust acceleration c, shift by it
            (``proposed-dob``; docs/design.md "Disturbance observer").

        Returns
        -------
        Plan
        """
        t_start = time.perf_counter()
        N = self.settings.N
        x, ref, rpm, rate = _inputs(p, v, a, j, ref_positions, motor_rpm, motor_rate, N)
        S_half, _, _ = snap_bound(self.vehicle, rpm, rate)
        lo, hi, S_stage = self.stage_bounds(ref, S_half)
        J_stage = self.jerk_bounds(ref) if self._has_jerk else self._no_jerk
        if accel_offset is not None:
            off = np.asarray(accel_offset, dtype=float)
            lo, hi = lo + off, hi + off
        snaps = np.empty((N, 3))
        todo = range(3)
        axis_status, iterations = ["solved"] * 3, [0] * 3
        if self.settings.shortcut:
            # Without an active constraint the unconstrained minimiser is the exact solution.
            free = np.empty(3, dtype=np.bool_)
            unconstrained(self._K_ref, self._K_x, self._K_u, self._Pa, self._Ma, lo, hi, S_stage, ref, x,
                          self._u_prev, snaps, free, self._Pj, self._Mj, J_stage, self._has_jerk)
            todo = [i for i in range(3) if not free[i]]
        failed = []
        if todo:  # the vectors of the axes the shortcut did not settle (compiled qp_vectors)
            n_rows = self.constraint_matrix.shape[0]
            q, l, u = np.empty((3, N)), np.empty((3, n_rows)), np.empty((3, n_rows))
            for i in todo:
                qp_axis(i, x, ref, self._u_prev, self._q_ref, self._q_x, self._q_u, self._Ma, lo, hi,
                        S_stage, q[i], l[i], u[i], self._Mj, J_stage)
            valid = (np.isfinite(q).all(axis=1) & ~np.isnan(l).any(axis=1) & ~np.isnan(u).any(axis=1)
                     & ~(l > u).any(axis=1))
        for i in todo:
            backend = self._solvers[i]
            if self.settings.warm_start and self._prev_snaps is not None and backend.uses_primal_guess:
                backend.warm_start(_shifted(self._prev_snaps[:, i]))
            bad = "" if valid[i] else _invalid_qp_data(q[i], l[i], u[i])
            if bad:  # OSQP would reject the update and quietly re-solve the previous QP
                U, ok, text, iters = None, False, bad, 0
            else:
                try:
                    U, ok, text, iters = backend.solve(q[i], l[i], u[i])
                except (ValueError, RuntimeError, ArithmeticError) as e:  # a solver error is a failure
                    U, ok, text, iters = None, False, f"solver error: {e}", 0
            if ok and not np.all(np.isfinite(U)):
                ok, text = False, f"{text} but not finite"
            axis_status[i] = text
            iterations[i] = iters
            if ok:
                snaps[:, i] = U
                continue
            if not bad and np.isfinite(l[i, :N]).any():
                # The hard acceleration box with a bounded snap can be infeasible from the
                # measured (a, j): drop it on the first m stages, m growing until the QP is
                # feasible; with m = N the snap box alone always is (U = 0 is in it).
                for m in _relaxed_stages(N):
                    l_r, u_r = l[i].copy(), u[i].copy()
                    l_r[:m], u_r[:m] = -np.inf, np.inf
                    if self._has_jerk:   # the jerk box goes with it (the measured jerk may be outside)
                        l_r[2 * N:2 * N + m], u_r[2 * N:2 * N + m] = -np.inf, np.inf
                    backend.reset()
                    try:
                        U, ok, text2, _ = backend.solve(q[i], l_r, u_r)
                    except (ValueError, RuntimeError, ArithmeticError):
                        ok = False
                    if ok and np.all(np.isfinite(U)):
                        break
                if ok and np.all(np.isfinite(U)):
                    snaps[:, i] = U
                    what = "acceleration box relaxed" if m == N else f"acceleration box relaxed on {m} stages"
                    failed.append(f"{AXES[i]}: {text} -> {what}")
                    continue
            if self._prev_snaps is not None:
                snaps[:, i] = _shifted(self._prev_snaps[:, i])
                failed.append(f"{AXES[i]}: {text} -> shifted previous plan")
            else:
                snaps[:, i] = 0.0
                failed.append(f"{AXES[i]}: {text} -> zero snap")
            backend.reset()  # a failed iterate is a poor warm start

        self.n_solves += 1
        self.n_failures += len(failed)
        self._prev_snaps = snaps.copy()
        self._u_prev = snaps[0].copy()
        plan = Plan._owned(float(t), self.settings.Ts, x, snaps, "; ".join(failed) if failed else "solved",
                           len(failed), tuple(axis_status), tuple(iterations),
                           time.perf_counter() - t_start, lo, hi, S_half, S_stage,
                           J_stage if self._has_jerk else None)
        self._prev_states = plan._states   # its c one step on bounds the next solve's stages
        return plan


def _relaxed_stages(N):
    """How many leading stages lose the acceleration box on successive retries."""
    return sorted({min(N, m) for m in (2, 5, 10, N // 2)} | {N})


def _inputs(p, v, a, j, ref_positions, motor_rpm, motor_rate, N):
    """The inputs of :meth:`LinearMPC.solve` as float arrays, x(k) as (3, 4), checked;
    the per-argument checks run only to name the argument that is wrong."""
    try:
        x = np.empty((3, 4))
        x[:, 0], x[:, 1], x[:, 2], x[:, 3] = p, v, a, j
        ref = np.ascontiguousarray(ref_positions, dtype=float)
        rpm = np.asarray(motor_rpm, dtype=float)
        rate = np.asarray(motor_rate, dtype=float)
        good = (ref.shape == (N, 3) and rpm.shape == (4,) and rate.shape == (4,)
                and all_finite(x, ref, rpm, rate))
    except (TypeError, ValueError):
        good = False
    if not good:
        for name, val, shape in (("p", p, (3,)), ("v", v, (3,)), ("a", a, (3,)), ("j", j, (3,)),
                                 ("ref_positions", ref_positions, (N, 3)),
                                 ("motor_rpm", motor_rpm, (4,)), ("motor_rate", motor_rate, (4,))):
            _vec(name, val, shape)
    return x, ref, rpm, rate


def _vec(name, val, shape):
    arr = np.asarray(val, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteInput(f"MPC input {name}: must be finite")
    return arr


class NonFiniteInput(FloatingPointError, ValueError):
    """A NaN or inf reached the MPC (a faulty measurement, say): a ValueError for a caller
    of :meth:`LinearMPC.solve`, a FloatingPointError that ends a simulated flight with a
    status naming the input."""


def _invalid_qp_data(q, l, u):
    """A reason why (q, l, u) is not a valid QP, or "" if it is."""
    if not np.all(np.isfinite(q)):
        return "invalid QP data: non-finite cost"
    if np.any(np.isnan(l)) or np.any(np.isnan(u)):
        return "invalid QP data: NaN bound"
    if np.any(l > u):
        return "invalid QP data: lower bound above upper bound"
    return ""


def _shifted(u):
    """The snaps u[1:] with the last one repeated: the previous plan one step on."""
    return np.concatenate([u[1:], u[-1:]])


# ---------------------------------------------------------------------------
# Plan-only floor
# ---------------------------------------------------------------------------
class PlanOnlyResult(NamedTuple):
    """A plan-only run; unpacks as ``ts, positions, status_counts``.

    Attributes
    ----------
    ts : ndarray, shape (n,)
        Log times, s.
    positions : ndarray, shape (n, 3)
        Positions of the model at ``ts``, m.
    status_counts : dict
        How many plans ended with each :attr:`Plan.status`.
    """

    ts: np.ndarray
    positions: np.ndarray
    status_counts: dict


def simulate_plan_only(mpc, reference, t_final, p0=None, dt_log=0.005):
    """The plan-only floor: the vehicle follows the MPC's own model exactly.

    Every ``Ts`` the MPC replans from the model state and the first snap is applied,
    ``x(k+1) = A x(k) + B u(k)`` (Eq. 9); the positions at ``dt_log`` in between come
    from the plan's exact polynomial. The motor inputs of the snap box are the equal
    speeds producing the planned thrust ``m |a + g z_w|`` and their rates from
    ``d|c|/dt = (c . j) / |c|`` (:func:`motor_inputs_for_thrust`).

    Parameters
    ----------
    mpc : LinearMPC
        Reset before the run.
    reference : object
        ``reference.positions(ts)`` gives the reference positions (n, 3), m, at times ts (s).
    t_final : float
        Duration, s.
    p0 : array_like, shape (3,), optional
        Start position, m, at rest; default the reference position at t = 0.
    dt_log : float
        Log interval, s; ``Ts`` should be a whole multiple of it.

    Returns
    -------
    PlanOnlyResult
    """
    Ts, N = mpc.settings.Ts, mpc.settings.N
    n_log = int(round(Ts / dt_log))
    if n_log < 1 or not math.isclose(n_log * dt_log, Ts, rel_tol=1e-9):
        raise ValueError(f"dt_log: Ts ({Ts}) must be a whole multiple of dt_log ({dt_log})")
    if p0 is None:
        p0 = np.asarray(reference.positions(np.array([0.0])), dtype=float)[0]
    x = np.zeros((3, 4))
    x[:, 0] = np.asarray(p0, dtype=float)
    mpc.reset()
    n_steps = int(math.floor(t_final / Ts + 1e-9))
    ts = np.arange(n_steps * n_log + 1) * dt_log
    positions = np.empty((ts.size, 3))
    counts = {}
    offsets = np.arange(1, N + 1) * Ts
    for k in range(n_steps):
        t = k * Ts
        rpm, rate = motor_inputs_for_thrust(mpc.vehicle, x[:, 2], x[:, 3])
        plan = mpc.solve(t, x[:, 0], x[:, 1], x[:, 2], x[:, 3],
                         reference.positions(t + offsets), rpm, rate)
        counts[plan.status] = counts.get(plan.status, 0) + 1
        positions[k * n_log:(k + 1) * n_log] = plan.evaluate(ts[k * n_log:(k + 1) * n_log])[0]
        x = x @ mpc.A.T + plan.first_snap[:, None] * mpc.B[:, 0]  # Eq. (9)
    positions[-1] = x[:, 0]
    return PlanOnlyResult(ts, positions, counts)
