"""Tests of the linear MPC (Sec. 3.1, Eqs. 8-21): closed forms, independent solvers, structure, scenarios."""
import re
import subprocess
import sys
from dataclasses import replace

import daqp
import numpy as np
import pytest
import scipy.linalg

import quadmpc.control.mpc as mpc_mod
import quadmpc.control.mpc.linear_mpc as linear_mpc_mod
from quadmpc.control.mpc import (
    AXES, LinearMPC, MPCSettings, accel_box, discretize, increment_matrices,
    motor_inputs_for_thrust, prediction_matrices, simulate_plan_only, snap_bound,
)
from quadmpc.control.mpc._kernel import qp_axis
from quadmpc.references import AcrobaticLoopReference
from quadmpc.vehicle import G, PAPER

# Named tolerances ------------------------------------------------------------------------
DISCRETE_TOL = 1e-12        # A, B against expm (relative to entries of size <= 1)
PREDICTION_RTOL = 1e-10     # condensed prediction against step-by-step propagation
SNAP_RTOL = 1e-3            # OSQP snaps against a high-accuracy solve, relative ...
SNAP_FLOOR = 1.0            # ... to max(|u_ref|, this floor), m/s^4
SATURATED_U_RTOL = 5e-3     # whole U on the saturated 10 m step, where OSQP's polishing can
                            # miss a degenerate active set (the first snap still meets SNAP_RTOL)
EXACT_RTOL = 1e-8           # DAQP (exact active set) against the KKT solution
CONSTRAINT_TOL = 1e-6       # constraint violation, relative to max(1, |bound|)
THRUST_TOL = 1e-6           # relative slack on thrust_max along a plan
STATE_RTOL = 1e-10          # Plan.evaluate at sample times against Plan.states()
FD_STEP = 1e-4              # s, finite-difference step of the polynomial check
FD_STEP3 = 1e-3             # s, step of the third difference (round-off ~ eps |p| / h^3)
FD_TOL = 1e-5               # relative to max(1, |derivative|)
FD_TOL3 = 1e-4
PLAN_ONLY_MSE_MAX = 1e-4    # m^2, Eq. (45) plan-only steady state (10-20 s), per axis

ISO = MPCSettings(snap_box="isotropic")  # Eq. (19) on every axis, as the independent bounds build it
N = MPCSettings().N
TS = MPCSettings().Ts
HOVER = np.full(4, PAPER.hover_rpm)
ZERO4 = np.zeros(4)
Z3 = np.zeros(3)


class FunctionReference:
    """A reference stub: ``positions(ts)`` from a vectorised function of time."""

    def __init__(self, fn):
        self.fn = fn

    def positions(self, ts):
        return self.fn(np.atleast_1d(np.asarray(ts, dtype=float)))


W45 = 2.0 * np.pi / 5.0
CIRCLE_45 = FunctionReference(lambda t: np.stack(
    [3.0 * np.cos(W45 * t), 2.0 * np.sin(W45 * t), 4.0 - 2.0 * np.cos(W45 * t)], axis=1))  # Eq. (45)
WL = np.pi / 3.0
LEMNISCATE = FunctionReference(lambda t: np.stack(
    [-4.0 * np.cos(WL * t) * np.sin(WL * t) / (np.sin(WL * t) ** 2 + 1.0),
     4.0 * np.cos(WL * t) / (np.sin(WL * t) ** 2 + 1.0), np.ones_like(t)], axis=1))


def step_reference(target):
    return np.tile(np.asarray(target, dtype=float), (N, 1))


def horizon(reference, t):
    return reference.positions(t + TS * np.arange(1, N + 1))


# Independent constructions (loops, not the module's matrices) ------------------------------
def propagate(A, B, x0, U):
    xs, x = [], np.asarray(x0, dtype=float)
    for u in U:
        x = A @ x + B[:, 0] * u
        xs.append(x)
    return np.array(xs)  # (N, 4)


_COLUMNS = {}


def _impulse_columns(Ts, n):
    """Responses to a unit snap at each stage, by propagation (cached per (Ts, N))."""
    if (Ts, n) not in _COLUMNS:
        A, B = discretize(Ts)
        cols = [propagate(A, B, np.zeros(4), np.eye(n)[i]) for i in range(n)]
        _COLUMNS[(Ts, n)] = (np.stack([c[:, 0] for c in cols], axis=1), np.stack([c[:, 2] for c in cols], axis=1))
    return _COLUMNS[(Ts, n)]


def _jerk_columns(Ts, n):
    """Jerk responses j(k+1) ... j(k+N) to a unit snap at each stage, by propagation."""
    A, B = discretize(Ts)
    return np.stack([propagate(A, B, np.zeros(4), np.eye(n)[i])[:, 3] for i in range(n)], axis=1)


def independent_qp(x0, ref, u_prev, settings=MPCSettings()):
    """Hessian, q and the prediction rows of one axis, built column by column from propagation."""
    A, B = discretize(settings.Ts)
    n = settings.N
    free = propagate(A, B, x0, np.zeros(n))
    Pp, Pa = _impulse_columns(settings.Ts, n)
    w1 = np.full(n, settings.g1)
    w1[-1] = settings.g1_terminal
    w2 = np.full(n, settings.g2)
    w2[0] = settings.g2_first
    D = np.eye(n) - np.eye(n, k=-1)          # Delta U = D U - e1 u(k-1)
    d0 = np.zeros(n)
    d0[0] = -u_prev
    # least squares: sqrt(w1) (Pp U + free_p - ref), sqrt(w2) (D U + d0)
    Ls = np.vstack([np.sqrt(w1)[:, None] * Pp, np.sqrt(w2)[:, None] * D])
    rs = np.concatenate([np.sqrt(w1) * (ref - free[:, 0]), -np.sqrt(w2) * d0])
    return 2.0 * Ls.T @ Ls, -2.0 * Ls.T @ rs, Pa, free[:, 2], Ls, rs


