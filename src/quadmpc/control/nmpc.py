"""``nmpc`` and ``nmpc-offset``: the nonlinear MPC of the field's state of the art (a peer, not the paper's).

The NMPC of Sun et al. (T-RO 2022) and Torrente et al. (RA-L 2021), as the Agilicious stack flies
it, on quadmpc's vehicle model (docs/design/nmpc.md gives the reading of the papers and every
measurement):

* **Model**: the state ``x = [p, v, q, w, s]`` (17): position, velocity (world, m, m/s), the
  attitude quaternion [w, x, y, z] (body to world), the body rates (rad/s) and the rotor speeds
  ``s = omega / omega_max`` (scaled, -), because Table 1's motor lag k_m = 10 1/s is not small
  against the 50 ms shooting step; the input ``u`` (4) is the rotor speed command, scaled the
  same way. The dynamics are :mod:`quadmpc.plant`'s without disturbances (Eqs. 1-6 and 22)::

      p' = v,  v' = k_T T(s) R(q) e3 / m - g e3 + b,  q' = q (x) [0, w] / 2,
      w' = J^-1 (tau(s) - w x J w) + alpha_d,  s' = k_m (u - s)

  with ``[tau, T] = D (omega_max s)^2`` (Eq. 3) and the model parameters ``theta = (b, k_T,
  alpha_d)``: (0, 1, 0) for ``nmpc``; for ``nmpc-offset`` the disturbance estimate of ``robust``'s
  :class:`~quadmpc.control.estimation.StateEstimator` (b the external acceleration, k_T = 1 + eta
  the thrust scale, alpha_d the angular-acceleration disturbance).
* **Optimal control problem**: multiple shooting, N = 20 steps of h = 50 ms (1 s), one RK4 step
  per interval; the cost is the least-squares tracking cost of the papers,
  ``sum_k ||p - p_r||^2_Qp + ||v - v_r||^2_Qv + ||vec(q_r^* (x) q)||^2_Qq + ||w - w_r||^2_Qw
  + ||f(u) - f_r||^2_R`` with ``f`` the four rotor thrusts (N) of the commands, and the same state
  terms at the end; the reference states come from the reference's flat outputs (Sec. 3.3's
  flatness, its rotor speeds from Eq. 3 inverted) and the reference commands from those speeds
  through the motor model (the command that takes one node's speed to the next's). The rotor
  commands are boxed by the motor limits.
* **Solver**: Gauss-Newton SQP with the real-time iteration (Diehl et al. 2005): one QP per plan,
  linearised at the previous solution shifted by the plan period, solved by HPIPM through
  CasADi's ``conic`` interface on the OCP-structured QP. The QP's data (the GN Hessian, gradient,
  the shooting Jacobians and gaps) are one CasADi Function built once per controller (SX,
  expanded), evaluated per plan. ``converged=True`` solves the same NLP to convergence with IPOPT
  instead: the reference that shows what RTI gives away.

The fast step between plans holds the planned rotor command of the current shooting interval
and predicts the rotor speeds from the commands (no speed sensor), as the cascades' motor lead
does. A QP that does not succeed (or returns non-finite numbers) is counted
(:attr:`NMPCPlanner.n_failures`) and the previous plan, shifted, is flown instead.

CasADi is the ``nmpc`` extra (``pip install 'quadmpc[nmpc]'``), imported when a controller is built.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import numpy as np

from ..interfaces import Command, ControllerError, Measurement
from ..so3 import quat_to_rot, rot_to_quat
from ..vehicle import G
from .controllers import MotorLead
from .estimation import EstimatorSettings, StateEstimator
from .flatness import flat_core, flat_params
from .guard import GuardSettings, MeasurementGuard, guard_responses

__all__ = ["NMPCSettings", "NMPCPlanner", "NMPCController", "NX", "NU", "NTHETA", "require_casadi",
           "CASADI_MISSING"]

NX, NU, NTHETA = 17, 4, 7
"""State, input and model-parameter sizes (module docstring)."""
NR, NR_END = 16, 12
"""Residual sizes of a stage ([p, v, q_e, w, f]) and of the end ([p, v, q_e, w])."""
NREF = 17
"""Per node reference: p (3), v (3), q (4), w (3), rotor thrusts f (4)."""

FAST_MOTORS = 2.5
"""k_m h above which the rotor speeds are taken equal to their commands (RK4 on s' = -k_m s is
unstable beyond k_m h = 2.79; RotorPy's Hummingbird: 10). Table 1's motors (0.5) are states."""

QP_INF = 1e4
"""The bound HPIPM takes for an unbounded step of the QP (CasADi's default 1e8 stalled its
interior point at its iteration limit on the first QPs tried; with 1e4 it converged in 4
iterations; the steps are m, m/s, rad/s and scaled rotor speeds, far below it)."""

CASADI_MISSING = "the NMPC rows need CasADi, the nmpc extra: pip install 'quadmpc[nmpc]'"
"""The one line that stands for what needs CasADi where it is not installed (the report's rows)."""


def require_casadi():
    """CasADi, imported; a missing one raises :class:`~quadmpc.extras.MissingExtraError` naming the extra."""
    try:
        import casadi
    except ImportError:
        from ..extras import MissingExtraError
        raise MissingExtraError("the nmpc controllers", "casadi", "nmpc") from None
    return casadi


@dataclass(frozen=True)
class NMPCSettings:
    """What the NMPC is built from (defaults: the published problem, docs/design/nmpc.md).

    Attributes
    ----------
    N : int
        Shooting intervals (20).
    horizon : float
        Horizon length, s (1.0): the shooting step is horizon / N.
    rk4_steps : int
        RK4 steps per shooting interval (1).
    Q_p : tuple of 3 float
        Position weights, 1/m^2 (Sun et al.: 200, 200, 500).
    Q_v : float
        Velocity weight, s^2/m^2 (1).
    Q_q : tuple of 3 float
        Weights on the vector part of q_r^* (x) q (5, 5, 200).
    Q_w : float
        Body-rate weight, s^2/rad^2 (1).
    R : float
        Rotor-thrust weight, 1/N^2 (6).
    plan_period : float
        Replanning period, s: a whole multiple of the attitude step (docs/design/nmpc.md
        "Replanning rate" gives the measurement behind the default).
    first_iterations : int
        SQP iterations of the first plan of a flight (the RTI then does one per plan).
    converged : bool
        Solve every plan to convergence with IPOPT instead of one RTI step.
    ipopt_tol : float
        IPOPT's tolerance with ``converged``.
    offset : bool
        Plan with ``robust``'s disturbance estimate in the model (``nmpc-offset``).
    codegen : bool
        Evaluate the QP's data through C code CasADi generates from it, compiled once with the
        system's C compiler and kept in the cache folder (``QUADMPC_CACHE``, default
        ``~/.cache/quadmpc``) under a key of the problem (the first build of a problem takes about
        a minute; the QP's data then cost 0.6 ms instead of 2.6 ms, docs/design/nmpc.md "Compute per plan");
        without a C compiler, and with False, CasADi's virtual machine evaluates them.
    """

    N: int = 20
    horizon: float = 1.0
    rk4_steps: int = 1
    Q_p: tuple = (200.0, 200.0, 500.0)
    Q_v: float = 1.0
    Q_q: tuple = (5.0, 5.0, 200.0)
    Q_w: float = 1.0
    R: float = 6.0
    plan_period: float = 0.05
    first_iterations: int = 10
    converged: bool = False
    ipopt_tol: float = 1e-8
    offset: bool = False
    codegen: bool = True

    def __post_init__(self):
        for name in ("N", "rk4_steps", "first_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"nmpc {name}: expected an integer >= 1, got {v!r}")
        for name in ("horizon", "Q_v", "Q_w", "R", "plan_period", "ipopt_tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"nmpc {name}: must be a positive number, got {v!r}")
        for name in ("Q_p", "Q_q"):
            try:
                t = tuple(float(x) for x in getattr(self, name))
            except (TypeError, ValueError):
                raise ValueError(f"nmpc {name}: expected three numbers >= 0, got {getattr(self, name)!r}") from None
            if len(t) != 3 or not all(math.isfinite(x) and x >= 0 for x in t):
                raise ValueError(f"nmpc {name}: expected three numbers >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, t)

    @property
    def step(self):
        """The shooting step h, s."""
        return self.horizon / self.N

    def replace(self, **kw):
        """A copy with ``kw`` changed; an unknown name raises ValueError naming it."""
        known = {f.name for f in fields(self)}
        for k in kw:
            if k not in known:
                raise ValueError(f"nmpc: unknown setting '{k}' (known: {', '.join(sorted(known))})")
        from dataclasses import replace
        return replace(self, **kw)


def _quat_mul_conj_vec(ca, qr, q):
    """The vector part of conj(qr) (x) q ([w, x, y, z] quaternions, CasADi expressions)."""
    a, b = qr[0], qr[1:4]
    c, d = q[0], q[1:4]
    return a * d - c * b - ca.cross(b, d)


class NMPCPlanner:
    """The NMPC's optimal control problem and its solvers for the nominal ``vehicle``.

    Built once: the continuous model ``f(x, u, theta)``, the shooting map ``F`` (RK4), the
    Function ``qp(w, p)`` of the Gauss-Newton QP's data, HPIPM's ``conic`` on its sparsity and,
    with ``converged``, IPOPT's ``nlpsol`` on the same NLP. The decision vector is
    ``w = [x_0, u_0, x_1, u_1, ..., x_N]`` (HPIPM's order); the parameters
    ``p = [x_init (17), reference (N+1, 17), theta (7)]``.

    Attributes
    ----------
    X : (N+1, 17) the current state trajectory (scaled rotor speeds)
    U : (N, 4) the current rotor commands (scaled)
    n_failures : int, QPs (or IPOPT solves) that did not succeed, or gave non-finite numbers
    n_solves : int
    last_status : str, the solver's last return status
    """

    def __init__(self, vehicle, settings=NMPCSettings()):
        ca = require_casadi()
        self.ca, self.vehicle, self.settings = ca, vehicle, settings
        v, st = vehicle, settings
        N, h = st.N, st.step
        self.N, self.h = N, h
        self.w_max = float(v.omega_max)
        self.u_lo, self.u_hi = float(v.omega_min) / self.w_max, 1.0
        D = np.array(v.mixer, dtype=float)
        self.D = D
        x, u, th = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("theta", NTHETA)
        self.f = ca.Function("f", [x, u, th], [self._rhs(ca, x, u, th)], ["x", "u", "theta"], ["xdot"])
        self.F = self._rk4(ca, x, u, th)
        # the whole horizon's residuals and gaps
        nz = NX * (N + 1) + NU * N
        self.nz = nz
        wsym = ca.SX.sym("w", nz)
        psym = ca.SX.sym("p", NX + NREF * (N + 1) + NTHETA)
        xs = [wsym[k * (NX + NU): k * (NX + NU) + NX] for k in range(N + 1)]
        us = [wsym[k * (NX + NU) + NX: (k + 1) * (NX + NU)] for k in range(N)]
        theta = psym[NX + NREF * (N + 1):]
        refs = [psym[NX + NREF * k: NX + NREF * (k + 1)] for k in range(N + 1)]
        sw_stage = np.sqrt(np.concatenate([st.Q_p, [st.Q_v] * 3, st.Q_q, [st.Q_w] * 3, [st.R] * 4]))
        self.sqrt_weights = sw_stage
        kf = D[3]
        res, gaps = [], []
        for k in range(N + 1):
            xk, r = xs[k], refs[k]
            e = ca.vertcat(xk[0:3] - r[0:3], xk[3:6] - r[3:6], _quat_mul_conj_vec(ca, r[6:10], xk[6:10]),
                           xk[10:13] - r[10:13])
            if k < N:
                f_u = ca.vertcat(*[kf[i] * (self.w_max * us[k][i]) ** 2 for i in range(NU)])
                e = ca.vertcat(e, f_u - r[13:17])
                res.append(sw_stage * e)
                gaps.append(self.F(xk, us[k], theta) - xs[k + 1])
            else:
                res.append(sw_stage[:NR_END] * e)
        rvec, gvec = ca.vertcat(*res), ca.vertcat(*gaps)
        Jr = ca.jacobian(rvec, wsym)
        H = ca.mtimes(Jr.T, Jr)
        grad = ca.mtimes(Jr.T, rvec)
        A = ca.jacobian(gvec, wsym)
        self.qp = ca.Function("nmpc_qp", [wsym, psym], [H, grad, A, gvec], ["w", "p"], ["H", "g", "A", "gaps"])
        if st.codegen:
            self.qp = _compiled(ca, self.qp, _problem_key(ca, vehicle, st))
        self.cost = ca.Function("nmpc_cost", [wsym, psym], [0.5 * ca.dot(rvec, rvec)], ["w", "p"], ["J"])
        self.gaps = ca.Function("nmpc_gaps", [wsym, psym], [gvec], ["w", "p"], ["gaps"])
        self._H_sp, self._A_sp = H.sparsity(), A.sparsity()
        self.conic = ca.conic("nmpc_hpipm", "hpipm", {"h": self._H_sp, "a": self._A_sp},
                              {"N": N, "nx": [NX] * (N + 1), "nu": [NU] * N + [0], "ng": [0] * (N + 1),
                               "inf": QP_INF, "error_on_fail": False})
        self._symbols = (wsym, psym, rvec, gvec)
        self._nlp = self._build_ipopt(*self._symbols) if st.converged else None
        self._x_idx = np.concatenate([np.arange(k * (NX + NU), k * (NX + NU) + NX) for k in range(N + 1)])
        self._u_idx = np.concatenate([np.arange(k * (NX + NU) + NX, (k + 1) * (NX + NU)) for k in range(N)])
        self.reset()

    # the model ---------------------------------------------------------------------
    def _rhs(self, ca, x, u, th):
        v = self.vehicle
        q, w, s = x[6:10], x[10:13], x[13:17]
        # motors fast against the step (k_m h > FAST_MOTORS): the rotor speeds are the commands
        # (the papers' model, the lag small); the state's speeds then hold the last command
        fast = v.k_m * self.h > FAST_MOTORS
        om = self.w_max * (u if fast else s)
        wrench = ca.mtimes(ca.DM(self.D), om * om)                       # Eq. (3)
        qw, qx, qy, qz = q[0], q[1], q[2], q[3]
        z_b = ca.vertcat(2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
        vdot = th[3] * wrench[3] * z_b / v.mass + th[0:3] - ca.vertcat(0, 0, G)   # Eq. (5)
        qdot = 0.5 * ca.vertcat(-qx * w[0] - qy * w[1] - qz * w[2], qw * w[0] + qy * w[2] - qz * w[1],
                                qw * w[1] - qx * w[2] + qz * w[0], qw * w[2] + qx * w[1] - qy * w[0])
        J, Jinv = ca.DM(np.asarray(v.inertia, float)), ca.DM(np.asarray(v.inertia_inv, float))
        wdot = ca.mtimes(Jinv, wrench[0:3] - ca.cross(w, ca.mtimes(J, w))) + th[4:7]   # Eq. (22)
        sdot = 0.0 * s if fast else v.k_m * (u - s)                       # Eq. (1), first order
        return ca.vertcat(x[3:6], vdot, qdot, wdot, sdot)

    def _rk4(self, ca, x, u, th):
        M = self.settings.rk4_steps
        dt = self.h / M
        xk = x
        for _ in range(M):
            k1 = self.f(xk, u, th)
            k2 = self.f(xk + 0.5 * dt * k1, u, th)
            k3 = self.f(xk + 0.5 * dt * k2, u, th)
            k4 = self.f(xk + dt * k3, u, th)
            xk = xk + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        if self.vehicle.k_m * self.h > FAST_MOTORS:
            xk = ca.vertcat(xk[0:13], u)
        return ca.Function("F", [x, u, th], [xk], ["x", "u", "theta"], ["x_next"])

    def _build_ipopt(self, wsym, psym, rvec, gvec):
        ca = self.ca
        nlp = {"x": wsym, "p": psym, "f": 0.5 * ca.dot(rvec, rvec), "g": gvec}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": self.settings.ipopt_tol,
                "ipopt.max_iter": 500, "error_on_fail": False}
        return ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)

    # the problem's numbers -------------------------------------------------------------
    def reset(self):
        self.X = None
        self.U = None
        self.n_failures = 0
        self.n_solves = 0
        self.last_status = ""
        self.last_ms = float("nan")
        self.lam_g = None
        self.lam_x = None

    def pack(self, X, U):
        w = np.empty(self.nz)
        w[self._x_idx] = X.ravel()
        w[self._u_idx] = U.ravel()
        return w

    def unpack(self, w):
        w = np.asarray(w, dtype=float).ravel()
        return w[self._x_idx].reshape(self.N + 1, NX), w[self._u_idx].reshape(self.N, NU)

    def parameters(self, x0, refs, theta):
        return np.concatenate([np.asarray(x0, float), np.asarray(refs, float).ravel(), np.asarray(theta, float)])

    def bounds(self, x0):
        """lbx, ubx on w: x_0 fixed at ``x0``, the inputs within the motor limits."""
        lb, ub = np.full(self.nz, -np.inf), np.full(self.nz, np.inf)
        lb[self._x_idx[:NX]] = ub[self._x_idx[:NX]] = x0
        lb[self._u_idx], ub[self._u_idx] = self.u_lo, self.u_hi
        return lb, ub

    def rti_step(self, x0, refs, theta):
        """One Gauss-Newton SQP step from (X, U) with the initial state ``x0``: returns whether
        the QP succeeded with finite numbers (on failure X and U are kept)."""
        p = self.parameters(x0, refs, theta)
        w = self.pack(self.X, self.U)
        self.n_solves += 1
        H, g, A, gaps = self.qp(w, p)
        gaps = np.asarray(gaps).ravel()
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(gaps)) and np.all(np.isfinite(np.asarray(g)))):
            self.last_status = "non-finite linearisation"
            self.n_failures += 1
            return False
        lb, ub = self.bounds(x0)
        try:
            sol = self.conic(h=H, g=g, a=A, lba=-gaps, uba=-gaps, lbx=lb - w, ubx=ub - w)
        except RuntimeError as e:   # CasADi's checks of the QP's data (NaN in H or A)
            self.last_status = str(e).strip().splitlines()[-1][:200]
            self.n_failures += 1
            return False
        stats = self.conic.stats()
        self.last_status = str(stats.get("return_status", ""))
        dz = np.asarray(sol["x"]).ravel()
        if not stats.get("success", False) or not np.all(np.isfinite(dz)):
            self.n_failures += 1
            return False
        self.X, self.U = self.unpack(w + dz)
        self.lam_g = np.asarray(sol["lam_a"]).ravel()
        self.lam_x = np.asarray(sol["lam_x"]).ravel()
        return True

    def converged_solve(self, x0, refs, theta):
        """The NLP solved to convergence by IPOPT from (X, U): returns whether it succeeded."""
        if self._nlp is None:
            self._nlp = self._build_ipopt(*self._symbols)
        p = self.parameters(x0, refs, theta)
        lb, ub = self.bounds(x0)
        sol = self._nlp(x0=self.pack(self.X, self.U), p=p, lbx=lb, ubx=ub, lbg=0.0, ubg=0.0)
        stats = self._nlp.stats()
        self.last_status = str(stats.get("return_status", ""))
        wz = np.asarray(sol["x"]).ravel()
        self.n_solves += 1
        if not stats.get("success", False) or not np.all(np.isfinite(wz)):
            self.n_failures += 1
            return False
        self.X, self.U = self.unpack(wz)
        self.lam_g = np.asarray(sol["lam_g"]).ravel()
        self.lam_x = np.asarray(sol["lam_x"]).ravel()
        return True

    def initial_guess(self, x0, refs):
        """(X, U) from the reference: its states at the nodes (x_0 the measured one) and its
        rotor speeds as the commands."""
        refs = np.asarray(refs, float)
        s_ref = np.sqrt(np.maximum(refs[:, 13:17] / self.D[3], 0.0)) / self.w_max
        X = np.concatenate([refs[:, 0:13], s_ref], axis=1)
        X[0] = x0
        self.X, self.U = X, np.clip(s_ref[:-1], self.u_lo, self.u_hi)

    def shift(self, delta, theta):
        """The trajectory moved on by ``delta`` s (the plan period): states interpolated along the
        nodes, the last node continued with the last command; the inputs held per interval."""
        N, h = self.N, self.h
        x_end = np.asarray(self.F(self.X[-1], self.U[-1], theta)).ravel()
        Xe = np.vstack([self.X, x_end])
        Ue = np.vstack([self.U, self.U[-1:]])
        tau = delta / h + np.arange(N + 1)
        i = np.minimum(np.floor(tau + 1e-9).astype(int), N)
        a = np.clip(tau - i, 0.0, 1.0)[:, None]
        X = (1.0 - a) * Xe[i] + a * Xe[np.minimum(i + 1, N + 1)]
        X[:, 6:10] /= np.linalg.norm(X[:, 6:10], axis=1, keepdims=True)
        self.X, self.U = X, Ue[np.minimum(i[:N], N)]


class NMPCController:
    """``nmpc`` (or, with ``settings.offset``, ``nmpc-offset``) for the nominal ``vehicle``.

    It sees the measurements through the cascades' measurement guard (:mod:`.guard`; a channel
    that is off is predicted). ``nmpc`` plans from the guarded measurement itself, as the
    paper's cascades do; ``nmpc-offset`` from ``robust``'s filters
    (:class:`~quadmpc.control.estimation.StateEstimator`, the same object and settings), with
    their disturbance estimate in the model.

    Parameters
    ----------
    vehicle : Vehicle
    mpc_overrides : dict, optional
        A scenario's :class:`~quadmpc.control.mpc.MPCSettings` fields; ``inverted`` keeps the
        reference attitude on the branch continuous with the last (the loop of Eq. 47), the
        others are the linear MPC's and do not apply.
    settings : NMPCSettings
    estimator : EstimatorSettings, optional
        ``nmpc-offset``'s noise model (RotorPy: its exact state).
    guard : GuardSettings, optional
        The measurement guard's settings (default :attr:`guard_settings`).
    name : str
    dt_attitude : float
        The attitude step, s.
    """

    compiled = False
    guard_settings = GuardSettings(uses=(True, True, False, True, True), motor_stop_share=0.1)

    def __init__(self, vehicle, mpc_overrides=None, settings=None, estimator=None, guard=None, name=None,
                 dt_attitude=5e-3, compiled=False, **kw):
        if kw:
            raise TypeError(f"NMPCController: unknown option '{next(iter(kw))}'")
        settings = settings if settings is not None else NMPCSettings()
        self.settings = settings
        self.name = name or ("nmpc-offset" if settings.offset else "nmpc")
        self.vehicle = vehicle
        self.dt = float(dt_attitude)
        ratio = settings.plan_period / self.dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"nmpc plan_period: {settings.plan_period:g} s is not a whole multiple of the attitude "
                             f"step {self.dt:g} s")
        self.plan_period = float(settings.plan_period)
        self.continuous_branch = bool(dict(mpc_overrides or {}).get("inverted", False))
        self.mpc = NMPCPlanner(vehicle, settings)
        self.motors = MotorLead(vehicle, dt_attitude, enabled=False)
        self.guard = MeasurementGuard(vehicle, dt_attitude, guard or self.guard_settings)
        self.estimator = (StateEstimator(vehicle, dt_attitude, estimator or EstimatorSettings())
                          if settings.offset else None)
        J = np.asarray(vehicle.inertia, float)
        self._J = J
        self._Dinv = np.linalg.inv(np.asarray(vehicle.mixer, float))
        self._flat = flat_params(vehicle.mass)
        self.reset()

    def reset(self):
        self.motors.reset()
        self.guard.reset()
        self.mpc.reset()
        if self.estimator is not None:
            self.estimator.reset()
        self._t_plan = None
        self._ok = True
        self._ref_cache = {}
        self._y_prev = None
        self._q_prev = None

    def compiled_step(self):
        """None: the NMPC's plan and step are Python and CasADi."""
        return None

    @property
    def fault_responses(self):
        return guard_responses(self.guard.settings)

    # the reference's states --------------------------------------------------------------
    def _reference_nodes(self, t):
        """(N+1, 17): p, v, q, w and the rotor thrusts of the reference at t + k h (flatness,
        Sec. 3.3; torque J dw + w x J w; rotor speeds from Eq. 3 inverted, within the motor limits).
        A node already computed by an earlier plan (the plan period divides h) is reused."""
        N, h = self.mpc.N, self.mpc.h
        ts = t + h * np.arange(N + 1)
        keys = [round(float(x) * 1e9) for x in ts]
        missing = [i for i, k in enumerate(keys) if k not in self._ref_cache]
        if missing:
            D, Y = _samples(self._reference, ts[missing])
            samples = {i: (D[:, j], Y[:, j]) for j, i in enumerate(missing)}
        out = np.empty((N + 1, NREF))
        v, fp = self.vehicle, self._flat
        y_prev = self._y_prev
        for i, key in enumerate(keys):
            hit = self._ref_cache.get(key)
            if hit is None:
                d, y = samples[i]
                use_prev = self.continuous_branch and y_prev is not None
                T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = flat_core(
                    (d[2, 0], d[2, 1], d[2, 2]), (d[3, 0], d[3, 1], d[3, 2]), (d[4, 0], d[4, 1], d[4, 2]),
                    float(y[0]), float(y[1]), float(y[2]), fp.mass, fp.g,
                    (0.0, 1.0, 0.0) if y_prev is None else (y_prev[0], y_prev[1], y_prev[2]), use_prev,
                    fp.eps_axis, fp.eps_cos, fp.c_min, False)
                R = np.array([x_b, y_b, z_b]).T
                w, dw = np.array(w_d), np.array(dw_d)
                row = np.empty(NREF)
                tau = self._J @ dw + np.cross(w, self._J @ w)
                om2 = np.clip(self._Dinv @ np.array([tau[0], tau[1], tau[2], T]), v.omega_min ** 2, v.omega_max ** 2)
                row[0:3], row[3:6], row[6:10], row[10:13] = d[0], d[1], rot_to_quat(R), w
                row[13:17] = np.sqrt(om2)                     # the rotor speeds (RPM), for now
                hit = (row, np.array(y_b))
                self._ref_cache[key] = hit
            row, y_b = hit
            out[i] = row
            prev = out[i - 1, 6:10] if i else self._q_prev
            if prev is not None and out[i, 6:10] @ prev < 0.0:
                out[i, 6:10] *= -1.0
            y_prev = y_b
            if i == 0:
                self._y_prev = y_b
        # the reference's rotor commands: the held command that takes the first-order motor from
        # node k's speed to node k+1's over h (the motor lead's formula), within the motor limits;
        # the cost weighs their thrusts (at the end, where no command is weighed: the speed's)
        om = out[:, 13:17].copy()
        decay = math.exp(-v.k_m * h)
        cmd = om.copy()
        cmd[:-1] = np.clip((om[1:] - decay * om[:-1]) / (1.0 - decay), v.omega_min, v.omega_max)
        out[:, 13:17] = self.mpc.D[3] * cmd * cmd
        self._q_prev = out[0, 6:10].copy()
        if len(self._ref_cache) > 8 * (N + 1):   # keep the nodes still ahead
            self._ref_cache = {k: val for k, val in self._ref_cache.items() if k >= keys[0]}
        return out

    # the measured state --------------------------------------------------------------------
    def _estimate(self, t, meas):
        guarded = self.guard(t, meas, self.motors.rpm)
        if self.estimator is None:
            return guarded
        valid = np.asarray(meas.valid, dtype=float) * np.isnan(self.guard.state.since)
        self.estimator.update(t, Measurement(guarded.t, guarded.p_W, guarded.v_W, guarded.a_W, guarded.R_WB,
                                             guarded.w_B, valid > 0.0), self.motors.rpm)
        return guarded

    def _initial_state(self, t, meas):
        """x_0 (17) and theta (7) of the plan at ``t``."""
        x0 = np.empty(NX)
        theta = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        if self.estimator is None:
            p, v, R, w = meas.p_W, meas.v_W, meas.R_WB, meas.w_B
        else:
            est = self.estimator.state
            p, v = self.estimator.predict(t)
            R, w = est.R, est.w
            theta[0:3], theta[3], theta[4:7] = est.b, 1.0 + est.eta[0], est.alpha_d
        x0[0:3], x0[3:6], x0[10:13] = p, v, w
        q = rot_to_quat(np.asarray(R, float))
        ref_q = self.mpc.X[0, 6:10] if self.mpc.X is not None else self._q_prev
        if ref_q is not None and q @ ref_q < 0.0:
            q = -q
        x0[6:10] = q
        x0[13:17] = self.motors.rpm / self.mpc.w_max
        return x0, theta

    # the controller ------------------------------------------------------------------------
    def plan(self, t, meas, reference):
        wall = time.perf_counter()
        self._reference = reference
        if self.estimator is not None and self.estimator.state.initialised[0] == 0.0:
            self._estimate(t, meas)
            guarded = meas
        else:
            guarded = self.guard(t, meas, self.motors.rpm)
        mpc = self.mpc
        refs = self._reference_nodes(t)
        x0, theta = self._initial_state(t, guarded)
        if mpc.X is not None:
            # the rotor speeds from the last plan's own model: its first command held since that plan
            # (the motor lead's prediction where the loop applies the commands, and consistent with the
            # plan where a loop realises the plan's thrust itself, gymnasium's ctbr)
            u0, s0 = mpc.U[0], mpc.X[0, 13:17]
            x0[13:17] = u0 + (s0 - u0) * math.exp(-self.vehicle.k_m * (t - self._t_plan))
        if not np.all(np.isfinite(x0)) or not np.all(np.isfinite(theta)):
            raise ControllerError("nmpc: non-finite initial state")
        solve = mpc.converged_solve if self.settings.converged else mpc.rti_step
        if mpc.X is None:
            mpc.initial_guess(x0, refs)
            iterations = 1 if self.settings.converged else self.settings.first_iterations
        else:
            mpc.shift(t - self._t_plan, theta)
            iterations = 1
        for _ in range(iterations):
            ok = solve(x0, refs, theta)
        if not ok:   # the previous plan, shifted, from the measured state
            mpc.X[0] = x0
            if not (np.all(np.isfinite(mpc.X)) and np.all(np.isfinite(mpc.U))):   # nothing to fly: restart
                mpc.initial_guess(x0, refs)     # from the reference (counted already)
        self._ok = ok
        self._t_plan = float(t)
        mpc.last_ms = 1e3 * (time.perf_counter() - wall)

    def update(self, t, meas, reference):
        meas = self._estimate(t, meas)
        mpc = self.mpc
        if mpc.X is None:
            raise ControllerError("nmpc: update before the first plan")
        tau = (t - self._t_plan) / mpc.h
        k = min(max(int(math.floor(tau + 1e-9)), 0), mpc.N - 1)
        a = min(max(tau - k, 0.0), 1.0)
        u = mpc.U[k]
        rpm_des = u * mpc.w_max
        if not np.all(np.isfinite(rpm_des)):
            raise ControllerError("nmpc: non-finite rotor command")
        rpm = self.motors.command(rpm_des)
        x = (1.0 - a) * mpc.X[k] + a * mpc.X[k + 1]
        # the desired wrench: the planned rotor speeds at the end of the step, where the command
        # has acted (a loop that sets the motors itself, gymnasium's ctbr, takes this thrust)
        b = min(a + self.dt / mpc.h, 1.0)
        s_end = ((1.0 - b) * mpc.X[k] + b * mpc.X[k + 1])[13:17] * mpc.w_max
        wrench = np.asarray(self.vehicle.mixer, float) @ (s_end * s_end)
        q = x[6:10] / np.linalg.norm(x[6:10])
        dw = (mpc.X[k + 1, 10:13] - mpc.X[k, 10:13]) / mpc.h
        acc = (mpc.X[k + 1, 3:6] - mpc.X[k, 3:6]) / mpc.h
        sat = bool(np.any(u <= mpc.u_lo + 1e-9) or np.any(u >= mpc.u_hi - 1e-9))
        return Command(rpm=rpm, thrust=float(wrench[3]), torque_B=wrench[:3], R_WB_des=quat_to_rot(q),
                       w_B_des=x[10:13].copy(), dw_B_des=dw, p_W_des=x[0:3].copy(), v_W_des=x[3:6].copy(),
                       a_W_des=acc, solver_ok=self._ok, solve_ms=mpc.last_ms, saturated=sat,
                       mpc_failures=mpc.n_failures)


def _problem_key(ca, vehicle, settings):
    """A key of everything the QP's data depend on: the vehicle's model, the settings, CasADi's
    version and this module's source (a changed model never loads a library built from the old)."""
    import hashlib
    from dataclasses import asdict
    fields_ = {k: v for k, v in asdict(settings).items() if k not in ("plan_period", "first_iterations", "converged",
                                                                     "ipopt_tol", "offset", "codegen")}
    nums = [vehicle.mass, vehicle.k_m, vehicle.omega_min, vehicle.omega_max, *np.ravel(vehicle.inertia),
            *np.ravel(vehicle.inertia_inv), *np.ravel(vehicle.mixer)]
    source = hashlib.sha256(open(__file__, "rb").read()).hexdigest()   # the model's code itself
    text = repr((sorted(fields_.items()), [float(x).hex() for x in nums], ca.__version__, G, source))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _compiled(ca, fn, key):
    """``fn`` as C code generated by CasADi and compiled to a shared library in the cache folder
    (made once per key; later controllers load it), loaded with ``casadi.external``."""
    import os
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path
    folder = Path(os.environ.get("QUADMPC_CACHE", Path.home() / ".cache" / "quadmpc")) / "nmpc"
    name = f"{fn.name()}_{key}"
    lib = folder / f"{name}.so"
    if not lib.exists():
        cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
        if cc is None:
            import warnings
            warnings.warn("nmpc codegen: no C compiler (set CC); CasADi's virtual machine evaluates the QP's data",
                          stacklevel=3)
            return fn
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            gen.add(fn)
            gen.generate(tmp + os.sep)
            out = Path(tmp) / f"{name}.so"
            subprocess.run([cc, "-O1", "-fPIC", "-shared", str(Path(tmp) / f"{name}.c"), "-o", str(out), "-lm"],
                           check=True, capture_output=True)
            os.replace(out, lib)   # atomic: a concurrent build finds a whole library or none
    return ca.external(fn.name(), str(lib))


def _samples(reference, ts):
    """(D (5, n, 3), Y (3, n)): position ... snap and yaw, its rate and acceleration at ``ts``."""
    ts = np.atleast_1d(np.asarray(ts, dtype=float))
    many = getattr(reference, "sample_many", None)
    if many is not None:
        D, Y = many(ts)
        return np.asarray(D, float), np.asarray(Y, float)
    D, Y = np.empty((5, ts.size, 3)), np.empty((3, ts.size))
    for i, t in enumerate(ts):
        s = reference.sample(float(t))
        D[0, i], D[1, i], D[2, i], D[3, i], D[4, i] = s.p, s.v, s.a, s.j, s.s
        Y[:, i] = s.yaw, s.yaw_rate, s.yaw_acc
    return D, Y
