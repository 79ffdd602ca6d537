"""The linear MPC of the position loop: Sec. 3.1 (Eqs. 8-21) and Table 2.

Each world axis (x, y, z) has its own quadruple integrator (:mod:`.model`). The three axes
share one model, one cost and the same constraint matrix, so :class:`LinearMPC` builds one
condensed QP (Eqs. 12-15 and 21) once and keeps a persistent solver per axis
(:mod:`.backends`); every :meth:`LinearMPC.solve` changes only the vectors ``q``, ``l`` and
``u``. The constraints are those of :mod:`.constraints`; a failed axis solve is handled by
:mod:`.fallback`.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.linalg

from quadmpc.vehicle import G

from ._kernel import (all_finite, predicted_thrust_accel, qp_axis, staged_limits, thrust_aligned_limits,
                      tracking_vector_nb, unconstrained)
from .backends import SOLVERS
from .compiled_solve import (SNAP_BOXES, MPCConstants, compiled_solve_unsupported, mpc_solve_state,
                             reset_mpc_nb)
from .daqp_c import daqp_functions, daqp_models
from .ball import ball_constants, ball_work, thrust_ball_nb
from .constraints import accel_box, adaptive_accel_box, snap_bound
from .fallback import invalid_qp_data, recover_axis, relaxed_stages, shifted
from .model import AXES, discretize, increment_matrices, prediction_matrices
from .plan import Plan
from .settings import MPCSettings

__all__ = ["LinearMPC", "NonFiniteInput"]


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
        self._B_flat = np.ascontiguousarray(self.B[:, 0])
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
        self._tracking = settings.cost == "reference"
        if self._tracking:
            self._reference_cost(settings, g2)
        else:
            G1Pp = g1[:, None] * self._Pp
            self.hessian = 2.0 * (self._Pp.T @ G1Pp + self.S.T @ (g2[:, None] * self.S))  # Eq. (21)
            # q = -2 Pp' G1 (Gamma - Mp x) + 2 S' G2 H u(k-1), Eq. (21)
            self._q_ref = -2.0 * G1Pp.T                        # (N, N), times Gamma
            self._q_x = 2.0 * G1Pp.T @ self._Mp                # (N, 4), times x(k)
            self._q_u = 2.0 * self.S.T @ (g2 * self.H)         # (N,), times u(k-1)
        self.hessian = 0.5 * (self.hessian + self.hessian.T)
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
        top = hi[2] + G if settings.box == "fixed" else settings.thrust_fraction * vehicle.thrust_max / vehicle.mass
        if top < G:   # the box's highest thrust acceleration cannot carry the weight
            what = "thrust_fraction" if settings.box != "fixed" else "thrust_fraction and box_shares[2]"
            raise ValueError(f"{what}: {settings.thrust_fraction:g} of {vehicle.name}'s thrust"
                             f"{'' if settings.box != 'fixed' else f' times {settings.box_shares[2]:.3g}'} gives an "
                             f"acceleration box whose top is {top:.3g} m/s^2, below g: the MPC could not hold the "
                             f"vehicle up")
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
        self._ball_k = ball_constants(settings, vehicle, self.hessian, self.constraint_matrix, settings.Ts, G)
        self._ball_w = ball_work(settings, self.constraint_matrix.shape[0]) if settings.box == "ball" else None
        self.reset()

    def _reference_cost(self, st, g2):
        """Hessian and linear-term maps of the reference feed-forward cost (``cost="reference"``).

        Per axis, with X = P U + M x(k) (Eq. 12) stacked stage by stage as [p, v, a, j], the
        reference's states R at the same stages and its mean snaps U_ref::

            J = (X - R)' W (X - R) + w_snap |U - U_ref|^2 + |S (U - U_ref) + H d|^2_G2

        with W block diagonal (stage weights diag(g1, w_vel, w_acc, w_jerk), the last block per
        ``terminal``) and d = u(k-1) - u_ref(k-1), the previous snap's deviation from the
        reference's. So H = 2 (P' W P + w_snap I + S' G2 S) and
        q = q_x x(k) + [q_R, q_Uref] [R; U_ref] + q_u d, the shape of Eq. (21)'s q with a longer
        reference vector (the same compiled shortcut and QP vectors serve both costs).
        """
        N = st.N
        stage = np.diag([st.g1, st.w_vel, st.w_acc, st.w_jerk])
        last = stage.copy()
        if st.terminal == "lqr":   # the infinite-horizon cost-to-go of the stage cost
            last = last + scipy.linalg.solve_discrete_are(self.A, self.B, stage, np.array([[st.w_snap]]))
        else:
            last[0, 0] = st.g1_terminal
        W = scipy.linalg.block_diag(*([stage] * (N - 1) + [last]))
        self._terminal_weight = last
        G2S = g2[:, None] * self.S
        WP = W @ self.P
        self.hessian = 2.0 * (self.P.T @ WP + st.w_snap * np.eye(N) + self.S.T @ G2S)
        q_R = -2.0 * WP.T                                              # (N, 4N), times R
        q_U = -2.0 * (st.w_snap * np.eye(N) + self.S.T @ G2S)           # (N, N), times U_ref
        self._q_ref = np.hstack([q_R, q_U])                            # (N, 5N), times [R; U_ref]
        self._q_x = 2.0 * WP.T @ self.M                                # (N, 4), times x(k)
        self._q_u = 2.0 * self.S.T @ (g2 * self.H)                     # (N,), times d

    def tracking_vector(self, ref_derivatives):
        """The reference vector of the feed-forward cost, (5N, 3), and the reference's mean
        snaps (N, 3), from ``ref_derivatives`` (5, N+1, 3): position ... snap at t + k Ts,
        k = 0 ... N (``reference.sample_many``; the snap row is not used). Rows 4i ... 4i+3
        are [p, v, a, j] at t + (i+1) Ts (Eq. 12's stacking); rows 4N + i the mean snap over
        [t + i Ts, t + (i+1) Ts], exactly (j(t + (i+1) Ts) - j(t + i Ts)) / Ts."""
        N, Ts = self.settings.N, self.settings.Ts
        D = np.asarray(ref_derivatives, dtype=float)
        if D.shape != (5, N + 1, 3):
            raise ValueError(f"ref_derivatives: expected shape (5, {N + 1}, 3), got {D.shape}")
        out = np.empty((5 * N, 3))
        if not tracking_vector_nb(D, Ts, out):   # the stacking of this docstring, compiled
            raise NonFiniteInput("MPC input ref_derivatives: must be finite")
        return out, out[4 * N:]

    def reset(self, u_prev=None):
        """Forget the previous plan, the previous snap u(k-1), the warm starts and the counters.

        ``u_prev`` (3,), m/s^4: the snap applied before the next solve, the reference's own
        (the state then is on a reference it has followed so far, as a shaper that starts on
        it); default 0, a vehicle at rest."""
        self._prev_snaps = None
        self._prev_states = None
        self._no_states = np.zeros((self.settings.N + 1, 3, 4))
        self._u_prev = np.zeros(3) if u_prev is None else np.array(u_prev, dtype=float).reshape(3)
        self._u_ref_prev = None if u_prev is None else self._u_prev.copy()
        self.n_failures = 0
        self.n_solves = 0
        for backend in self._solvers:
            backend.reset()

    def compiled_solver(self):
        """This MPC as the constants and state of the compiled solve
        (:func:`~.compiled_solve.solve_mpc_nb`, the same solve step for step), reset; None with
        settings it does not cover (:func:`~.compiled_solve.compiled_solve_unsupported`)."""
        st = self.settings
        if compiled_solve_unsupported(st):
            return None
        v, N = self.vehicle, st.N
        fns = daqp_functions()
        k = MPCConstants(self._K_ref, self._K_x, np.ascontiguousarray(self._K_u), self._Pa, self._Ma, self._Pj,
                         self._Mj, self._q_ref, self._q_x, np.ascontiguousarray(self._q_u),
                         np.ascontiguousarray(self._accel_lo), np.ascontiguousarray(self._accel_hi),
                         np.full((N, 3), np.inf), np.ascontiguousarray(self.A), self._B_flat, float(st.Ts), float(G),
                         float(v.k_f), float(v.mass), float(v.k_m), float(v.omega_min), float(v.omega_max),
                         float(st.rotation_share * self._alpha_max), SNAP_BOXES[st.snap_box], bool(st.shortcut),
                         np.array(relaxed_stages(N), dtype=np.int64), fns, bool(self._tracking), st.box == "ball",
                         self._ball_k)
        s = mpc_solve_state(daqp_models(self.hessian, self.constraint_matrix, st.max_iter), N,
                            self._q_ref.shape[1], ball_work(st, self.constraint_matrix.shape[0]))
        if reset_mpc_nb(k, s) < 0:
            raise RuntimeError("DAQP setup failed for the compiled solve")
        return k, s

    def adopt_compiled(self, s, t0, status):
        """Take over the memory of the compiled solve's state ``s`` after plans made by it: the
        previous snaps and states, u(k-1) and the counters (the DAQP working sets stay each
        path's own); returns the last plan, made at ``t0`` (s), as a :class:`Plan` with
        ``status``, or None if there is none."""
        self.n_failures, self.n_solves = int(s.counts[0]), int(s.counts[1])
        self._u_ref_prev = s.u_ref_prev.copy() if s.has_u_ref[0] else None
        if not s.have_prev[0]:
            self._prev_snaps = self._prev_states = None
            self._u_prev = s.u_prev.copy()
            return None
        snaps = s.prev_snaps.copy()
        self._prev_snaps, self._u_prev = snaps.copy(), s.u_prev.copy()
        N = self.settings.N
        plan = Plan._owned(float(t0), self.settings.Ts, np.ascontiguousarray(s.states[0]), snaps, status=status,
                           n_failed_axes=int(s.counts[2]), axis_status=("",) * 3, iterations=(0,) * 3,
                           solve_time=float(s.solve_time[0]), accel_lo=self._accel_lo.copy(),
                           accel_hi=self._accel_hi.copy(), snap_bound=float("nan"),
                           snap_limits=np.full((N, 3), np.nan))
        self._prev_states = plan._states
        return plan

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
        lo, hi = ((self._accel_lo, self._accel_hi) if st.box in ("fixed", "ball")
                  else adaptive_accel_box(self.vehicle, st, c))
        if st.snap_box == "isotropic":
            return lo, hi, np.full((st.N, 3), S)
        limits = np.empty_like(c)
        if st.snap_box == "staged":   # Eq. (19) at each stage's predicted thrust
            v, have = self.vehicle, self._prev_states is not None
            staged_limits(c, self._prev_states if have else self._no_states, have, G, v.k_f, v.mass, v.k_m,
                          v.omega_min, v.omega_max, st.rotation_share * self._alpha_max, limits)
        else:
            thrust_aligned_limits(c, S, st.rotation_share * self._alpha_max, limits)
        return lo, hi, limits

    def jerk_bounds(self, ref_positions):
        """Jerk half-widths (N, 3), m/s^3, of the jerk box (``rate_limit``): per stage and axis
        ``rate_limit |c|`` with c the previous plan's thrust acceleration one step on (the
        reference's at the first solve), at least ``thrust_min / m``."""
        c = self.predicted_thrust_accel(ref_positions, use_ref=False)
        n = np.maximum(np.sqrt(np.sum(c * c, axis=1)), self.vehicle.thrust_min / self.vehicle.mass)
        return np.repeat((self.settings.rate_limit * n)[:, None], 3, axis=1)

    def _cost_inputs(self, ref_positions, ref_derivatives):
        """The reference vector and u(k-1) term of q (Eq. 21's Gamma and u(k-1), or the
        feed-forward cost's [R; U_ref] and d), and the reference's first mean snap (None)."""
        if not self._tracking:
            return ref_positions, self._u_prev, None
        if ref_derivatives is None:
            raise ValueError("ref_derivatives: the 'reference' cost needs the reference's derivatives over the horizon")
        vec, u_ref = self.tracking_vector(ref_derivatives)
        # the first solve: u(k-1) = 0 (the reset state, a vehicle at rest) against the reference's
        # first mean snap, so the first increment is u(k) itself
        u_ref_prev = u_ref[0] if self._u_ref_prev is None else self._u_ref_prev
        return vec, self._u_prev - u_ref_prev, u_ref[0].copy()

    def qp_vectors(self, p, v, a, j, ref_positions, snap_half_width, accel_lo=None, accel_hi=None, *,
                   jerk_half_width=None, ref_derivatives=None):
        """q (3, N), l (3, 2N), u (3, 2N) of the three axis QPs at the current state.

        Parameters as in :meth:`solve`; ``snap_half_width`` is S, m/s^4, a number or per
        stage and axis (N, 3); ``accel_lo`` and ``accel_hi`` (N, 3) the per-stage
        acceleration bounds (default: the fixed box).
        """
        accel_lo = self._accel_lo if accel_lo is None else accel_lo
        accel_hi = self._accel_hi if accel_hi is None else accel_hi
        N = self.settings.N
        x = np.stack([p, v, a, j], axis=1)                               # (3, 4)
        cost_ref, u_prev, _ = self._cost_inputs(ref_positions, ref_derivatives)
        gamma = np.asarray(cost_ref, dtype=float).T                      # (3, N) or (3, 5N)
        q = gamma @ self._q_ref.T + x @ self._q_x.T + u_prev[:, None] * self._q_u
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

    def solve(self, t, p, v, a, j, ref_positions, motor_rpm, motor_rate, *, accel_offset=None,
              ref_derivatives=None, thrust_scale=None):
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
            (``proposed-dob``; docs/design/disturbance-observer.md "Disturbance observer").
        ref_derivatives : array_like, shape (5, N+1, 3), optional
            The reference's position ... snap at t, t + Ts, ..., t + N Ts (world frame;
            ``reference.sample_many``): needed by the feed-forward cost (``cost="reference"``),
            ignored otherwise.
        thrust_scale : float, optional
            The thrust is this times the vehicle model's (a mass or thrust-coefficient error as
            estimated by ``robust``): the bounds on the thrust acceleration (the box, the ball,
            the thrust rate, Eq. 19) scale by it. Default 1.

        Returns
        -------
        Plan
        """
        t_start = time.perf_counter()
        N = self.settings.N
        x, ref, rpm, rate = _inputs(p, v, a, j, ref_positions, motor_rpm, motor_rate, N)
        S_half, _, _ = snap_bound(self.vehicle, rpm, rate)
        lo, hi, S_stage = self.stage_bounds(ref, S_half)
        scale = 1.0 if thrust_scale is None else float(thrust_scale)
        if scale != 1.0:   # the bounds on c = a + g z_w scale with the thrust
            gz = np.array([0.0, 0.0, G])
            lo, hi, S_stage = (lo + gz) * scale - gz, (hi + gz) * scale - gz, S_stage * scale
        J_stage = self.jerk_bounds(ref) if self._has_jerk else self._no_jerk
        off = np.zeros(3) if accel_offset is None else np.asarray(accel_offset, dtype=float)
        if accel_offset is not None:
            lo, hi = lo + off, hi + off
        cost_ref, u_prev, u_ref0 = self._cost_inputs(ref, ref_derivatives)
        snaps = np.empty((N, 3))
        todo = range(3)
        axis_status, iterations = ["solved"] * 3, [0] * 3
        if self.settings.shortcut:
            # Without an active constraint the unconstrained minimiser is the exact solution.
            free = np.empty(3, dtype=np.bool_)
            unconstrained(self._K_ref, self._K_x, self._K_u, self._Pa, self._Ma, lo, hi, S_stage, cost_ref, x,
                          u_prev, snaps, free, self._Pj, self._Mj, J_stage, self._has_jerk)
            todo = [i for i in range(3) if not free[i]]
        failed = []
        if todo:  # the vectors of the axes the shortcut did not settle (compiled qp_vectors)
            n_rows = self.constraint_matrix.shape[0]
            q, l, u = np.empty((3, N)), np.empty((3, n_rows)), np.empty((3, n_rows))
            for i in todo:
                qp_axis(i, x, cost_ref, u_prev, self._q_ref, self._q_x, self._q_u, self._Ma, lo, hi,
                        S_stage, q[i], l[i], u[i], self._Mj, J_stage)
            valid = (np.isfinite(q).all(axis=1) & ~np.isnan(l).any(axis=1) & ~np.isnan(u).any(axis=1)
                     & ~(l > u).any(axis=1))
        for i in todo:
            backend = self._solvers[i]
            if self.settings.warm_start and self._prev_snaps is not None and backend.uses_primal_guess:
                backend.warm_start(shifted(self._prev_snaps[:, i]))
            bad = "" if valid[i] else invalid_qp_data(q[i], l[i], u[i])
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
            U, status = recover_axis(backend, q[i], l[i], u[i], N, self._has_jerk, AXES[i], text,
                                     None if self._prev_snaps is None else self._prev_snaps[:, i],
                                     relax=not bad)
            snaps[:, i] = U
            failed.append(status)
        if self.settings.box == "ball" and not failed:
            status = self._thrust_ball(snaps, x, ref, off, cost_ref, u_prev, lo=lo, hi=hi, S_stage=S_stage,
                                       J_stage=J_stage, scale=scale)
            if status:
                failed.append(status)

        self.n_solves += 1
        self.n_failures += len(failed)
        self._prev_snaps = snaps.copy()
        self._u_prev = snaps[0].copy()
        if self._tracking:
            self._u_ref_prev = u_ref0
        plan = Plan._owned(float(t), self.settings.Ts, x, snaps, status="; ".join(failed) if failed else "solved",
                           n_failed_axes=len(failed), axis_status=tuple(axis_status), iterations=tuple(iterations),
                           solve_time=time.perf_counter() - t_start, accel_lo=lo, accel_hi=hi, snap_bound=S_half,
                           snap_limits=S_stage, jerk_limits=J_stage if self._has_jerk else None)
        self._prev_states = plan._states   # its c one step on bounds the next solve's stages
        return plan


    def _thrust_ball(self, snaps, x, ref, off, cost_ref, u_prev, *, lo, hi, S_stage, J_stage, scale=1.0):
        """``box="ball"``: if the per-axis plan ``snaps`` leaves a half-space of the thrust ball
        (or a thrust-rate or tilt row), replace it (in place) by the coupled QP's solution
        (:mod:`.ball`: :func:`~.ball.thrust_ball_nb`, the rows of :func:`~.ball.half_space_rows`,
        :func:`~.ball.thrust_rate_rows`, :func:`~.ball.tilt_rows` solved as :func:`~.ball.solve_coupled`,
        compiled, the same code as the compiled solve's). Returns "" or the status of a failed
        coupled solve (the per-axis plan is kept)."""
        have = self._prev_states is not None
        prev = self._prev_states if have else self._no_states
        ok, flag = thrust_ball_nb(self._ball_k, self._ball_w, daqp_functions(), snaps, x, ref,
                                  np.ascontiguousarray(off, dtype=float), np.ascontiguousarray(cost_ref, dtype=float),
                                  np.ascontiguousarray(u_prev, dtype=float), self._q_ref, self._q_x,
                                  np.ascontiguousarray(self._q_u), self._Pa, self._Ma, self._Pj, self._Mj,
                                  np.ascontiguousarray(lo), np.ascontiguousarray(hi), np.ascontiguousarray(S_stage),
                                  np.ascontiguousarray(J_stage), prev, have, self.A, self._B_flat, float(scale))
        return "" if ok else f"thrust ball: coupled QP exit flag {flag} -> per-axis plan"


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