def independent_bounds(vehicle, settings, S):
    Tm = settings.thrust_fraction * 4.0 * vehicle.k_f * vehicle.omega_max ** 2 / vehicle.mass
    sx, sy, sz = settings.box_shares
    cz_lo = -sz * Tm if settings.inverted else 4.0 * vehicle.k_f * vehicle.omega_min ** 2 / vehicle.mass
    return np.array([-sx * Tm, -sy * Tm, cz_lo - G]), np.array([sx * Tm, sy * Tm, sz * Tm - G]), S


def assert_snaps_close(U, U_ref, rtol=SNAP_RTOL, label="", rtol_sequence=None):
    rtol_sequence = rtol if rtol_sequence is None else rtol_sequence
    scale = max(np.max(np.abs(U_ref)), SNAP_FLOOR)
    err0 = abs(U[0] - U_ref[0]) / max(abs(U_ref[0]), SNAP_FLOOR)
    errU = np.max(np.abs(U - U_ref)) / scale
    assert err0 <= rtol, f"{label}: first snap error {err0:.2e} > {rtol}"
    assert errU <= rtol_sequence, f"{label}: snap sequence error {errU:.2e} > {rtol_sequence}"


# 1. Model -----------------------------------------------------------------------------------
def test_discretization_is_exact_zoh_of_quadruple_integrator():
    Ac = np.diag(np.ones(3), k=1)
    Bc = np.array([[0.0], [0.0], [0.0], [1.0]])
    for Ts in (0.05, 0.013, 0.3):
        aug = np.zeros((5, 5))
        aug[:4, :4], aug[:4, 4:] = Ac, Bc
        E = scipy.linalg.expm(aug * Ts)
        A, B = discretize(Ts)
        np.testing.assert_allclose(A, E[:4, :4], rtol=0, atol=DISCRETE_TOL)
        np.testing.assert_allclose(B, E[:4, 4:], rtol=0, atol=DISCRETE_TOL)


def test_condensed_prediction_equals_step_by_step():
    rng = np.random.default_rng(1)
    A, B = discretize(TS)
    P, M = prediction_matrices(A, B, N)
    x0 = rng.normal(size=4) * [1.0, 2.0, 5.0, 20.0]
    U = rng.normal(size=N) * 100.0
    X = (P @ U + M @ x0).reshape(N, 4)
    ref = propagate(A, B, x0, U)
    np.testing.assert_allclose(X, ref, rtol=PREDICTION_RTOL, atol=PREDICTION_RTOL * np.max(np.abs(ref)))
    S, H = increment_matrices(N)
    u_prev = 3.0
    np.testing.assert_allclose(S @ U + H * u_prev, np.diff(np.concatenate([[u_prev], U])), atol=1e-12)


def test_hessian_and_linear_term_match_independent_construction():
    mpc = LinearMPC(PAPER)
    x = np.array([[0.3, -0.2, 1.0, 4.0], [1.0, 0.5, -2.0, 0.0], [2.0, 0.0, 0.5, -3.0]])
    ref = horizon(CIRCLE_45, 1.3)
    mpc._u_prev = np.array([5.0, -2.0, 1.0])  # u(k-1) as after a solve
    q, _, _ = mpc.qp_vectors(x[:, 0], x[:, 1], x[:, 2], x[:, 3], ref, 100.0)
    for i in range(3):
        Hi, qi, *_ = independent_qp(x[i], ref[:, i], mpc._u_prev[i])
        np.testing.assert_allclose(mpc.hessian, Hi, rtol=1e-9, atol=1e-9 * np.max(np.abs(Hi)))
        np.testing.assert_allclose(q[i], qi, rtol=1e-9, atol=1e-9 * np.max(np.abs(qi)))


# 2. Solver accuracy ---------------------------------------------------------------------------
UNCONSTRAINED_CASES = {
    "small step": (np.zeros((3, 4)), step_reference([0.1, 0.05, -0.1])),
    "on the Eq. (45) circle": (np.array([[3.0, 0.0, -3.0 * W45 ** 2, 0.0],
                                         [0.0, 2.0 * W45, 0.0, -2.0 * W45 ** 3],
                                         [2.0, 0.0, 2.0 * W45 ** 2, 0.0]]), horizon(CIRCLE_45, 0.0)),
    "moving, off path": (np.array([[0.2, 1.0, -1.0, 3.0], [-0.1, 0.0, 2.0, -5.0], [0.0, -0.5, 0.0, 0.0]]),
                         step_reference([0.5, -0.3, 0.2])),
}


@pytest.mark.parametrize("solver", ["osqp", "daqp"])
@pytest.mark.parametrize("case", list(UNCONSTRAINED_CASES))
def test_unconstrained_solution_matches_kkt(case, solver):
    x, ref = UNCONSTRAINED_CASES[case]
    mpc = LinearMPC(PAPER, MPCSettings(solver=solver))
    plan = mpc.solve(0.0, x[:, 0], x[:, 1], x[:, 2], x[:, 3], ref, HOVER, ZERO4)
    assert plan.status == "solved"
    lo, hi, _ = independent_bounds(PAPER, mpc.settings, plan.snap_bound)
    rtol = SNAP_RTOL if solver == "osqp" else EXACT_RTOL
    for i in range(3):
        Hi, qi, Pa, a_free, Ls, rs = independent_qp(x[i], ref[:, i], 0.0)
        U_ref = np.linalg.lstsq(Ls, rs, rcond=None)[0]   # the KKT solution H U = -q
        np.testing.assert_allclose(Hi @ U_ref, -qi, atol=1e-8 * np.max(np.abs(qi)))
        a_pred = Pa @ U_ref + a_free
        assert np.all(a_pred > lo[i]) and np.all(a_pred < hi[i]), "case is not unconstrained"
        assert np.all(np.abs(U_ref) < plan.snap_bound), "case is not unconstrained"
        assert_snaps_close(plan.snaps[:, i], U_ref, rtol, f"{case}, axis {AXES[i]}")


