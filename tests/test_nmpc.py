"""The NMPC peers (quadmpc.control.nmpc) against independent checks.

* the shooting map against quadmpc.plant.state_derivative integrated by scipy, and its RK4 order;
* the Gauss-Newton RTI iterate, repeated at a fixed initial state, against IPOPT's converged solution;
* the KKT conditions of that solution, with the gradient and the shooting gaps by central finite
  differences of a numpy model (the plant's derivative, RK4 in numpy), not CasADi's derivatives;
* a QP that fails is counted, and the flight goes on with the previous plan;
* a short step flight stays ok, and the registry does not import CasADi.
"""
import importlib.util
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("casadi") is None,
                                reason="CasADi is the nmpc extra: pip install 'quadmpc[nmpc]'")

from quadmpc.plant import make_state, state_derivative  # noqa: E402
from quadmpc.references.base import Reference, ReferenceSample  # noqa: E402
from quadmpc.references.closed_form import AggressiveReference  # noqa: E402
from quadmpc.so3 import exp_so3, rot_to_quat  # noqa: E402
from quadmpc.vehicle import PAPER  # noqa: E402

NX, NU = 17, 4


@dataclass(frozen=True)
class Hover(Reference):
    """Hold ``p`` (m) with yaw 0."""

    p: tuple = (0.0, 0.0, 1.0)

    def sample(self, t):
        z = np.zeros(3)
        return ReferenceSample(float(t), np.array(self.p, float), z, z.copy(), z.copy(), z.copy(), 0.0, 0.0, 0.0)

    def positions(self, ts):
        return np.tile(np.array(self.p, float), (np.size(ts), 1))

    def yaws(self, ts):
        return np.zeros(np.size(ts))


def _planner(**kw):
    from quadmpc.control.nmpc import NMPCPlanner, NMPCSettings
    kw.setdefault("codegen", False)
    return NMPCPlanner(PAPER, NMPCSettings(**kw))


def test_the_generated_code_computes_the_virtual_machines_qp(tmp_path, monkeypatch):
    """The QP's data from the compiled C code and from CasADi's virtual machine: the same
    expression graph in the same order of operations, so equal to a few ulp (1e-12 relative)."""
    monkeypatch.setenv("QUADMPC_CACHE", str(tmp_path))
    gen, vm = _planner(N=2, horizon=0.1, codegen=True), _planner(N=2, horizon=0.1)
    assert list((tmp_path / "nmpc").glob("*.so")), "no library was built"
    rng = np.random.default_rng(0)
    w, p = rng.uniform(0.2, 1.0, gen.nz), rng.uniform(0.2, 1.0, gen.qp.size1_in(1))
    for a, b in zip(gen.qp(w, p), vm.qp(w, p)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b)))


def _scaled(x, w_max):
    """A plant state (rpm) as the NMPC's (rotor speeds / omega_max)."""
    x = np.array(x, float)
    x[13:17] /= w_max
    return x


def _plant_rk4(x, u, h, w_max, steps=1):
    """The NMPC's shooting map written with the plant's derivative (numpy), in the NMPC's units."""
    xr = np.array(x, float)
    xr[13:17] *= w_max
    cmd = np.asarray(u, float) * w_max
    f = lambda y: state_derivative(0.0, y, cmd, PAPER)   # noqa: E731
    dt = h / steps
    for _ in range(steps):
        k1 = f(xr)
        k2 = f(xr + 0.5 * dt * k1)
        k3 = f(xr + 0.5 * dt * k2)
        k4 = f(xr + dt * k3)
        xr = xr + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    xr[13:17] /= w_max
    return xr


def _tilted_state(w_max):
    R = exp_so3(np.array([0.3, -0.2, 0.5]))
    x = make_state(p=(0.1, -0.2, 1.0), v=(1.0, -0.5, 0.3), q=rot_to_quat(R), w=(1.5, -2.0, 0.7),
                   rpm=(15000.0, 17000.0, 16000.0, 18000.0))
    return _scaled(x, w_max)


