"""The plan in compiled code: DAQP's C library called from numba, and the MPC's plan as one kernel.

* DAQP through its C entry points (:mod:`quadmpc.control.mpc.daqp_c`) gives what the Python
  backend (``daqp.Model``) gives, bit for bit: the same C code on the same numbers, so any
  difference is a wrong struct layout or a wrong call sequence. Its solutions are also checked
  independently of DAQP, by their KKT conditions in numpy.
* :func:`~quadmpc.control.controllers.mpc_plan` against :meth:`MPCController.plan`, the readable
  reference, plan by plan on a recorded flight (two controllers in lockstep, every plan's snaps
  and every command compared), and whole flights of the compiled loop with the plan compiled
  and called back in Python: equal logs bit for bit (the solve's wall time aside), in the
  relaxation and fallback paths too.
"""
import importlib.metadata

import numpy as np
import pytest

from quadmpc.control.controllers import mpc_plan
from quadmpc.control.mpc import DAQPSolver, MPCSettings
from quadmpc.control.mpc.daqp_c import (DAQPProblem, DAQPResult, DAQPSettings, DAQPWorkspace, daqp_functions,
                                        daqp_models, free_models_nb, new_model_nb, solve_nb)
from quadmpc.control.registry import make_controller
from quadmpc.export import DAQP_VERSION
from quadmpc.interfaces import (KERNEL_OK, PLAN_NONFINITE_BASE, kernel_status, measurement_buffers, plan_buffers,
                                run_compiled_step)
from quadmpc.plant import Disturbance, ForceWindow, make_state
from quadmpc.references import AggressiveReference
from quadmpc.sim import LOG_COLUMNS, SimConfig, simulate
from quadmpc.vehicle import PAPER

SOLVE_MS = LOG_COLUMNS.index("solve_ms")
OTHERS = [i for i in range(len(LOG_COLUMNS)) if i != SOLVE_MS]
"""Every log column but the solve's wall time, which no two runs share."""

KKT_TOL = 1e-6
"""DAQP stops when its primal and dual residuals are within its ``primal_tol`` and ``dual_tol``
(1e-6 by default); the QPs below are scaled to O(1) data, so their KKT residuals, recomputed
here in numpy (round-off ~1e-14), are within these."""


def _qp(rng, n=12, m=30):
    L = rng.normal(size=(n, n))
    H = L @ L.T / n + np.eye(n)
    A = np.vstack([rng.normal(size=(m - n, n)), np.eye(n)])
    return H, A


def test_the_wheel_is_the_daqp_whose_structs_the_binding_mirrors():
    assert importlib.metadata.version("daqp") == DAQP_VERSION
    # the field orders of the vendored types.h / api.h: the sizes on a 64-bit ABI
    assert DAQPProblem.H.offset == 16 and DAQPProblem.problem_type.offset == 76
    assert DAQPResult.exitflag.offset == 32 and DAQPResult.setup_time.offset == 56
    assert DAQPSettings.iter_limit.offset == 44
    fns = daqp_functions()
    H, A = _qp(np.random.default_rng(0))
    md = daqp_models(H, A, 123)
    assert new_model_nb(fns, md, 0) == 1
    # allocate_daqp_settings + setup wrote the settings pointer where DAQPWorkspace says, and the
    # iteration limit where DAQPSettings says: read back through ctypes from DAQP's own memory
    ws = DAQPWorkspace.from_buffer(md.work[0])
    settings = DAQPSettings.from_address(ws.settings)
    assert settings.iter_limit == 123 and settings.primal_tol == 1e-6
    assert ws.n == H.shape[0] and ws.m == A.shape[0]
    free_models_nb(fns, md)
    assert md.has_model[0] == 0