def _daqp_reference(x, ref, u_prev, S, settings=MPCSettings()):
    """Per-axis exact solutions (DAQP, independent matrices) and their active rows."""
    lo, hi, _ = independent_bounds(PAPER, settings, S)
    out = []
    for i in range(3):
        Hi, qi, Pa, a_free, _, _ = independent_qp(x[i], ref[:, i], u_prev[i], settings)
        Acon = np.vstack([Pa, np.eye(settings.N)])
        l = np.concatenate([lo[i] - a_free, np.full(settings.N, -S)])
        u = np.concatenate([hi[i] - a_free, np.full(settings.N, S)])
        U, _, flag, info = daqp.solve(Hi, qi, Acon, u, l)
        assert flag == 1, f"DAQP exit flag {flag}"
        out.append((U, np.flatnonzero(info["lam"] != 0.0), Acon, l, u))
    return out


def _check_against_daqp(plan, x, u_prev, label, rtol_sequence=SNAP_RTOL, settings=MPCSettings()):
    refs = _daqp_reference(x, plan_ref_cache[label], u_prev, plan.snap_bound, settings)
    n_active = {"accel": 0, "snap": 0}
    for i, (U_ref, active, Acon, l, u) in enumerate(refs):
        U = plan.snaps[:, i]
        assert_snaps_close(U, U_ref, SNAP_RTOL, f"{label}, axis {AXES[i]}", rtol_sequence)
        r = Acon @ U
        slack = CONSTRAINT_TOL * np.maximum(1.0, np.maximum(np.abs(l), np.abs(u)))
        assert np.all(r >= l - slack) and np.all(r <= u + slack), f"{label}: constraints violated"
        n_active["accel"] += int(np.sum(active < settings.N))
        n_active["snap"] += int(np.sum(active >= settings.N))
    return n_active


plan_ref_cache = {}


def test_three_metre_step_matches_daqp_with_active_accel_box():
    mpc = LinearMPC(PAPER)
    x = np.zeros((3, 4))
    plan_ref_cache["3 m step"] = step_reference([3.0, 3.0, 3.0])
    plan = mpc.solve(0.0, *x.T, plan_ref_cache["3 m step"], HOVER, ZERO4)
    assert plan.status == "solved"
    n_active = _check_against_daqp(plan, x, Z3, "3 m step")
    assert n_active["accel"] > 0  # braking at the top of the climb wants more than free fall


def test_aggressive_transient_matches_daqp_with_accel_and_snap_boxes_active():
    """A 10 m step, replanned along the MPC's own model: both boxes are active."""
    mpc = LinearMPC(PAPER, ISO)
    x = np.zeros((3, 4))
    plan_ref_cache["10 m step"] = step_reference([10.0, -10.0, 10.0])
    totals = {"accel": 0, "snap": 0}
    u_prev = Z3
    A, B = discretize(TS)
    for k in range(8):
        rpm, rate = motor_inputs_for_thrust(PAPER, x[:, 2], x[:, 3])
        plan = mpc.solve(k * TS, *x.T, plan_ref_cache["10 m step"], rpm, rate)
        assert plan.status == "solved", plan.status
        n = _check_against_daqp(plan, x, u_prev, "10 m step", SATURATED_U_RTOL)
        totals = {key: totals[key] + n[key] for key in totals}
        u_prev = plan.first_snap
        x = x @ A.T + plan.first_snap[:, None] * B[:, 0]
    assert totals["accel"] > 0 and totals["snap"] > 0, totals


def test_daqp_backend_agrees_with_osqp_on_constrained_transient():
    x = np.zeros((3, 4))
    ref = step_reference([10.0, -10.0, 10.0])
    plans = [LinearMPC(PAPER, MPCSettings(solver=s)).solve(0.0, *x.T, ref, HOVER, ZERO4)
             for s in ("osqp", "daqp")]
    for i in range(3):
        assert_snaps_close(plans[0].snaps[:, i], plans[1].snaps[:, i], SNAP_RTOL, AXES[i], SATURATED_U_RTOL)


@pytest.mark.parametrize("solver, cls", [("osqp", "OSQPSolver"), ("daqp", "DAQPSolver")])
def test_qp_is_set_up_once_and_only_vectors_change(monkeypatch, solver, cls):
    calls, solves = [], []
    backend = getattr(mpc_mod, cls)
    setup, solve = backend.setup, backend.solve
    monkeypatch.setattr(backend, "setup", lambda self, H, A: (calls.append(1), setup(self, H, A))[1])
    monkeypatch.setattr(backend, "solve", lambda self, q, l, u: (solves.append(1), solve(self, q, l, u))[1])
    mpc = LinearMPC(PAPER, MPCSettings(solver=solver, shortcut=False))
    for k in range(5):
        mpc.solve(k * TS, Z3, Z3, Z3, Z3, horizon(CIRCLE_45, k * TS), HOVER, ZERO4)
    assert len(calls) == 3  # one per axis, at construction
    assert len(solves) == 15


