"""robust's MPC solve in C (quadmpc.export.robust_plan) against ``LinearMPC.solve``, step by step.

The recorded inputs: 0.3 s of ``aggressive`` flown by ``robust`` (the Python controller), every
call of its tracking MPC's and its shaper's ``solve`` (state x(k), reference window D, offset,
thrust scale) and ``reset``, with the MPC's memory before the call (previous snaps and states,
u(k-1), u_ref(k-1)). Each solve is replayed into the C from that memory, the resets in order,
so both DAQP models see the same QPs in the same order. The catch-up MPC (not engaged on this
flight) gets the tracking MPC's inputs in a Python and a C solve of its own tables.

The bound (the one tests/test_export_c.py uses for proposed's plan): the two solves differ by
the round-off of their vectors and of DAQP's arithmetic, amplified by the QP's condition, at
most kappa(H) gamma(N) relative per solve (the reduced Hessian of any active set, and the
coupled QP's block-diagonal Hessian of three H, are no worse conditioned than H). With the
same DAQP (the vendored sources are the Python package's version) and the same active sets,
the iteration counts are equal.
"""
import numpy as np
import pytest

from quadmpc.control.registry import make_controller
from quadmpc.export.build import find_cc
from quadmpc.export.generator import ExportError
from quadmpc.export.robust_plan import RobustPlanLibrary, build_robust_plan, export_robust_plan, robust_plan_mpcs
from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER

from roundoff import gamma

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no host C compiler (cc, gcc or clang)")

T_FLIGHT = 0.3
"""s of the recorded flight: 7 plans, 14 solves (one of them replaced by the ball's coupled QP)."""


def _memory(m):
    copy = lambda a: None if a is None else np.array(a)   # noqa: E731
    return copy(m._prev_snaps), copy(m._prev_states), m._u_prev.copy(), copy(m._u_ref_prev)


def _wrap(m, which, events):
    solve0, reset0 = m.solve, m.reset

    def solve(t, p, v, a, j, ref_positions, rpm, rate, accel_offset=None, ref_derivatives=None, thrust_scale=None):
        mem = _memory(m)
        plan = solve0(t, p, v, a, j, ref_positions, rpm, rate, accel_offset=accel_offset,
                      ref_derivatives=ref_derivatives, thrust_scale=thrust_scale)
        events.append(dict(which=which, x=np.stack([p, v, a, j], axis=1), D=np.array(ref_derivatives),
                           off=np.array(accel_offset), scale=float(thrust_scale), mem=mem, snaps=plan.snaps.copy(),
                           iterations=tuple(plan.iterations), status=plan.status))
        return plan

    def reset(u_prev=None):
        reset0(u_prev)
        events.append(dict(reset=which, u_prev=None if u_prev is None else np.array(u_prev, dtype=float)))

    m.solve, m.reset = solve, reset


class _Memory:
    def __init__(self, mem):
        self._prev_snaps, self._prev_states, self._u_prev, self._u_ref_prev = mem


@pytest.fixture(scope="module")
def recorded():
    sc = SCENARIOS["aggressive"]
    ref = sc.make_reference()
    ctrl = make_controller("robust", PAPER)
    events = []
    track, shape, _ = robust_plan_mpcs(ctrl)
    _wrap(track, 0, events)
    _wrap(shape, 1, events)
    res = simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=T_FLIGHT, fast_loop=False),
                   noise=sc.noise, seed=3)
    assert res.status == "ok", res.status
    return ctrl, events


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    ctrl = make_controller("robust", PAPER)
    out = tmp_path_factory.mktemp("robust_plan")
    export_robust_plan(ctrl, out)
    lib = RobustPlanLibrary(build_robust_plan(out), ctrl.mpc.settings.N)
    assert lib.alloc_failures() == 0
    return lib, ctrl


def _bound(mpc, snaps):
    return np.linalg.cond(mpc.hessian) * gamma(mpc.settings.N) * max(float(np.max(np.abs(snaps))), 1e-300)