def test_daqp_from_compiled_code_is_the_python_backend_bit_for_bit():
    rng = np.random.default_rng(1)
    H, A = _qp(rng)
    A[1] = A[0]              # two rows alike: bounds that exclude each other make an infeasible QP
    n, m = H.shape[0], A.shape[0]
    fns = daqp_functions()
    md = daqp_models(H, A, 1000)
    py = DAQPSolver(MPCSettings(max_iter=1000))
    py.setup(H, A)
    for i in range(3):
        new_model_nb(fns, md, i)
    U = np.empty(n)
    exits = set()
    for k in range(40):      # warm-started from each previous working set, as in a flight
        q = rng.normal(size=n) * 3.0
        l, u = -rng.uniform(0.05, 1.0, m), rng.uniform(0.05, 1.0, m)
        if k % 7 == 3:        # infeasible: A[0] U in [0.5, 1] and in [-1, -0.5]
            l[0], u[0], l[1], u[1] = 0.5, 1.0, -1.0, -0.5
        if k % 11 == 5:       # bounds that cross: DAQP's update refuses them
            l[5], u[5] = 1.0, -1.0
        if k % 5 == 4:        # unbounded rows (DAQP's +-1e30)
            l[2:4], u[2:4] = -np.inf, np.inf
        ok, exitflag, iters, flag = solve_nb(fns, md, 0, q, l, u, U)
        x, ok_py, text, iters_py = py.solve(q, l, u)
        assert (ok, iters) == (ok_py, iters_py)
        assert (flag < 0) == text.startswith("update failed")
        exits.add(exitflag if flag >= 0 else "update failed")
        if ok:
            np.testing.assert_array_equal(U, x)
            # independently of DAQP: the KKT conditions of min 0.5 U'HU + q'U, l <= AU <= u
            lam = md.lam[0]
            r = A @ U
            assert np.all(r >= l - KKT_TOL) and np.all(r <= u + KKT_TOL)
            np.testing.assert_allclose(H @ U + q + A.T @ lam, 0.0, atol=KKT_TOL)
            assert np.all((lam >= -KKT_TOL) | (np.abs(r - l) < KKT_TOL))     # lam < 0 only on a lower bound
            assert np.all((lam <= KKT_TOL) | (np.abs(r - u) < KKT_TOL))      # lam > 0 only on an upper bound
    assert exits == {1, -1, "update failed"}
    free_models_nb(fns, md)


def test_a_solve_at_the_iteration_limit_is_retried_on_a_fresh_workspace_as_in_python():
    rng = np.random.default_rng(2)
    H, A = _qp(rng, n=20, m=60)
    fns = daqp_functions()
    md = daqp_models(H, A, 2)
    py = DAQPSolver(MPCSettings(max_iter=2))
    py.setup(H, A)
    new_model_nb(fns, md, 1)
    U = np.empty(20)
    seen = []
    for _ in range(10):
        q = rng.normal(size=20) * 20.0
        l, u = -rng.uniform(0.01, 0.1, 60), rng.uniform(0.01, 0.1, 60)
        ok, exitflag, iters, _ = solve_nb(fns, md, 1, q, l, u, U)
        x, ok_py, text, iters_py = py.solve(q, l, u)
        seen.append(exitflag)
        assert (ok, iters) == (ok_py, iters_py)
        np.testing.assert_array_equal(U, x)
    assert -4 in seen       # "maximum iterations reached", after the retry
    free_models_nb(fns, md)


def _pair(**kw):
    """A controller with the compiled plan and one with the Python plan, reset."""
    a = make_controller("proposed", PAPER, compiled_plan=True, **kw)
    b = make_controller("proposed", PAPER, compiled_plan=False, **kw)
    for c in (a, b):
        c.reset()
    return a, b


class _Lockstep:
    """Flies ``ref_ctrl`` (the Python plan) in the Python loop and drives ``ctrl``'s compiled
    step and compiled plan with the same measurements, comparing every plan and every command."""

    def __init__(self, ctrl, ref_ctrl):
        self.c, self.r = ctrl, ref_ctrl
        self.name, self.dt, self.plan_period = ref_ctrl.name, ref_ctrl.dt, ref_ctrl.plan_period
        self.step = ctrl.compiled_step()
        self.mb, self.pbuf = measurement_buffers(), plan_buffers(len(self.step.preview))
        self.plans = 0

    def reset(self):
        self.c.reset()
        self.r.reset()

    def plan(self, t, meas, reference):
        self.r.plan(t, meas, reference)
        mb = self.mb
        mb.p_W[:], mb.v_W[:], mb.a_W[:], mb.R_WB[:], mb.w_B[:] = meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B
        mb.valid[:] = meas.valid
        self.pbuf.ref_positions[:] = reference.positions(t + self.step.preview)
        code = mpc_plan(t, mb, self.pbuf, self.step.plan_consts, self.step.plan_state)
        assert code == KERNEL_OK
        s = self.c.state
        np.testing.assert_array_equal(s.plan_snaps, self.r.plan_.snaps)
        np.testing.assert_array_equal(s.plan_states, self.r.plan_.states())
        np.testing.assert_array_equal(self.step.plan_state.mpc.limits, self.r.plan_.snap_limits)   # Eq. (19)'s box
        assert s.info[0] == (self.r.plan_.status == "solved") and s.info[2] == self.r.mpc.n_failures
        self.plans += 1

    def update(self, t, meas, reference):
        cmd = self.r.update(t, meas, reference)
        mine = run_compiled_step(self.step, t, meas, reference)
        np.testing.assert_array_equal(mine.rpm, cmd.rpm)
        return cmd