def test_the_shooting_map_is_rk4_of_the_plant_model():
    """Against scipy's DOP853 (rtol 1e-12) on the plant's derivative: one RK4 step of h = 50 ms
    has a local error C h^5; 8 steps bring it to C h^5 / 8^4 (4e-4 of it), and halving the step
    divides it by 2^4 (two steps of h/2: 2 C (h/2)^5), so the ratio of the one-step and
    two-step errors lies within [8, 32] for a smooth right-hand side."""
    from scipy.integrate import solve_ivp
    coarse, halves, fine = _planner(N=2, horizon=0.1), _planner(N=2, horizon=0.1, rk4_steps=2), \
        _planner(N=2, horizon=0.1, rk4_steps=8)
    w_max = coarse.w_max
    x = _tilted_state(w_max)
    u = np.array([0.30, 0.45, 0.40, 0.35])
    theta = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    xr = np.array(x)
    xr[13:17] *= w_max
    exact = solve_ivp(lambda t, y: state_derivative(t, y, u * w_max, PAPER), (0.0, 0.05), xr, method="DOP853",
                      rtol=1e-12, atol=1e-12).y[:, -1]
    exact[13:17] /= w_max
    errs = [np.max(np.abs(np.asarray(p.F(x, u, theta)).ravel() - exact)) for p in (coarse, halves, fine)]
    assert 8.0 <= errs[0] / errs[1] <= 32.0, errs
    assert errs[2] <= errs[0] / 8 ** 4 * 4.0, errs
    # and the same arithmetic as RK4 on the plant's derivative, to round-off
    np.testing.assert_allclose(np.asarray(coarse.F(x, u, theta)).ravel(), _plant_rk4(x, u, 0.05, w_max),
                               rtol=0, atol=1e-12)


def test_the_model_parameters_enter_as_a_force_a_thrust_scale_and_a_torque():
    """theta = (b, k_T, alpha_d): over one short step (h = 1 ms, first order in h) the velocity
    moves by h b more and the rates by h alpha_d more; k_T scales the thrust acceleration."""
    p = _planner(N=2, horizon=0.1)
    x = _tilted_state(p.w_max)
    u = x[13:17].copy()
    base = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    f0 = np.asarray(p.f(x, u, base)).ravel()
    b, ad = np.array([0.5, -1.0, 2.0]), np.array([3.0, -1.0, 0.5])
    f1 = np.asarray(p.f(x, u, np.concatenate([b, [1.2], ad]))).ravel()
    R = np.array(exp_so3(np.array([0.3, -0.2, 0.5])))
    T = float(PAPER.mixer[3] @ (u * p.w_max) ** 2)
    np.testing.assert_allclose(f1[3:6] - f0[3:6], b + 0.2 * T * R[:, 2] / PAPER.mass, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f1[10:13] - f0[10:13], ad, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f0, _plant_derivative_scaled(x, u, p.w_max), rtol=1e-12, atol=1e-12)


def _plant_derivative_scaled(x, u, w_max):
    xr = np.array(x, float)
    xr[13:17] *= w_max
    d = state_derivative(0.0, xr, np.asarray(u) * w_max, PAPER)
    d[13:17] /= w_max
    return d


def _problem(offset=0.3):
    """The controller's reference nodes on Eq. (45) at t = 1 s and an initial state off them."""
    from quadmpc.control.nmpc import NMPCController, NMPCSettings
    ctrl = NMPCController(PAPER, settings=NMPCSettings(converged=True, ipopt_tol=1e-12))
    ctrl._reference = AggressiveReference()
    refs = ctrl._reference_nodes(1.0)
    x0 = np.concatenate([refs[0, :13], np.sqrt(refs[0, 13:17] / PAPER.mixer[3]) / PAPER.omega_max])
    x0[0:3] += offset
    x0[3:6] -= offset
    theta = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    return ctrl.mpc, x0, refs, theta


@pytest.fixture(scope="module")
def converged():
    mpc, x0, refs, theta = _problem()
    mpc.initial_guess(x0, refs)
    assert mpc.converged_solve(x0, refs, theta), mpc.last_status
    return mpc, x0, refs, theta, mpc.X.copy(), mpc.U.copy(), mpc.lam_g.copy(), mpc.lam_x.copy()


RTI_TOL = 1e-6
"""Scaled units (m, m/s, quaternion, rad/s, rotor speed / omega_max): a fixed point of the full
Gauss-Newton step is a KKT point of the NLP (the QP's step is zero exactly where the NLP's
first-order conditions hold), so after the iteration has converged (last step below 1e-10) the
iterate and IPOPT's solution (tol 1e-12) differ by the two solvers' tolerances times the KKT
system's condition number: measured 4e-11 (2026-12-20)."""


def test_rti_iterations_at_a_fixed_state_reach_ipopts_solution(converged):
    mpc, x0, refs, theta, X, U, _, _ = converged
    mpc.initial_guess(x0, refs)
    steps = []
    for _ in range(40):
        before = mpc.pack(mpc.X, mpc.U)
        assert mpc.rti_step(x0, refs, theta), mpc.last_status
        steps.append(np.max(np.abs(mpc.pack(mpc.X, mpc.U) - before)))
    assert steps[0] > 1e-2 and steps[-1] < 1e-10, steps
    print(f"RTI vs IPOPT: X {np.max(np.abs(mpc.X - X)):.3g}, U {np.max(np.abs(mpc.U - U)):.3g}, steps {steps[:3]} ... "
          f"{steps[-1]:.3g}")
    assert np.max(np.abs(mpc.X - X)) < RTI_TOL and np.max(np.abs(mpc.U - U)) < RTI_TOL
    # one RTI step from the reference is not the solution: it is what RTI gives away per plan
    mpc.initial_guess(x0, refs)
    mpc.rti_step(x0, refs, theta)
    print(f"one RTI step from the reference: U off by {np.max(np.abs(mpc.U - U)):.3g}")
    assert np.max(np.abs(mpc.U - U)) > 100 * RTI_TOL