def test_osqp_is_imported_only_when_an_osqp_backend_is_set_up():
    """DAQP is the default: importing the MPC and solving with it leave osqp unimported."""
    code = ("import sys\n"
            "import numpy as np\n"
            "import quadmpc.control.mpc as m\n"
            "from quadmpc.vehicle import PAPER\n"
            "seen = ['osqp' in sys.modules]\n"
            "mpc = m.LinearMPC(PAPER)\n"
            "z = np.zeros(3)\n"
            "mpc.solve(0.0, z, z, z, z, np.ones((mpc.settings.N, 3)), np.full(4, PAPER.hover_rpm), np.zeros(4))\n"
            "seen.append('osqp' in sys.modules)\n"
            "m.LinearMPC(PAPER, m.MPCSettings(solver='osqp'))\n"
            "seen.append('osqp' in sys.modules)\n"
            "print(seen)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[False, False, True]"


# 3. Constraints ---------------------------------------------------------------------------------
def test_accel_box_corners_are_producible_and_snap_bound_closed_form():
    for inverted in (False, True):
        s = MPCSettings(inverted=inverted)
        lo, hi = accel_box(PAPER, s)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])]) + [0.0, 0.0, G]
        assert np.all(PAPER.mass * np.linalg.norm(corners, axis=1) <= PAPER.thrust_max * (1 + THRUST_TOL))
        if not inverted:
            assert lo[2] + G == pytest.approx(PAPER.thrust_min / PAPER.mass)
        else:
            assert lo[2] + G == pytest.approx(-hi[2] - G)
    w = PAPER.hover_rpm
    S, S_hi, S_lo = snap_bound(PAPER, HOVER, ZERO4)
    assert S_hi == pytest.approx(2 * 4 * PAPER.k_f * w * PAPER.k_m * (PAPER.omega_max - w) / PAPER.mass)
    assert S_lo == pytest.approx(2 * 4 * PAPER.k_f * w * PAPER.k_m * (PAPER.omega_min - w) / PAPER.mass)
    assert S == pytest.approx(max(S_hi, -S_lo))
    rate = np.full(4, 3000.0)  # RPM/s: the omega_dot^2 term widens the box
    assert snap_bound(PAPER, HOVER, rate)[1] == pytest.approx(S_hi + 2 * 4 * PAPER.k_f * 3000.0 ** 2 / PAPER.mass)


def test_motor_inputs_produce_the_planned_thrust_and_its_rate():
    a, j = np.array([3.0, -2.0, 4.0]), np.array([10.0, 5.0, -20.0])
    rpm, rate = motor_inputs_for_thrust(PAPER, a, j)
    c = a + [0.0, 0.0, G]
    assert 4 * PAPER.k_f * rpm[0] ** 2 == pytest.approx(PAPER.mass * np.linalg.norm(c), rel=1e-12)
    h = 1e-6
    rpm_h, _ = motor_inputs_for_thrust(PAPER, a + h * j, j)
    assert rate[0] == pytest.approx((rpm_h[0] - rpm[0]) / h, rel=1e-5)


@pytest.mark.parametrize("inverted", [False, True])
def test_thrust_along_aggressive_plan_is_producible(inverted):
    mpc = LinearMPC(PAPER, MPCSettings(inverted=inverted))
    ref = step_reference([8.0, -8.0, -12.0])  # a hard dive: the plan wants more than free fall
    plan = mpc.solve(0.0, Z3, Z3, Z3, Z3, ref, HOVER, ZERO4)
    assert plan.status == "solved"
    c = plan.states()[:, :, 2] + [0.0, 0.0, G]       # (N+1, 3) thrust accelerations
    thrust = PAPER.mass * np.linalg.norm(c, axis=1)
    assert np.all(thrust <= PAPER.thrust_max * (1 + THRUST_TOL))
    assert np.all(np.abs(plan.snaps) <= plan.snap_limits * (1 + CONSTRAINT_TOL))
    if inverted:
        assert np.min(c[:, 2]) < 0.0, "inverted mode should use negative c_z on this dive"
    else:
        assert np.all(thrust >= PAPER.thrust_min * (1 - THRUST_TOL))
        assert np.min(c[:, 2]) >= PAPER.thrust_min / PAPER.mass - CONSTRAINT_TOL


# 4. Plan ------------------------------------------------------------------------------------------
def _aggressive_plan():
    mpc = LinearMPC(PAPER)
    return mpc.solve(0.7, [0.1, 0.2, 0.3], [1.0, -1.0, 0.5], [2.0, 0.0, -1.0], [5.0, 3.0, 0.0],
                     step_reference([10.0, -10.0, 10.0]), HOVER, ZERO4)


def test_plan_evaluate_at_samples_equals_states():
    plan = _aggressive_plan()
    states = plan.states()
    assert states.shape == (N + 1, 3, 4)
    ts = plan.t0 + TS * np.arange(N + 1)
    p, v, a, j, s = plan.evaluate(ts)
    got = np.stack([p, v, a, j], axis=2)
    np.testing.assert_allclose(got, states, rtol=STATE_RTOL, atol=STATE_RTOL * np.max(np.abs(states)))
    np.testing.assert_array_equal(s[:N], plan.snaps)
    for k in (0, 7, N):  # scalar call
        pk = plan.evaluate(ts[k])[0]
        np.testing.assert_allclose(pk, states[k, :, 0], rtol=STATE_RTOL, atol=STATE_RTOL)
    # beyond the horizon the last snap is held
    np.testing.assert_array_equal(plan.evaluate(ts[-1] + 0.3)[4], plan.snaps[-1])


def test_plan_evaluate_is_the_exact_polynomial_between_samples():
    plan = _aggressive_plan()
    for k in (0, 3, 20, N - 1):
        t = plan.t0 + (k + 0.5) * TS
        p, v, a, j, s = plan.evaluate(t)
        h = FD_STEP
        pm, p0, pp = (plan.evaluate(t + d)[0] for d in (-h, 0.0, h))
        np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=FD_TOL * max(1.0, np.max(np.abs(v))))
        np.testing.assert_allclose((pp - 2 * p0 + pm) / h ** 2, a, atol=FD_TOL * max(1.0, np.max(np.abs(a))))
        h = FD_STEP3
        q = [plan.evaluate(t + d * h)[0] for d in (-2, -1, 1, 2)]
        j_fd = (q[3] - 2 * q[2] + 2 * q[1] - q[0]) / (2 * h ** 3)  # exact for a quintic
        np.testing.assert_allclose(j_fd, j, atol=FD_TOL3 * max(1.0, np.max(np.abs(j))))
        np.testing.assert_array_equal(s, plan.snaps[k])