@pytest.mark.parametrize("overrides", [{}, {"max_iter": 3}, {"snap_box": "staged"}])
def test_the_compiled_plan_is_the_python_plan_plan_by_plan(overrides):
    a, b = _pair(mpc_overrides=overrides)
    runner = _Lockstep(a, b)
    ref = AggressiveReference()
    res = simulate(PAPER, runner, ref, make_state(np.array([1.0, -0.5, 0.3]), vehicle=PAPER),
                   SimConfig(t_final=1.5, fast_loop=False))
    assert res.status == "ok" and runner.plans == 31
    if "max_iter" in overrides:     # the iteration limit: failed solves, relaxed boxes and fallbacks on both sides
        assert b.mpc.n_failures > 0


@pytest.mark.parametrize("name, overrides", [("proposed", {}), ("proposed", {"max_iter": 1}),
                                             ("proposed", {"snap_box": "staged"}),
                                             ("proposed", {"snap_box": "isotropic", "shortcut": False}),
                                             ("mpc-pid", {}), ("proposed-dob", {})])
def test_a_compiled_loop_flight_with_the_compiled_plan_equals_the_python_plans(name, overrides):
    logs = []
    # proposed-dob: a force from 0.5 s on, so that its observer's offset moves the MPC's bounds
    dist = Disturbance(force_W=ForceWindow((3.0, -2.0, 1.0), 0.5, 5.0)) if name == "proposed-dob" else None
    for compiled_plan in (True, False):
        ctrl = make_controller(name, PAPER, compiled_plan=compiled_plan, mpc_overrides=overrides)
        res = simulate(PAPER, ctrl, AggressiveReference(), make_state(np.array([1.5, -1.0, 0.5]), vehicle=PAPER),
                       SimConfig(t_final=2.0), **({} if dist is None else {"disturbance": dist}))
        assert res.status == "ok"
        logs.append((res.log.data, ctrl.mpc.n_solves, ctrl.mpc.n_failures, ctrl.plan_.t0))
        if compiled_plan:
            assert ctrl.compiled_step().plan_kernel is not None
    (la, *ia), (lb, *ib) = logs
    np.testing.assert_array_equal(la[:, OTHERS], lb[:, OTHERS])
    assert ia == ib and ia[0] == 41
    if "max_iter" in overrides:
        assert ia[1] > 0


def test_a_reset_controller_with_the_compiled_plan_flies_as_a_fresh_one():
    ctrl = make_controller("proposed", PAPER)
    runs = [simulate(PAPER, c, AggressiveReference(), make_state(np.array([1.0, 0.0, 0.0]), vehicle=PAPER),
                     SimConfig(t_final=1.0), ) for c in (ctrl, ctrl, make_controller("proposed", PAPER))]
    for r in runs[1:]:
        np.testing.assert_array_equal(r.log.data[:, OTHERS], runs[0].log.data[:, OTHERS])


def test_a_non_finite_mpc_input_stops_the_compiled_plan_with_the_python_plans_status():
    a, b = _pair()
    step = a.compiled_step()
    ref = AggressiveReference()
    mb, pbuf = measurement_buffers(), plan_buffers(len(step.preview))
    pbuf.ref_positions[:] = ref.positions(0.1 + step.preview)
    pbuf.ref_positions[7, 1] = np.nan
    code = mpc_plan(0.1, mb, pbuf, step.plan_consts, step.plan_state)
    assert code == PLAN_NONFINITE_BASE + 4
    with pytest.raises(FloatingPointError) as e:
        b.mpc.solve(0.1, mb.p_W, mb.v_W, mb.a_W, np.zeros(3), pbuf.ref_positions, b.motors.rpm, b.motors.rate)
    assert kernel_status(code, 0.1, np.nan) == f"controller stopped at t=0.100 s: {e.value}"