def _numpy_cost(mpc, X, U, refs):
    """The cost of the module docstring in numpy, from its definition."""
    st = mpc.settings
    kf = PAPER.mixer[3]
    J = 0.0
    for k in range(mpc.N + 1):
        x, r = X[k], refs[k]
        a, b, c, d = r[6], r[7:10], x[6], x[7:10]
        qe = a * d - c * b - np.cross(b, d)
        e = np.concatenate([x[0:3] - r[0:3], x[3:6] - r[3:6], qe, x[10:13] - r[10:13]])
        wts = np.concatenate([st.Q_p, [st.Q_v] * 3, st.Q_q, [st.Q_w] * 3])
        J += 0.5 * np.sum(wts * e * e)
        if k < mpc.N:
            f = kf * (U[k] * mpc.w_max) ** 2
            J += 0.5 * st.R * np.sum((f - r[13:17]) ** 2)
    return J


def _numpy_gaps(mpc, X, U):
    return np.concatenate([_plant_rk4(X[k], U[k], mpc.h, mpc.w_max) - X[k + 1] for k in range(mpc.N)])


def test_the_converged_solution_satisfies_the_kkt_conditions(converged):
    """Stationarity of the Lagrangian, grad J + dG^T lam_g + lam_x = 0 on the free variables (x_0
    is fixed; its multipliers take the rest), with grad J and dG by central differences (step
    1e-6: truncation h^2 |f'''| / 6 and round-off eps |f| / h, both below 1e-8 relative here);
    the shooting gaps (numpy RK4) below 1e-9; the rotor commands within their limits."""
    mpc, x0, refs, theta, X, U, lam_g, lam_x = converged
    w = mpc.pack(X, U)
    fx = lambda z: _numpy_cost(mpc, *mpc.unpack(z), refs)   # noqa: E731
    gx = lambda z: _numpy_gaps(mpc, *mpc.unpack(z))          # noqa: E731
    gaps = gx(w)
    assert np.max(np.abs(gaps)) < 1e-9, np.max(np.abs(gaps))
    assert np.all(U >= mpc.u_lo - 1e-9) and np.all(U <= mpc.u_hi + 1e-9)
    eps = 1e-6
    grad = np.empty(w.size)
    lag = np.empty(w.size)
    per = NX + NU
    for i in range(w.size):
        e = np.zeros(w.size)
        e[i] = eps
        grad[i] = (fx(w + e) - fx(w - e)) / (2 * eps)
        k = i // per   # w_i is in stage k: it moves the gaps k - 1 (through x_k) and k
        dg = 0.0
        for j in (k - 1, k):
            if 0 <= j < mpc.N:
                Xp, Up = mpc.unpack(w + e)
                Xm, Um = mpc.unpack(w - e)
                gp = _plant_rk4(Xp[j], Up[j], mpc.h, mpc.w_max) - Xp[j + 1]
                gm = _plant_rk4(Xm[j], Um[j], mpc.h, mpc.w_max) - Xm[j + 1]
                dg += (gp - gm) @ lam_g[NX * j: NX * (j + 1)] / (2 * eps)
        lag[i] = grad[i] + dg
    free = np.ones(w.size, bool)
    free[:NX] = False
    residual = lag + lam_x
    scale = max(1.0, np.max(np.abs(grad)))
    print(f"KKT: stationarity {np.max(np.abs(residual[free])):.3g} of scale {scale:.3g}, gaps {np.max(np.abs(gaps)):.3g}")
    assert np.max(np.abs(residual[free])) < 1e-6 * scale, (np.max(np.abs(residual[free])), scale)
    assert np.max(np.abs(grad[free])) > 1e-3 * scale   # the multipliers carry something


def test_a_failed_qp_is_counted_and_the_flight_flies_the_previous_plan(monkeypatch):
    from quadmpc.control.registry import make_controller
    from quadmpc.sim import SimConfig, simulate
    ctrl = make_controller("nmpc", PAPER)
    ref = Hover()
    x0 = make_state(p=(0.0, 0.0, 1.0), vehicle=PAPER)
    real = ctrl.mpc.rti_step
    calls = []

    def failing(*a):
        calls.append(1)
        if len(calls) in (12, 13, 14):   # three plans in a row (the first plan's 10 iterations before)
            ctrl.mpc.n_solves += 1
            ctrl.mpc.n_failures += 1
            return False
        return real(*a)
    monkeypatch.setattr(ctrl.mpc, "rti_step", failing)
    res = simulate(PAPER, ctrl, ref, x0, SimConfig(t_final=0.5))
    assert res.status == "ok" and len(calls) > 14
    fails = res.log["mpc_failures"]
    assert fails[-1] == 3 and fails[0] == 0
    assert not np.all(res.log["solver_ok"])
    assert np.all(np.isfinite(res.log["solve_ms"][1:]))