# 5. Failures -------------------------------------------------------------------------------------
def test_max_iterations_without_previous_plan_gives_zero_snap():
    mpc = LinearMPC(PAPER, MPCSettings(solver="osqp", shortcut=False, max_iter=1, eps_abs=1e-12,
                                       eps_rel=1e-12, polish=False))
    plan = mpc.solve(0.0, Z3, Z3, Z3, Z3, step_reference([3.0, 3.0, 3.0]), HOVER, ZERO4)
    assert plan.n_failed_axes == 3 and mpc.n_failures == 3
    assert "maximum iterations reached" in plan.status and "zero snap" in plan.status
    np.testing.assert_array_equal(plan.snaps, 0.0)
    assert np.all(np.isfinite(plan.states()))


def test_infeasible_axis_is_resolved_with_the_acceleration_box_relaxed():
    mpc = LinearMPC(PAPER)
    ref = step_reference([3.0, 3.0, 3.0])
    first = mpc.solve(0.0, Z3, Z3, Z3, Z3, ref, HOVER, ZERO4)
    assert first.status == "solved" and mpc.n_failures == 0
    # a measured z acceleration far above the box: a(k+1) cannot get back inside it
    x1 = first.states()[1]
    a_meas = x1[:, 2] + [0.0, 0.0, 40.0]
    plan = mpc.solve(TS, x1[:, 0], x1[:, 1], a_meas, x1[:, 3], ref, HOVER, ZERO4)
    assert plan.n_failed_axes == 1 and mpc.n_failures == 1
    assert plan.status.startswith("z:") and "acceleration box relaxed" in plan.status
    assert plan.axis_status[:2] == ("solved", "solved")
    assert np.all(np.abs(plan.snaps[:, 2]) <= plan.snap_limits[:, 2] * (1 + 1e-6))
    # the relaxed plan brings the acceleration back down, not further up
    assert plan.states()[-1][2, 2] < a_meas[2]
    np.testing.assert_array_equal(plan.x0[:, 2], a_meas)
    assert np.all(np.isfinite(plan.snaps)) and np.all(np.isfinite(plan.states()))
    mpc.reset()
    assert mpc.n_failures == 0
    again = mpc.solve(0.0, Z3, Z3, Z3, Z3, ref, HOVER, ZERO4)
    assert_snaps_close(again.snaps[:, 0], first.snaps[:, 0], SNAP_RTOL, "after reset")


def test_failed_axis_without_relaxation_falls_back_to_shifted_previous_plan():
    mpc = LinearMPC(PAPER, MPCSettings(shortcut=False))  # every axis goes to the backend
    ref = step_reference([3.0, 3.0, 3.0])
    first = mpc.solve(0.0, Z3, Z3, Z3, Z3, ref, HOVER, ZERO4)
    x1 = first.states()[1]
    # break every backend from now on: both the solve and its relaxed retry fail
    for b in mpc._solvers:
        b.solve = lambda q, l, u: (None, False, "maximum iterations reached", 1)
    plan = mpc.solve(TS, x1[:, 0], x1[:, 1], x1[:, 2], x1[:, 3], ref, HOVER, ZERO4)
    assert plan.n_failed_axes == 3 and "shifted previous plan" in plan.status
    np.testing.assert_array_equal(plan.snaps[:-1], first.snaps[1:])
    np.testing.assert_array_equal(plan.snaps[-1], first.snaps[-1])
    assert np.all(np.isfinite(plan.states()))


def test_settings_are_validated_naming_the_field():
    for kwargs, name in [(dict(Ts=-0.05), "Ts"), (dict(N=0), "N"), (dict(g1=float("nan")), "g1"),
                         (dict(g2=0.0), "g2"), (dict(thrust_fraction=1.5), "thrust_fraction"),
                         (dict(box_shares=(0.8, 0.8, 0.8)), "box_shares"), (dict(max_iter=0), "max_iter"),
                         (dict(solver="cplex"), "solver"), (dict(inverted="yes"), "inverted")]:
        with pytest.raises(ValueError, match=name):
            MPCSettings(**kwargs)
    mpc = LinearMPC(PAPER)
    with pytest.raises(ValueError, match="ref_positions"):
        mpc.solve(0.0, Z3, Z3, Z3, Z3, np.zeros((N - 1, 3)), HOVER, ZERO4)
    with pytest.raises(ValueError, match="motor_rpm"):
        mpc.solve(0.0, Z3, Z3, Z3, Z3, np.zeros((N, 3)), [np.nan] * 4, ZERO4)


# 6. Plan-only scenarios -------------------------------------------------------------------------
def _plan_only_mse(settings, reference, t_final, p0, t_from):
    mpc = LinearMPC(PAPER, settings)
    run = simulate_plan_only(mpc, reference, t_final, p0)
    keep = run.ts >= t_from - 1e-9
    err = run.positions[keep] - reference.positions(run.ts[keep])
    return np.mean(err ** 2, axis=0), run, mpc


def test_plan_only_floor_on_eq45_circle():
    mse, run, mpc = _plan_only_mse(MPCSettings(), CIRCLE_45, 20.0, Z3, 10.0)
    print(f"\nEq. (45) plan-only MSE 10-20 s: {mse}, status {run.status_counts}")
    assert run.positions.shape == (run.ts.size, 3) and run.ts[-1] == pytest.approx(20.0)
    np.testing.assert_allclose(run.positions[0], 0.0)
    assert run.status_counts == {"solved": 400} and mpc.n_failures == 0
    assert np.all(mse < PLAN_ONLY_MSE_MAX), mse