def test_only_a_plan_the_compiled_kernel_covers_is_handed_to_the_loop():
    assert make_controller("proposed", PAPER).compiled_step().plan_kernel is not None
    assert make_controller("proposed-tuned", PAPER).compiled_step().plan_kernel is not None
    assert make_controller("mpc-pid", PAPER).compiled_step().plan_kernel is not None
    assert make_controller("proposed-dob", PAPER).compiled_step().plan_kernel is not None
    assert make_controller("robust", PAPER).compiled_step().plan_kernel is not None
    assert make_controller("robust", PAPER, compiled_plan=False).compiled_step().plan_kernel is None
    assert make_controller("proposed", PAPER, compiled_plan=False).compiled_step().plan_kernel is None
    osqp = make_controller("proposed", PAPER, mpc_overrides={"solver": "osqp"})
    assert osqp.compiled_step().plan_kernel is None and osqp.compiled_step().plan is not None
    assert make_controller("proposed", PAPER, mpc_overrides={"box": "adaptive"}).compiled_step().plan_kernel is None
    # the feed-forward cost reads the reference's derivatives, which only robust's plan hands it
    assert make_controller("proposed", PAPER, mpc_overrides={"cost": "reference"}).compiled_step().plan_kernel is None
    assert make_controller("proposed", PAPER, mpc_overrides={"box": "ball"}).compiled_step().plan_kernel is not None



def test_copied_workspaces_are_their_own_and_set_up_afresh():
    import copy
    rng = np.random.default_rng(3)
    H, A = _qp(rng)
    fns = daqp_functions()
    md = daqp_models(H, A, 100)
    new_model_nb(fns, md, 0)
    twin = copy.deepcopy(md)
    assert twin.has_model[0] == 0 and twin.work.ctypes.data != md.work.ctypes.data
    new_model_nb(fns, twin, 0)
    q, l, u = rng.normal(size=12), -np.ones(30), np.ones(30)
    U, V = np.empty(12), np.empty(12)
    assert solve_nb(fns, md, 0, q, l, u, U)[0] and solve_nb(fns, twin, 0, q, l, u, V)[0]
    np.testing.assert_array_equal(U, V)
    del md
    assert solve_nb(fns, twin, 0, q, l, u, V)[0]
    np.testing.assert_array_equal(U, V)


# --- robust: the estimator's prediction, the reference window, the shaper and the thrust ball ------------

def _robust_flight(scenario, compiled_plan, t_final, faults=(), reference=None, x0=None):
    """``robust`` on ``scenario`` (its settings, noise, force and torque noise; ``reference`` and
    ``x0`` replace its own) for ``t_final`` s in the compiled loop: (result, controller)."""
    from quadmpc.faults import parse_faults
    from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state
    sc = SCENARIOS[scenario]
    ref = sc.make_reference() if reference is None else reference
    x0 = _initial_state(sc, PAPER, ref) if x0 is None else x0
    ctrl = make_controller("robust", PAPER, mpc_overrides=sc.mpc_overrides, compiled_plan=compiled_plan)
    res = simulate(PAPER, ctrl, ref, x0, SimConfig(t_final=t_final), noise=sc.noise, seed=0,
                   disturbance=_disturbance(sc, PAPER, ref, 0), faults=parse_faults(list(faults)))
    return res, ctrl


def _assert_robust_flights_equal(a, b):
    """Two ``robust`` flights (result, controller) equal bit for bit: the log (the solve's wall time
    aside), the status, the MPC's counters and last plan, and the state the shaper hands back."""
    (ra, ca), (rb, cb) = a, b
    assert ra.status == rb.status
    np.testing.assert_array_equal(ra.log.data[:, OTHERS], rb.log.data[:, OTHERS])
    assert (ca.mpc.n_solves, ca.mpc.n_failures) == (cb.mpc.n_solves, cb.mpc.n_failures)
    assert ca.plan_.t0 == cb.plan_.t0
    np.testing.assert_array_equal(ca.plan_.snaps, cb.plan_.snaps)
    np.testing.assert_array_equal(ca.mpc._u_ref_prev, cb.mpc._u_ref_prev)
    sa, sb = ca.shaper, cb.shaper
    assert (sa.engaged_at, sa.joined_at, sa.catching_up, sa._t) == (sb.engaged_at, sb.joined_at, sb.catching_up, sb._t)
    if sb._x is not None:
        np.testing.assert_array_equal(sa._x, sb._x)
    assert sa.mpc.n_solves == sb.mpc.n_solves
    np.testing.assert_array_equal(ca.estimator.state.p, cb.estimator.state.p)


