"""Settings of the linear MPC of Sec. 3.1: horizon, Table 2 weights, constraints, QP backend.

:class:`MPCSettings` is a frozen dataclass validated on creation; its defaults are Table 2's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .backends import SOLVERS

__all__ = ["MPCSettings"]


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
        (:func:`adaptive_accel_box`), still with every corner producible; "ball": the thrust
        magnitude itself, |c| <= thrust_fraction * thrust_max / m, linearised per stage about
        the predicted thrust direction (:mod:`.ball`; the axes' QPs are coupled where it binds).
    snap_box : str
        "isotropic": every axis's snap within +-S of Eq. (19); "thrust-aligned": per stage
        and axis ``S |d_i| + S_rot sqrt(1 - d_i^2)`` with ``d`` the predicted thrust
        direction -- Eq. (19) bounds the snap along the thrust, the rest is the thrust
        turning, bounded by ``S_rot = |c| rotation_share * alpha_max`` (docs/design/mpc.md "MPC constraints"). "staged": "thrust-aligned" with Eq. (19)'s S evaluated per stage at the
        motor speeds and rates of the predicted thrust (:func:`staged_snap_bounds`) instead of
        the current ones for the whole horizon.
    rotation_share : float
        Share of the largest roll/pitch angular acceleration the rotors can give that the
        plan may ask of the thrust direction (thrust-aligned snap box).
    rate_limit : float
        Largest rate (1/s) at which the plan may change its thrust acceleration c relative to
        its size: a per-stage jerk box ``|j_i| <= rate_limit |c|`` with c predicted from the
        previous plan, which bounds both the thrust direction's turning rate (rad/s) and the
        thrust's relative rate; 0 (default) for none. It keeps plans from swinging a small
        thrust through large angles near free fall (docs/design/mpc.md "MPC constraints").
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
    cost : str
        "increment" (default): Eq. (15) as printed, G1 on the position error and G2 on the
        snap increments ``u(k+i) - u(k+i-1)``. "reference": the reference feed-forward cost
        (docs/design/robust.md "Reference feed-forward cost, against Eq. (15); the plan-only floors"): with the reference's own states
        ``r = [p, v, a, j]`` at the stage times and its mean snap per interval ``u_ref``
        (exact, from the reference's jerk), the cost is the deviation of the whole predicted
        state from ``r`` (weights ``g1, w_vel, w_acc, w_jerk``; the last stage's per
        ``terminal``), ``w_snap (u - u_ref)^2`` and G2 on the increments' deviation from the
        reference's, ``(u(k+i) - u_ref(k+i)) - (u(k+i-1) - u_ref(k+i-1))``. A feasible
        reference is then tracked with no floor: G2 only damps corrections. Off by default.
    w_vel, w_acc, w_jerk : float
        Stage weights on the velocity (s^2/m^2), acceleration (s^4/m^2) and jerk (s^6/m^2)
        deviation from the reference ("reference" cost only).
    w_snap : float
        Weight on the snap's deviation from the reference's mean snap, s^8/m^2 ("reference"
        cost only).
    terminal : str
        Weight of the last stage ("reference" cost only): "g1" (``g1_terminal`` on the
        position, the stage weights on the rest) or "lqr" (the stage weights plus the
        infinite-horizon cost-to-go of the stage cost, the discrete Riccati solution, so the
        unconstrained plan is the LQR tracker of the reference; needs ``w_snap > 0``).
    thrust_rate_share : float
        With ``box="ball"``: the share of the motors' largest thrust rate the plan may use
        along its thrust (:func:`.ball.thrust_rate_rows`); 0 (default): no such bound.
    max_tilt : float
        With ``box="ball"`` in upright flight: the largest tilt of the planned thrust, degrees,
        along its predicted heading (:func:`.ball.tilt_rows`); 90 (default): none.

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
    cost: str = "increment"
    w_vel: float = 0.0
    w_acc: float = 0.0
    w_jerk: float = 0.0
    w_snap: float = 0.0
    terminal: str = "g1"
    thrust_rate_share: float = 0.0
    max_tilt: float = 90.0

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
        for name in ("w_vel", "w_acc", "w_jerk", "w_snap", "thrust_rate_share"):
            number(name, positive=False)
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
        if self.snap_box not in ("isotropic", "thrust-aligned", "staged"):
            raise ValueError(f"snap_box: expected 'isotropic', 'thrust-aligned' or 'staged', got {self.snap_box!r}")
        if self.box not in ("fixed", "adaptive", "ball"):
            raise ValueError(f"box: expected 'fixed', 'adaptive' or 'ball', got {self.box!r}")
        if self.cost not in ("increment", "reference"):
            raise ValueError(f"cost: expected 'increment' or 'reference', got {self.cost!r}")
        if self.terminal not in ("g1", "lqr"):
            raise ValueError(f"terminal: expected 'g1' or 'lqr', got {self.terminal!r}")
        number("max_tilt")
        if self.max_tilt > 90.0:
            raise ValueError(f"max_tilt: must be <= 90 degrees, got {self.max_tilt}")
        if self.thrust_rate_share > 1.0:
            raise ValueError(f"thrust_rate_share: must be <= 1, got {self.thrust_rate_share}")
        if self.cost == "reference" and self.terminal == "lqr" and self.w_snap <= 0.0:
            raise ValueError("terminal: 'lqr' needs w_snap > 0 (the Riccati cost-to-go needs a snap weight)")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver: unknown solver {self.solver!r} (known: {', '.join(SOLVERS)})")