def test_a_step_flight_stays_ok_and_settles():
    """A 0.5 m step (x) and 0.3 m (z) from hover: within 2 cm after 1.5 s (the horizon is 1 s),
    no solver failure; nmpc-offset the same."""
    from quadmpc.control.registry import make_controller
    from quadmpc.sim import SimConfig, simulate
    ref = Hover()
    x0 = make_state(p=(-0.5, 0.0, 0.7), vehicle=PAPER)
    for name in ("nmpc", "nmpc-offset"):
        ctrl = make_controller(name, PAPER)
        res = simulate(PAPER, ctrl, ref, x0, SimConfig(t_final=2.0))
        assert res.status == "ok", (name, res.status)
        err = np.linalg.norm(res.log.position() - np.array(ref.p), axis=1)
        late = err[res.log.t >= 1.5]
        assert err[0] > 0.5 and np.max(late) < 0.02, (name, np.max(late))
        assert res.log["mpc_failures"][-1] == 0


def test_the_registry_does_not_import_casadi():
    code = ("import sys, quadmpc.control.registry as r\n"
            "assert 'nmpc' in r.CONTROLLER_NAMES and 'casadi' not in sys.modules, 'casadi imported'")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr


def test_unknown_settings_are_refused_with_their_name():
    from quadmpc.control.nmpc import NMPCSettings
    with pytest.raises(ValueError, match="unknown setting 'Qp'"):
        NMPCSettings().replace(Qp=1.0)
    with pytest.raises(ValueError, match="nmpc N: expected an integer"):
        NMPCSettings(N=0)
    with pytest.raises(ValueError, match="plan_period"):
        from quadmpc.control.nmpc import NMPCController
        NMPCController(PAPER, settings=NMPCSettings(plan_period=0.007))


def test_a_non_finite_warm_start_is_a_counted_failure_and_the_plan_restarts_from_the_reference():
    from quadmpc.control.registry import make_controller
    from quadmpc.interfaces import Measurement
    ctrl = make_controller("nmpc", PAPER)
    ctrl.reset()
    ref = Hover()
    m = Measurement(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
    ctrl.plan(0.0, m, ref)
    ctrl.update(0.0, m, ref)
    assert ctrl.mpc.n_failures == 0
    ctrl.mpc.X[5, 2] = np.nan                      # a warm start gone non-finite
    m2 = Measurement(ctrl.plan_period, m.p_W, m.v_W, m.a_W, m.R_WB, m.w_B)
    ctrl.plan(m2.t, m2, ref)
    assert ctrl.mpc.n_failures == 1 and ctrl.mpc.last_status == "non-finite linearisation"
    assert np.all(np.isfinite(ctrl.mpc.X)) and np.all(np.isfinite(ctrl.mpc.U))
    assert ctrl.update(m2.t, m2, ref).mpc_failures == 1


def test_without_casadi_the_cli_says_which_extra_in_one_line_and_exits_2():
    code = ("import sys\nsys.modules['casadi'] = None\nfrom quadmpc.cli import main\n"
            "sys.exit(main(['run', 'lemniscate', '--controller', 'nmpc', '--quiet']))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "pip install 'quadmpc[nmpc]'" in done.stderr, done.stderr


def test_fast_motors_are_taken_at_their_commands():
    """k_m = 200 1/s (RotorPy's Hummingbird) over h = 50 ms: k_m h = 10, where RK4 on the motor
    lag is unstable (bound 2.79). The model then takes the rotor speeds equal to the commands: the
    derivative is the plant's with the speeds set to u, and the next state holds u."""
    from dataclasses import replace

    from quadmpc.control.nmpc import NMPCPlanner, NMPCSettings
    fast = replace(PAPER, k_m=200.0)
    p = NMPCPlanner(fast, NMPCSettings(N=2, horizon=0.1, codegen=False))
    x = _tilted_state(p.w_max)
    u = np.array([0.30, 0.45, 0.40, 0.35])
    theta = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    xu = x.copy()
    xu[13:17] = u
    d = np.asarray(p.f(x, u, theta)).ravel()
    ref = _plant_derivative_scaled(xu, u, p.w_max)
    np.testing.assert_allclose(d[:13], ref[:13], rtol=1e-12, atol=1e-12)
    assert np.all(d[13:17] == 0.0)
    np.testing.assert_array_equal(np.asarray(p.F(x, u, theta)).ravel()[13:17], u)