@pytest.mark.parametrize("scenario, t_final, faults", [
    ("aggressive", 2.0, ()),
    ("aggressive-disturbed", 2.0, ("velocity:off@0.2-0.5", "motor3:weak@0.6")),
    ("acrobatic", 2.5, ()),
])
def test_robust_flies_the_compiled_plan_as_its_python_plan_bit_for_bit(scenario, t_final, faults):
    """The same compiled pieces and the same DAQP calls in the same order: the estimator's
    prediction, the shifted reference window, the shaper (started on the reference once it is in
    the thrust ball), the feed-forward cost with the estimated offset and thrust scale, the thrust
    ball's coupled QP (the acrobatic loop leaves the per-axis plan's half-spaces from 1.3 s on)."""
    fast = _robust_flight(scenario, True, t_final, faults)
    slow = _robust_flight(scenario, False, t_final, faults)
    assert fast[1].compiled_step().plan_kernel is not None and slow[1].compiled_step().plan_kernel is None
    assert fast[0].status == "ok"
    _assert_robust_flights_equal(fast, slow)
    if scenario == "acrobatic":     # the coupled QP ran in both: its one-shot buffers hold a solution
        assert np.any(fast[1].compiled_step().plan_state.mpc.ball.qp.x != 0.0)
        assert np.any(slow[1].mpc._ball_w.qp.x != 0.0)
        assert fast[1].shaper.engaged_at is not None


def test_robust_at_rest_on_a_moving_reference_catches_up_in_the_compiled_plan_as_in_python():
    """At rest on the first point of a circle at 6.8 m/s: the shaper's catch-up MPC starts from the
    vehicle and joins the reference (at 3.15 s in tests/test_robust_start.py; here within 3.5 s)."""
    from quadmpc.references import HelixReference
    ref = HelixReference(radius=1.0, omega=6.8, climb=0.0, yaw_rate=0.0, z0=1.0)
    x0 = make_state(p=(1.0, 0.0, 1.0), vehicle=PAPER)
    fast = _robust_flight("aggressive", True, 3.5, reference=ref, x0=x0)
    slow = _robust_flight("aggressive", False, 3.5, reference=ref, x0=x0)
    _assert_robust_flights_equal(fast, slow)
    assert fast[1].shaper.joined_at is not None and fast[1].shaper.engaged_at is not None


def test_a_reset_robust_with_the_compiled_plan_flies_as_a_fresh_one():
    ctrl = make_controller("robust", PAPER)
    x0 = make_state(np.array([1.0, 0.0, 0.0]), vehicle=PAPER)
    runs = [simulate(PAPER, c, AggressiveReference(), x0, SimConfig(t_final=1.0))
            for c in (ctrl, ctrl, make_controller("robust", PAPER))]
    for r in runs[1:]:
        np.testing.assert_array_equal(r.log.data[:, OTHERS], runs[0].log.data[:, OTHERS])
    # the Python plan continues from what the compiled flight handed back
    assert ctrl.plan_ is not None and ctrl.mpc.n_solves == 21 and ctrl.shaper.engaged_at == 0.0


def test_a_non_finite_reference_derivative_stops_robusts_compiled_plan_with_the_python_plans_status():
    from quadmpc.control.robust import _derivatives, robust_plan
    a = make_controller("robust", PAPER)
    a.reset()
    step = a.compiled_step()
    mb = measurement_buffers()
    pbuf = plan_buffers(len(step.preview), len(step.derivative_preview))
    D = _derivatives(AggressiveReference(), 0.1 + step.derivative_preview)
    D[3, 7, 1] = np.nan    # a jerk: only the feed-forward cost reads it
    pbuf.ref_derivatives[:] = D
    code = robust_plan(0.1, mb, pbuf, step.plan_consts, step.plan_state)
    assert code == PLAN_NONFINITE_BASE + 7
    with pytest.raises(FloatingPointError) as e:
        a.mpc.solve(0.1, mb.p_W, mb.v_W, mb.a_W, np.zeros(3), D[0, 1:], a.motors.rpm, a.motors.rate,
                    ref_derivatives=D)
    assert kernel_status(code, 0.1, np.nan) == f"controller stopped at t=0.100 s: {e.value}"