@pytest.mark.parametrize("g2_scale", [1.0, 1e-3])
def test_plan_only_lemniscate_report(g2_scale):
    base = MPCSettings()
    s = replace(base, g2=base.g2 * g2_scale, g2_first=base.g2_first * g2_scale)
    mse, run, _ = _plan_only_mse(s, LEMNISCATE, 12.0, np.array([0.0, 4.0, 1.0]), 6.0)
    print(f"\nlemniscate plan-only MSE 6-12 s (G2 x {g2_scale:g}): {mse}, status {run.status_counts}")
    assert np.all(np.isfinite(mse))


def test_inconsistent_bounds_are_a_failure_not_a_stale_solve(monkeypatch):
    """OSQP rejects l > u in update() and would re-solve the previous QP: it must be caught."""
    mpc = LinearMPC(PAPER, ISO)
    ref = step_reference([3.0, 3.0, 3.0])
    first = mpc.solve(0.0, Z3, Z3, Z3, Z3, ref, HOVER, ZERO4)
    assert first.status == "solved"
    monkeypatch.setattr(linear_mpc_mod, "snap_bound", lambda *args: (-1.0, -1.0, 1.0))  # box [1, -1]
    x1 = first.states()[1]
    plan = mpc.solve(TS, *x1.T, ref, HOVER, ZERO4)
    assert plan.n_failed_axes == 3 and mpc.n_failures == 3
    assert plan.status.count("lower bound above upper bound -> shifted previous plan") == 3
    np.testing.assert_array_equal(plan.snaps[:-1], first.snaps[1:])


# 7. Exactness of the default path (DAQP + unconstrained shortcut) on every step ----------------
FIRST_SNAP_ABS_TOL = 1e-4   # m/s^4, the required accuracy of the first snap
ACTIVE_TOLS = (1e-10, 1e-9, 1e-8, 1e-7)  # a constraint this close to its bound (relative to
                            # max(1, |bound|)) is taken as active; the first that certifies wins
MULTIPLIER_TOL = 1e-7       # KKT multipliers of the wrong sign, relative to max |q|


def kkt_certificate(Hi, qi, Acon, l, u, U):
    """The exact optimum on the active set of ``U`` and whether it satisfies the KKT
    conditions (primal feasibility, multiplier signs): an optimality certificate
    independent of the solver that produced ``U``. Weakly active constraints (zero
    multiplier) make the guessed set depend on the tolerance, so several are tried."""
    for tol in ACTIVE_TOLS:
        out = _kkt_on_active_set(Hi, qi, Acon, l, u, U, tol)
        if out[1]:
            return out
    return out


def _kkt_on_active_set(Hi, qi, Acon, l, u, U, active_tol):
    r = Acon @ U
    scale = np.maximum(1.0, np.maximum(np.abs(l), np.abs(u)))
    upper = np.abs(r - u) <= active_tol * scale
    lower = np.abs(r - l) <= active_tol * scale
    act = np.flatnonzero(upper | lower)
    n, m = Hi.shape[0], act.size
    K = np.zeros((n + m, n + m))
    K[:n, :n] = Hi
    K[:n, n:] = Acon[act].T
    K[n:, :n] = Acon[act]
    rhs = np.concatenate([-qi, np.where(upper[act], u[act], l[act])])
    sol = np.linalg.solve(K, rhs)
    U_kkt, lam = sol[:n], sol[n:]       # H U + q + A_act' lam = 0
    tol = MULTIPLIER_TOL * max(1.0, np.max(np.abs(qi)))
    signs_ok = np.all(lam[upper[act]] >= -tol) and np.all(lam[lower[act] & ~upper[act]] <= tol)
    r_kkt = Acon @ U_kkt
    feasible = np.all(r_kkt >= l - 1e-6 * scale) and np.all(r_kkt <= u + 1e-6 * scale)
    return U_kkt, bool(signs_ok and feasible), m


def _recorder(mpc):
    """Wrap ``mpc.solve`` to keep (x(k), Gamma, u(k-1), plan) of every solve."""
    calls = []
    solve = mpc.solve

    def recording(t, p, v, a, j, ref, rpm, rate, **kw):
        u_prev = mpc._u_prev.copy()
        plan = solve(t, p, v, a, j, ref, rpm, rate, **kw)
        calls.append((np.stack([p, v, a, j], axis=1), np.array(ref), u_prev, plan))
        return plan

    mpc.solve = recording
    return calls


def _certify(label, settings, calls):
    """KKT-certify every recorded solve; returns the worst first-snap error (m/s^4)."""
    worst, n_active_steps, n_relaxed = 0.0, 0, 0
    for x, ref, u_prev, plan in calls:
        assert plan.status == "solved" or "acceleration box relaxed" in plan.status, plan.status
        if settings.box == "fixed":
            lo, hi, _ = independent_bounds(PAPER, settings, plan.snap_bound)
            lo, hi = np.tile(lo, (settings.N, 1)).T, np.tile(hi, (settings.N, 1)).T
        else:  # the adaptive box's per-stage bounds, as the plan used them
            lo, hi = plan.accel_lo.T, plan.accel_hi.T
        n = settings.N
        for i in range(3):
            Hi, qi, Pa, a_free, _, _ = independent_qp(x[i], ref[:, i], u_prev[i], settings)
            Acon = np.vstack([Pa, np.eye(n)])
            l = np.concatenate([lo[i] - a_free, -plan.snap_limits[:, i]])
            u = np.concatenate([hi[i] - a_free, plan.snap_limits[:, i]])
            if plan.jerk_limits is not None:   # the jerk box (rate_limit), j = Pj U + free jerk
                A_, B_ = discretize(settings.Ts)
                j_free = propagate(A_, B_, x[i], np.zeros(n))[:, 3]
                Acon = np.vstack([Acon, _jerk_columns(settings.Ts, n)])
                l = np.concatenate([l, -plan.jerk_limits[:, i] - j_free])
                u = np.concatenate([u, plan.jerk_limits[:, i] - j_free])
            if f"{AXES[i]}: " in plan.status:   # infeasible box: the documented relaxed QP
                m = re.search(AXES[i] + r": [^;]*relaxed(?: on (\d+) stages)?", plan.status)
                drop = int(m.group(1)) if m.group(1) else n
                keep = np.ones(Acon.shape[0], dtype=bool)
                keep[:drop] = False                      # the acceleration rows of the first stages
                if plan.jerk_limits is not None:
                    keep[2 * n:2 * n + drop] = False     # and their jerk rows
                Acon, l, u = Acon[keep], l[keep], u[keep]
                n_relaxed += 1
            U_kkt, certified, m = kkt_certificate(Hi, qi, Acon, l, u, plan.snaps[:, i])
            assert certified, f"{label} t={plan.t0:.2f} axis {AXES[i]}: KKT conditions fail"
            worst = max(worst, abs(U_kkt[0] - plan.snaps[0, i]))
            n_active_steps += m > 0
    print(f"\n{label}: worst first-snap error {worst:.2e} m/s^4 over {len(calls)} steps, "
          f"{n_active_steps} axis solves with active constraints, {n_relaxed} relaxed")
    assert n_relaxed <= 0.05 * 3 * len(calls)
    return worst