def test_the_tracking_and_shaping_solves_agree_with_linear_mpc_solve(recorded, lib):
    """Every solve of the recorded flight: snaps within kappa(H) gamma(N) relative, equal DAQP
    iterations per axis, the same failures (none), and the ball's coupled QP taken at least once."""
    ctrl, events = recorded
    c, c_ctrl = lib
    mpcs = robust_plan_mpcs(c_ctrl)
    solves = coupled = qps = 0
    for e in events:
        if "reset" in e:
            c.reset(e["reset"], e["u_prev"])
            continue
        c.set_memory(e["which"], _Memory(e["mem"]))
        snaps, info = c.solve(e["which"], e["x"], e["D"], e["off"], e["scale"])
        assert info["failed_axes"] == 0 and e["status"] == "solved", (e["status"], info)
        assert (info["iterations_x"], info["iterations_y"], info["iterations_z"]) == e["iterations"], (info, e)
        err, tol = float(np.max(np.abs(snaps - e["snaps"]))), _bound(mpcs[e["which"]], e["snaps"])
        assert err <= tol, (e["which"], err, tol)
        solves += 1
        coupled += info["coupled"] == 1
        qps += sum(1 for k in e["iterations"] if k > 0)
    assert solves >= 12 and coupled >= 1 and qps >= 5, (solves, coupled, qps)
    assert c.alloc_failures() == 0


def test_the_catchup_tables_solve_as_their_python_mpc(recorded, lib):
    """The catch-up MPC's table set: the tracking MPC's recorded inputs into a Python and a C
    solve of the catch-up MPC (each from its own previous solve), within kappa(H) gamma(N)."""
    _, events = recorded
    c, _ = lib
    py = robust_plan_mpcs(make_controller("robust", PAPER))[2]
    py.reset()
    c.reset(2)
    n = 0
    for e in events:
        if e.get("which") != 0:
            continue
        c.set_memory(2, py)
        x = e["x"]
        rpm, rate = np.full(4, 1e4), np.zeros(4)   # the staged Eq. (19) box does not read them
        plan = py.solve(0.0, x[:, 0], x[:, 1], x[:, 2], x[:, 3], e["D"][0, 1:], rpm, rate, accel_offset=e["off"],
                        ref_derivatives=e["D"], thrust_scale=e["scale"])
        snaps, info = c.solve(2, x, e["D"], e["off"], e["scale"])
        assert (info["iterations_x"], info["iterations_y"], info["iterations_z"]) == tuple(plan.iterations)
        assert float(np.max(np.abs(snaps - plan.snaps))) <= _bound(py, plan.snaps)
        n += 1
    assert n >= 6


def test_the_plan_export_refuses_settings_it_does_not_cover():
    """An MPC setting the C does not implement is refused with a message naming it."""
    from dataclasses import replace

    from quadmpc.control.mpc import LinearMPC
    ctrl = make_controller("robust", PAPER)
    ctrl.mpc = LinearMPC(PAPER, replace(ctrl.mpc.settings, snap_box="isotropic"))
    with pytest.raises(ExportError, match="snap_box 'isotropic'"):
        export_robust_plan(ctrl, "unused-dir-never-written")


T_LOOP = 3.0
"""s of Eq. (45) in the closed loop: the start error's saturated transient and its settling."""


@pytest.fixture(scope="module")
def sil_robust(tmp_path_factory):
    from quadmpc.export.sil import software_in_the_loop
    return software_in_the_loop(SCENARIOS["aggressive"], "robust", PAPER, config=SimConfig(t_final=T_LOOP),
                                build_dir=tmp_path_factory.mktemp("sil_robust"))


def test_robusts_whole_c_step_flies_the_python_controllers_flight_in_the_closed_loop(sil_robust):
    """Software in the loop: robust's whole step in C (qm_robust_plan, qm_robust_update) in quadmpc's
    Python loop against the Python controller in the compiled loop; the logs agree within
    test_loop.py's bound (LOOP_RTOL of each column's scale, or SENSITIVITY_FACTOR times the loop's
    own amplification of a 4 ulp change of the start, measured here as it is there)."""
    from test_loop import SENSITIVITY_FACTOR, _assert_same_log, perturbed_start
    r, sc = sil_robust, SCENARIOS["aggressive"]
    assert r.python.status == r.c.status == "ok"
    assert r.c.controller.startswith("robust (C)")
    ref = sc.make_reference()
    x0 = _initial_state(sc, PAPER, ref)
    perturbed = [simulate(PAPER, make_controller("robust", PAPER), ref, perturbed_start(x0, k), SimConfig(t_final=T_LOOP),
                          noise=sc.noise, disturbance=_disturbance(sc, PAPER, ref, 0), seed=0) for k in range(2)]
    _assert_same_log(r.python, r.c, perturbed=perturbed)
    amplified = max(float(np.max(np.abs(r.python.log[k] - p.log[k]))) for p in perturbed
                    for k in ("motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm"))
    assert r.max_rpm_cmd_diff <= max(1e-8 * PAPER.omega_max, SENSITIVITY_FACTOR * amplified)
    assert r.c.log["mpc_failures"][-1] == r.python.log["mpc_failures"][-1]