COUPLED_TOL = 1e-7
"""Relative (to the largest snap) agreement of the compiled coupled QP and the numpy one. Their rows
differ at most by the order of the sums in the free responses (left to right against numpy's BLAS
products): a few units of round-off, ~1e-15 relative; DAQP's solution on the same active set carries
that through the coupled QP's KKT system, times its condition number. 1e-7 leaves room for a
condition number of 1e8. Measured 2026-12-20: 0.0 in both cases (this BLAS summed in the same order)."""


@pytest.mark.parametrize("scenario, t, scale, extra", [("acrobatic", 2.0, 0.8, {}),
                                                     ("lemniscate", 3.0, 1.05, {"max_tilt": 30.0})])
def test_the_compiled_coupled_qp_solves_the_numpy_coupled_qp(scenario, t, scale, extra):
    """thrust_ball_nb's rows and solve against the readable forms (half_space_rows, thrust_rate_rows,
    tilt_rows, solve_coupled with daqp.solve), with an offset and a thrust scale, on a per-axis plan
    that leaves the ball; at the solution the half-spaces and the thrust-rate rows bind (the loop's
    bottom with 0.8 of the thrust: 5 and 2 of them), or the tilt rows (19 of 25)."""
    from quadmpc.control.mpc import LinearMPC
    from quadmpc.control.mpc._kernel import qp_axis
    from quadmpc.control.mpc.ball import (half_space_rows, predicted_directions, solve_coupled, thrust_ball_nb,
                                          thrust_rate_rows, tilt_rows)
    from quadmpc.control.mpc.constraints import snap_bound
    from quadmpc.control.robust import robust_mpc_settings
    from quadmpc.scenarios import SCENARIOS
    from quadmpc.vehicle import G
    sc = SCENARIOS[scenario]
    mpc = LinearMPC(PAPER, robust_mpc_settings(PAPER, overrides={**sc.mpc_overrides, **extra}))
    st, N = mpc.settings, mpc.settings.N
    D = sc.make_reference().sample_many(t + st.Ts * np.arange(N + 1))[0]
    x = np.ascontiguousarray(np.stack([D[0, 0], D[1, 0], D[2, 0], D[3, 0]], axis=1))
    ref = np.ascontiguousarray(D[0, 1:])
    vec, d, _ = mpc._cost_inputs(ref, D)
    rpm, rate = np.full(4, PAPER.hover_rpm * 1.6), np.zeros(4)
    S, _, _ = snap_bound(PAPER, rpm, rate)
    lo, hi, S_stage = mpc.stage_bounds(ref, S)
    off, gz = np.array([0.3, -0.2, 0.1]), np.array([0.0, 0.0, G])
    lo, hi, S_stage = (lo + gz) * scale - gz + off, (hi + gz) * scale - gz + off, S_stage * scale
    Tm, mass = scale * st.thrust_fraction * PAPER.thrust_max / PAPER.mass, PAPER.mass / scale
    dirs, mags = predicted_directions(ref, None, st.Ts, G, off, magnitudes=True)
    A, b = half_space_rows(dirs, mpc._Pa, mpc._Ma, x, G, off, Tm)
    Aj, lj, uj = thrust_rate_rows(dirs, mags, mpc._Pj, mpc._Mj, x, PAPER, st.thrust_rate_share, mass)
    rows, up, low = [A, Aj], [b, uj], [np.full(N, -np.inf), lj]
    tilted = st.max_tilt < 90.0 and not st.inverted
    assert tilted == ("max_tilt" in extra)
    if tilted:
        At, bt = tilt_rows(ref, None, st.Ts, G, off, mpc._Pa, mpc._Ma, x, np.tan(np.radians(st.max_tilt)))
        rows, up, low = rows + [At], up + [bt], low + [np.full(N, -np.inf)]
    n_rows = mpc.constraint_matrix.shape[0]
    q, l, u = np.empty((3, N)), np.empty((3, n_rows)), np.empty((3, n_rows))
    for i in range(3):
        qp_axis(i, x, vec, d, mpc._q_ref, mpc._q_x, mpc._q_u, mpc._Ma, lo, hi, S_stage, q[i], l[i], u[i], mpc._Mj,
                mpc._no_jerk)
    want, ok_np, _ = solve_coupled(mpc.hessian, q, mpc.constraint_matrix, l, u, np.vstack(rows), np.concatenate(up),
                                   st.max_iter, np.concatenate(low))
    u_ref = (D[3, 1:] - D[3, :-1]) / st.Ts
    snaps = np.ascontiguousarray(3.0 * u_ref + 50.0)     # a per-axis plan far outside the ball
    before = snaps.copy()
    ok, flag = thrust_ball_nb(mpc._ball_k, mpc._ball_w, daqp_functions(), snaps, x, ref, off, vec, d, mpc._q_ref,
                              mpc._q_x, np.ascontiguousarray(mpc._q_u), mpc._Pa, mpc._Ma, mpc._Pj, mpc._Mj, lo, hi,
                              S_stage, mpc._no_jerk, mpc._no_states, False, mpc.A, mpc._B_flat, scale)
    assert ok and ok_np and flag == 1
    assert not np.array_equal(snaps, before)    # the coupled QP replaced the plan
    U = np.concatenate([want[:, 0], want[:, 1], want[:, 2]])
    binding = [int(np.sum(np.abs(R @ U - bound) < 1e-6 * Tm)) for R, bound in zip(rows, up)]
    assert (binding[0] > 0 and binding[1] > 0) if not tilted else binding[2] > 0, binding
    np.testing.assert_allclose(snaps, want, rtol=0, atol=COUPLED_TOL * np.abs(want).max())