@pytest.mark.parametrize("label, settings, reference, t_final, p0", [
    ("Eq. (45)", MPCSettings(), CIRCLE_45, 20.0, Z3),
    ("Eq. (46)", MPCSettings(), LEMNISCATE, 12.0, np.array([0.0, 4.0, 1.0])),
    ("Eq. (46) G2 x 1e-3", MPCSettings(g2=5e-6, g2_first=1e-5), LEMNISCATE, 12.0, np.array([0.0, 4.0, 1.0])),
    ("10 m step", MPCSettings(), FunctionReference(lambda t: np.tile([10.0, -10.0, 10.0], (t.size, 1))), 4.0, Z3),
    ("Eq. (47) inverted", MPCSettings(inverted=True), AcrobaticLoopReference(), 8.0, np.array([0.0, 0.0, 1.0])),
    ("Eq. (47) inverted, G2 x 1e-3", MPCSettings(inverted=True, g2=5e-6, g2_first=1e-5), AcrobaticLoopReference(),
     8.0, np.array([0.0, 0.0, 1.0])),
    ("Eq. (47) inverted, jerk box", MPCSettings(inverted=True, box="adaptive", thrust_fraction=1.0, rate_limit=3.0),
     AcrobaticLoopReference(), 8.0, np.array([0.0, 0.0, 1.0])),
])
def test_default_solver_first_snap_is_exact_on_every_step(label, settings, reference, t_final, p0):
    mpc = LinearMPC(PAPER, settings)
    assert settings.solver == "daqp" and settings.shortcut
    calls = _recorder(mpc)
    simulate_plan_only(mpc, reference, t_final, p0)
    assert _certify(label, settings, calls) <= FIRST_SNAP_ABS_TOL


@pytest.mark.parametrize("scenario, controller", [
    ("aggressive", "proposed"), ("lemniscate", "proposed-tuned"), ("acrobatic", "proposed"),
    ("aggressive-disturbed", "proposed"), ("aggressive-disturbed", "proposed-dob"),
])
def test_first_snap_is_exact_on_every_closed_loop_step_of_every_scenario(scenario, controller):
    """The same first snap (within FIRST_SNAP_ABS_TOL) as a high-accuracy solve on every step of
    every scenario, here the MPC steps of the closed-loop flights themselves (measured noise,
    disturbance, adaptive box, the DOB's acceleration offset included)."""
    from quadmpc.control import registry as C
    from quadmpc.scenarios import SCENARIOS, run_scenario
    sc = SCENARIOS[scenario]
    recorded = {}
    make = C.make_controller

    def making(name, vehicle, mpc_overrides=None, **kw):
        # the plan called back in Python, whose solves the recorder sees; the compiled plan makes the
        # same plans bit for bit (tests/test_compiled_plan.py)
        ctrl = make(name, vehicle, mpc_overrides=mpc_overrides, compiled_plan=False, **kw)
        recorded["calls"], recorded["settings"] = _recorder(ctrl.mpc), ctrl.mpc.settings
        return ctrl

    C.make_controller = making
    try:
        r = run_scenario(sc, controller)
    finally:
        C.make_controller = make
    assert r.status == "ok"
    calls = recorded["calls"]
    if controller == "proposed-dob":   # the offset shifts the bounds: certify against the plan's own
        recorded["settings"] = replace(recorded["settings"], box="adaptive")
    assert len(calls) == int(round(sc.t_final / 0.05)) + 1
    assert _certify(f"{scenario} {controller}", recorded["settings"], calls) <= FIRST_SNAP_ABS_TOL


def test_shortcut_is_used_only_when_it_is_the_solution():
    """With no active constraint the shortcut equals the QP solve; with one it is not used."""
    fast = LinearMPC(PAPER)
    full = LinearMPC(PAPER, MPCSettings(shortcut=False))
    for ref in (horizon(CIRCLE_45, 0.0), step_reference([10.0, -10.0, 10.0])):
        a, b = (m.solve(0.0, Z3, Z3, Z3, Z3, ref, HOVER, ZERO4) for m in (fast, full))
        np.testing.assert_allclose(a.snaps, b.snaps, rtol=1e-8, atol=1e-8)
    assert sum(fast.solve(0.0, Z3, Z3, Z3, Z3, step_reference([10.0, -10.0, 10.0]),
                          HOVER, ZERO4).iterations) > 0   # the saturated step reached the solver