def test_export_c_writes_robusts_whole_step_and_refuses_float32_in_one_line(tmp_path, capsys):
    """``export-c --controller robust`` writes the whole step's header and the three MPCs' tables;
    with ``--float32`` it exits 2 with one line naming what is not exported."""
    from quadmpc.cli import main
    assert main(["export-c", "--controller", "robust", "--out", str(tmp_path / "c")]) == 0
    assert "quadmpc_robust.h" in capsys.readouterr().out
    tables = (tmp_path / "c" / "qm_rp_tables.c").read_text()
    assert all(f"const qm_lmpc_tables_t QM_RP_{t}" in tables for t in ("TRACK", "SHAPE", "CATCH"))
    assert "int qm_robust_plan(" in (tmp_path / "c" / "quadmpc_robust.h").read_text()
    assert main(["export-c", "--controller", "robust", "--float32", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "float32" in err


def test_the_c_shaper_catches_up_and_joins_as_the_python_one(tmp_path):
    """A start 7 m/s slower than the reference along its velocity (beyond far_share Ts times the
    ball's radius, 5.8 m/s): the shaper's catch-up MPC plans the way onto the reference and joins
    it (Python: at 2.45 s); the C whole step flies the same flight, every log column within
    test_loop.py's LOOP_RTOL of its scale."""
    from quadmpc.export.robust_plan import CRobust
    from quadmpc.plant import make_state
    from test_loop import _assert_same_log
    ref = SCENARIOS["aggressive"].make_reference()
    s0 = ref.sample(0.0)
    x0 = make_state(p=s0.p, v=s0.v - 7.0 * s0.v / np.linalg.norm(s0.v), vehicle=PAPER)
    ctrl = make_controller("robust", PAPER, compiled_plan=False)    # the Python plan, whose solves are counted
    n = []
    solve0 = ctrl.shaper.catchup_mpc.solve
    ctrl.shaper.catchup_mpc.solve = lambda *a, **k: n.append(1) or solve0(*a, **k)
    cfg = SimConfig(t_final=3.0)
    py = simulate(PAPER, ctrl, ref, x0, cfg, seed=0)
    assert len(n) >= 10 and ctrl.shaper.joined_at is not None, (len(n), ctrl.shaper.joined_at)
    c = simulate(PAPER, CRobust(make_controller("robust", PAPER), tmp_path), ref, x0, cfg, seed=0)
    assert py.status == c.status == "ok"
    _assert_same_log(py, c)


def test_robusts_whole_c_step_takes_only_named_libm_functions_and_no_heap(tmp_path):
    """The whole step's library (plan and attitude step, DAQP included) calls only the named libm
    functions (robust's and proposed's, sincos fused by gcc) and memcpy, memmove, memset: no
    malloc, free or printf."""
    from quadmpc.export.build import undefined_symbols
    from quadmpc.export.generator import LIBM_DOUBLE
    from quadmpc.export.robust_filters import ROBUST_LIBM_DOUBLE
    from quadmpc.export.robust_plan import build_robust, export_robust
    export_robust(make_controller("robust", PAPER), tmp_path)
    path = build_robust(tmp_path)
    allowed = set(LIBM_DOUBLE) | set(ROBUST_LIBM_DOUBLE) | {"sincos", "memcpy", "memmove", "memset"}
    toolchain = {"_ITM_deregisterTMCloneTable", "_ITM_registerTMCloneTable", "__cxa_finalize", "__gmon_start__"}
    extra = set(undefined_symbols(path)) - allowed - toolchain
    assert not extra, extra