def test_the_tabulated_references_derivatives_are_its_samples_bit_for_bit():
    """TabulatedReference.derivatives, what the loop previews for a compiled plan, against sample(t)
    one time at a time: the table on the grid, the wrapped reference off it (past its end, between
    grid points, just off a grid point)."""
    from quadmpc.references import TabulatedReference
    tab = TabulatedReference(AggressiveReference(), 0.0, 0.005, 201)
    ts = np.concatenate([0.05 * np.arange(30), 0.7 + 0.05 * np.arange(26), [0.0025, 0.3 + 1e-7, 2.0 - 1e-12]])
    got = tab.derivatives(ts)
    for i, t in enumerate(ts):
        s = tab.sample(float(t))
        np.testing.assert_array_equal(got[:, i], np.stack([s.p, s.v, s.a, s.j, s.s]))
    x = ts / 0.005
    on = (np.abs(x - np.rint(x)) < 1e-9) & (np.rint(x) < 201)
    assert on.any() and (~on).any()     # both kinds of time were asked


def test_copied_one_shot_buffers_are_their_own():
    """A copy (deepcopy, pickle) of the coupled QP's buffers points at its own arrays, with the same
    sizes and settings, and solves as the original."""
    import copy
    import pickle

    from quadmpc.control.mpc.daqp_c import DAQPProblem, DAQPResult, daqp_one_shot, quadprog_nb
    rng = np.random.default_rng(5)
    b = daqp_one_shot(6, 10, 6, 77)
    for twin in (copy.deepcopy(b), pickle.loads(pickle.dumps(b))):
        assert twin._sizes() == (6, 10, 6, 77)
        qp = DAQPProblem.from_buffer(twin.qp)
        assert qp.H == twin.H.ctypes.data and qp.bupper == twin.bupper.ctypes.data
        assert DAQPResult.from_buffer(twin.res).x == twin.x.ctypes.data
        L = rng.normal(size=(6, 6))
        for o in (b, twin):
            o.H[:] = L @ L.T + np.eye(6)
            o.f[:] = np.arange(6.0)
            o.A[:4] = np.ones((4, 6))
            o.bupper[:], o.blower[:] = 1.0, -1.0
        assert quadprog_nb(daqp_functions(), b, 10) == quadprog_nb(daqp_functions(), twin, 10) == 1
        np.testing.assert_array_equal(b.x, twin.x)