def test_thrust_aligned_snap_box_bounds_eq19_along_the_thrust_only():
    """At hover the thrust is vertical: z keeps the Eq. (19) bound, x and y get the thrust
    turning at rotation_share of the largest roll/pitch angular acceleration (|c| = g)."""
    st = MPCSettings()
    assert st.snap_box == "thrust-aligned"
    mpc = LinearMPC(PAPER, st)
    plan = mpc.solve(0.0, Z3, Z3, Z3, Z3, step_reference(Z3), HOVER, ZERO4)
    tau = PAPER.k_f * PAPER.arm * (PAPER.omega_max ** 2 - PAPER.omega_min ** 2)  # '+' frame, Eq. (4)
    alpha = tau / PAPER.inertia[0, 0]
    np.testing.assert_allclose(plan.snap_limits[:, 2], plan.snap_bound, rtol=1e-9)
    np.testing.assert_allclose(plan.snap_limits[:, :2], G * st.rotation_share * alpha, rtol=1e-9)
    iso = LinearMPC(PAPER, ISO).solve(0.0, Z3, Z3, Z3, Z3, step_reference(Z3), HOVER, ZERO4)
    np.testing.assert_allclose(iso.snap_limits, iso.snap_bound, rtol=0)


def _vector_tolerances(mpc, x, ref, lo, hi, J=None):
    """Per-entry bounds on two evaluations of the QP vectors (tests/roundoff.py): q is an
    (N + 5)-term sum, q_ref Gamma + q_x x + q_u u(k-1), within 2 gamma_{N+5} of its terms'
    magnitudes; l and u subtract a 4-term product M_a x (or M_j x) from a bound."""
    from roundoff import gamma
    ax = np.abs(x)
    tq = 2 * gamma(N + 5) * (np.abs(ref).T @ np.abs(mpc._q_ref).T + ax @ np.abs(mpc._q_x).T
                             + np.abs(mpc._u_prev)[:, None] * np.abs(mpc._q_u))
    ta = 2 * gamma(5) * (ax @ np.abs(mpc._Ma).T + np.maximum(np.abs(lo), np.abs(hi)).T)
    rows = [ta, np.zeros_like(ta)]
    if J is not None:
        rows.append(2 * gamma(5) * (ax @ np.abs(mpc._Mj).T + np.abs(J).T))
    return tq, np.concatenate(rows, axis=1)


def test_compiled_axis_vectors_equal_qp_vectors():
    rng = np.random.default_rng(4)
    mpc = LinearMPC(PAPER)
    mpc._u_prev = rng.normal(size=3) * 50
    x = rng.normal(size=(3, 4)) * [1.0, 2.0, 5.0, 20.0]
    ref = rng.normal(size=(N, 3))
    lo, hi, S = mpc.stage_bounds(ref, 250.0)
    q, l, u = mpc.qp_vectors(x[:, 0], x[:, 1], x[:, 2], x[:, 3], ref, S, lo, hi)
    for i in range(3):
        qi, li, ui = np.empty(N), np.empty(2 * N), np.empty(2 * N)
        qp_axis(i, x, ref, mpc._u_prev, mpc._q_ref, mpc._q_x, mpc._q_u, mpc._Ma, lo, hi, S, qi, li, ui,
                mpc._Mj, mpc._no_jerk)
        tq, tb = _vector_tolerances(mpc, x, ref, lo, hi)
        assert np.all(np.abs(qi - q[i]) <= tq[i])
        assert np.all(np.abs(li - l[i]) <= tb[i]) and np.all(np.abs(ui - u[i]) <= tb[i])


def test_jerk_box_holds_along_every_plan_and_binds():
    """rate_limit: every stage's jerk within rate_limit |c| of the previous plan, on a
    plan-only loop where the box is active; the compiled QP vectors equal qp_vectors."""
    st = MPCSettings(inverted=True, box="adaptive", thrust_fraction=1.0, rate_limit=3.0)
    mpc = LinearMPC(PAPER, st)
    calls = _recorder(mpc)
    simulate_plan_only(mpc, AcrobaticLoopReference(), 8.0, np.array([0.0, 0.0, 1.0]))
    n_bind = 0
    for x, ref, u_prev, plan in calls:
        j = plan.states()[1:, :, 3]                     # j(k+1) ... j(k+N)
        assert plan.jerk_limits.shape == (N, 3)
        relaxed = "relaxed" in plan.status
        if not relaxed:
            assert np.all(np.abs(j) <= plan.jerk_limits * (1 + 1e-6) + 1e-6), plan.t0
        n_bind += np.any(np.abs(j) >= plan.jerk_limits * (1 - 1e-6))
    assert n_bind > 10, n_bind                          # the box is active on the loop
    free = LinearMPC(PAPER, replace(st, rate_limit=0.0))
    assert free.constraint_matrix.shape == (2 * N, N) and mpc.constraint_matrix.shape == (3 * N, N)
    rng = np.random.default_rng(5)
    xr = rng.normal(size=(3, 4)) * [1.0, 2.0, 5.0, 20.0]
    ref = rng.normal(size=(N, 3))
    lo, hi, S = mpc.stage_bounds(ref, 250.0)
    J = mpc.jerk_bounds(ref)
    q, l, u = mpc.qp_vectors(xr[:, 0], xr[:, 1], xr[:, 2], xr[:, 3], ref, S, lo, hi, jerk_half_width=J)
    for i in range(3):
        qi, li, ui = np.empty(N), np.empty(3 * N), np.empty(3 * N)
        qp_axis(i, xr, ref, mpc._u_prev, mpc._q_ref, mpc._q_x, mpc._q_u, mpc._Ma, lo, hi, S, qi, li, ui,
                mpc._Mj, J)
        tq, tb = _vector_tolerances(mpc, xr, ref, lo, hi, J)
        assert np.all(np.abs(qi - q[i]) <= tq[i])
        assert np.all(np.abs(li - l[i]) <= tb[i]) and np.all(np.abs(ui - u[i]) <= tb[i])


def test_rate_limit_is_validated():
    with pytest.raises(ValueError, match="rate_limit"):
        MPCSettings(rate_limit=-1.0)
    with pytest.raises(ValueError, match="rate_limit"):
        MPCSettings(rate_limit=float("nan"))
