"""The C export of ``proposed`` (quadmpc.export) against the Python controller it transcribes.

The export is built with the host's C compiler (``-ffp-contract=off``) into a shared library
and driven through ctypes. Step by step: the Python controller flies a short flight of Eq. (45)
with Table 6's observation errors; its inputs (measurements, reference) are recorded and
replayed into the C library, and every plan and every attitude step's command is compared.

The bound (tests/roundoff.py's model). Both sides solve the same QP (Eq. 21) with the same
active set (asserted: the same branch, shortcut or DAQP, per axis and plan), so their
solutions differ by the round-off of the two evaluations amplified by the QP's condition:
at most kappa(H) gamma(N) relative per solve (the reduced Hessian of any active set is no
worse conditioned than H), where kappa(H) = 6.5e5 for Table 2's weights. The plan hands its
acceleration and jerk to the next solve, so over ``n`` plans the bound is
``n kappa(H) gamma(N)`` (about 1e-7 relative for one second). The attitude step maps the plan
at t to the command through Lipschitz stages with O(1) relative condition away from their
singular branches (test_loop.py: 1e-14 per step), so the commands keep the plan's bound.
"""
import re
import shutil
import subprocess

import numpy as np
import pytest

from roundoff import gamma
from quadmpc.control.registry import make_controller
from quadmpc.export import ExportError, export_c
from quadmpc.export.build import CLibrary, build_shared, find_cc, undefined_symbols
from quadmpc.export.generator import LIBM_DOUBLE, LIBM_FLOAT
from quadmpc.export.replay import InputRecorder
from quadmpc.interfaces import Measurement
from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state, scenario_controller
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER, get_vehicle

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no host C compiler (cc, gcc or clang)")

T_STEP = 1.0
"""s of Eq. (45) replayed step by step: 21 plans (17 of them DAQP solves, the 2 m start error's
active bounds) and 201 attitude steps."""

TOOLCHAIN = {"_ITM_deregisterTMCloneTable", "_ITM_registerTMCloneTable", "__cxa_finalize", "__gmon_start__"}
LIBC = {"memcpy", "memmove", "memset"}
SINCOS = {"sincos"}   # the compiler's fusion of sin and cos of one angle (both named in LIBM_DOUBLE)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    ctrl = make_controller("proposed", PAPER)
    out = tmp_path_factory.mktemp("export64")
    export_c(ctrl, out)
    return ctrl, out, build_shared(out)


@pytest.fixture(scope="module")
def recorded():
    sc = SCENARIOS["aggressive-disturbed"]   # Table 6's observation errors (its force starts at 9 s)
    ref = sc.make_reference()
    inner = make_controller("proposed", PAPER)
    rec = InputRecorder(inner, inner.mpc.settings.Ts * np.arange(1, inner.mpc.settings.N + 1))
    res = simulate(PAPER, rec, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=T_STEP, fast_loop=False),
                   noise=sc.noise, seed=3)
    assert res.status == "ok"
    return rec.events, rec.inner


def _replay(lib, events):
    """Feed the recorded inputs to the C library; yields (event, C result)."""
    lib.reset()
    for ev in events:
        if ev[0] == "plan":
            code = lib.plan(ev[1], ev[2], ev[3])
            assert code == 0, code
            yield ev, (lib.plan_snaps()[1], lib.plan_info()[0])
        else:
            code, cmd = lib.update(ev[1], ev[2], *ev[3])
            assert code == 0, code
            yield ev, cmd


def test_plans_and_commands_agree_with_the_python_controller_step_by_step(built, recorded):
    ctrl, _, path = built
    events, inner = recorded
    lib = CLibrary(path, inner.mpc.settings.N)
    n_plans = sum(ev[0] == "plan" for ev in events)
    kappa = np.linalg.cond(inner.mpc.hessian)
    rtol = n_plans * kappa * gamma(inner.mpc.settings.N)
    worst_plan, worst_rpm, qp_plans = 0.0, 0.0, 0
    for ev, out in _replay(lib, events):
        if ev[0] == "plan":
            snaps, shortcut = out
            py_shortcut = tuple(i == 0 for i in ev[4].iterations)   # no QP iterations: the shortcut settled it
            assert tuple(bool(s) for s in shortcut) == py_shortcut, "the C took another branch (shortcut or QP)"
            qp_plans += not all(py_shortcut)
            scale = max(1.0, float(np.max(np.abs(ev[4].snaps))))
            worst_plan = max(worst_plan, float(np.max(np.abs(snaps - ev[4].snaps))) / scale)
        else:
            cmd = ev[4]
            rpm = np.array(out.rpm[:])
            worst_rpm = max(worst_rpm, float(np.max(np.abs(rpm - cmd.rpm))) / PAPER.omega_max)
            np.testing.assert_allclose(out.thrust, cmd.thrust, rtol=rtol)
            np.testing.assert_allclose(np.array(out.torque_B[:]), cmd.torque_B, rtol=0,
                                       atol=rtol * max(1e-3, float(np.max(np.abs(cmd.torque_B)))))
            np.testing.assert_allclose(np.array(out.R_WB_des[:]).reshape(3, 3), cmd.R_WB_des, rtol=0, atol=rtol)
            assert bool(out.saturated) == cmd.saturated
    assert qp_plans >= 1, "no plan needed the QP: the flight does not test DAQP's C"
    assert worst_plan <= rtol, (worst_plan, rtol)
    assert worst_rpm <= rtol, (worst_rpm, rtol)
    assert lib.alloc_failures() == 0


def test_the_c_warm_start_solves_every_qp_in_fewer_iterations_than_the_unshifted_one(built, recorded):
    """The C starts each axis QP from its previous plan's working set moved one plan period on
    (the Python backend from the unshifted one): every QP the Python controller solved, the C
    solves too (exit flag 1; the solutions agree: the step-by-step test), in fewer DAQP
    iterations over the replayed second and never more than the Python backend's most."""
    _, _, path = built
    events, inner = recorded
    lib = CLibrary(path, inner.mpc.settings.N)
    py, c = [], []
    for ev, _ in _replay(lib, events):
        if ev[0] == "plan" and any(ev[4].iterations):
            _, flags, iters = lib.plan_info()
            for i, n_py in enumerate(ev[4].iterations):
                if n_py:
                    assert flags[i] == 1, (ev[1], i, flags)
                    py.append(n_py)
                    c.append(iters[i])
    assert len(py) >= 10, "too few QPs in the replayed second to compare warm starts"
    assert sum(c) < sum(py) and max(c) <= max(py), (c, py)


def test_the_library_takes_only_the_named_libm_functions_and_no_heap(built):
    _, _, path = built
    taken = set(undefined_symbols(path)) - TOOLCHAIN - LIBC
    assert taken <= set(LIBM_DOUBLE) | SINCOS, taken - set(LIBM_DOUBLE)
    assert not taken & {"malloc", "calloc", "realloc", "free"}


def test_no_number_of_the_vehicle_or_the_controller_is_written_in_the_templates():
    from quadmpc.export import generator
    for name in ("quadmpc_proposed.c", "quadmpc_proposed.h"):
        code = (generator._TEMPLATES / name).read_text()
        code = re.sub(r"/\*.*?\*/", "", code, flags=re.S)
        literals = set(re.findall(r"(?<![\w.])(\d+\.\d*(?:e-?\d+)?|\d+e-?\d+)", code))
        assert literals <= {"0.5"}, literals   # the halves of the formulas themselves


def test_the_tables_are_the_python_objects(tmp_path):
    cf = get_vehicle("crazyflie")
    ctrl = make_controller("proposed", cf)
    export_c(ctrl, tmp_path)
    tables = (tmp_path / "qm_tables.c").read_text()

    def value(name):
        return float(re.search(rf"{name} = ([^;]+);", tables).group(1))

    assert value("QM_MASS") == cf.mass and value("QM_K_F") == cf.k_f and value("QM_OMEGA_MAX") == cf.omega_max
    body = re.search(r"QM_HESSIAN\[\d+\] = \{([^}]*)\}", tables).group(1)
    H = np.array([float(x) for x in body.replace("\n", " ").split(",")]).reshape(ctrl.mpc.hessian.shape)
    assert np.array_equal(H, ctrl.mpc.hessian)


def test_settings_the_export_does_not_transcribe_are_refused_by_name(tmp_path):
    with pytest.raises(ExportError, match="mpc-pid"):
        export_c(make_controller("mpc-pid", PAPER), tmp_path)
    # Table 5's controller (inverted flight, the jerk box) is exported: tests/test_export_c_acrobatic.py
    with pytest.raises(ExportError, match="snap_box='staged' is not exported"):
        export_c(make_controller("proposed", PAPER, mpc_overrides={"snap_box": "staged"}), tmp_path)
    with pytest.raises(ExportError, match="cost='reference' is not exported"):
        export_c(make_controller("proposed", PAPER, mpc_overrides={"cost": "reference"}), tmp_path)
    with pytest.raises(ExportError, match="box='ball' is not exported"):
        export_c(make_controller("proposed", PAPER, mpc_overrides={"box": "ball"}), tmp_path)


def test_export_c_command_writes_the_library_and_refuses_a_bad_controller(tmp_path):
    import sys
    run = lambda *a: subprocess.run([sys.executable, "-m", "quadmpc.cli", "export-c", *a], capture_output=True,
                                    text=True, timeout=300)
    ok = run("--out", str(tmp_path / "c"), "--float32")
    assert ok.returncode == 0, ok.stderr
    assert "typedef float real_t;" in (tmp_path / "c" / "qm_config.h").read_text()
    assert (tmp_path / "c" / "daqp" / "LICENSE").read_text().startswith("MIT License")
    bad = run("--out", str(tmp_path / "d"), "--controller", "pid-ff")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "pid-ff" in bad.stderr


T_LOOP = 3.0
"""s of Eq. (45) in the closed loop: the 2 m start error's saturated transient and its settling."""


@pytest.fixture(scope="module")
def sil64(tmp_path_factory):
    from quadmpc.export.sil import software_in_the_loop
    return software_in_the_loop(SCENARIOS["aggressive"], "proposed", PAPER, config=SimConfig(t_final=T_LOOP),
                                build_dir=tmp_path_factory.mktemp("sil64"))


def test_the_c_controller_flies_the_python_controllers_flight_in_the_closed_loop(sil64):
    """Software in the loop: the C library in quadmpc's Python loop against the Python controller
    in the compiled loop, on the same flight; the logs agree within test_loop.py's bound (LOOP_RTOL
    of each column's scale, or SENSITIVITY_FACTOR times the loop's own amplification of a 4 ulp
    change of the start, measured here as it is there)."""
    from test_loop import _assert_same_log, perturbed_start
    r, sc = sil64, SCENARIOS["aggressive"]
    assert r.python.status == r.c.status == "ok"
    ref = sc.make_reference()
    x0 = _initial_state(sc, PAPER, ref)
    perturbed = [simulate(PAPER, make_controller("proposed", PAPER), ref, perturbed_start(x0, k), SimConfig(t_final=T_LOOP),
                          noise=sc.noise, disturbance=_disturbance(sc, PAPER, ref, 0), seed=0) for k in range(2)]
    _assert_same_log(r.python, r.c, perturbed=perturbed)
    assert r.max_rpm_cmd_diff <= 1e-8 * PAPER.omega_max   # LOOP_RTOL of the command's scale
    assert r.c.log["solver_ok"].all() and r.python.log["mpc_failures"][-1] == r.c.log["mpc_failures"][-1]


U32 = 2.0 ** -24
"""Unit round-off of IEEE single."""

FLOAT32_FACTOR = 10.0
"""The float32 bound on the commanded speeds, as a multiple of (U32 / U) times the double build's
difference from the Python controller on the same flight. To first order every rounding error
is a multiple of the unit round-off and the closed loop maps them linearly, so the float32
build's difference from the exact flight is U32 / U times a double build's; two double
evaluations (the C and Python's) differ by a sum of such terms of the same size whose signs
need not line up with the float32 build's, which this factor covers as test_loop.py's
SENSITIVITY_FACTOR does (measured ratio 2.7 on Eq. (45), docs/design/c-export.md "C export")."""


@pytest.fixture(scope="module")
def sil32(tmp_path_factory):
    from quadmpc.export.sil import software_in_the_loop
    return software_in_the_loop(SCENARIOS["aggressive"], "proposed", PAPER, float32=True,
                                build_dir=tmp_path_factory.mktemp("sil32"))


def test_the_float32_build_flies_eq45_with_the_double_builds_table(sil32):
    """Every MSE cell of Eq. (45) (Table 3's windows) within 10 % of the Python controller's
    (the double build's, to round-off: the closed-loop test above) or 1e-6 m^2 below it."""
    r = sil32
    assert r.python.status == r.c.status == "ok"
    for w, mse in r.python.mse.items():
        gap = np.abs(r.c.mse[w] - mse)
        assert np.all((gap <= 0.1 * mse) | (gap <= 1e-6)), (w, r.c.mse[w], mse)


def test_the_float32_commands_stay_within_the_first_order_bound(sil32, sil64):
    from quadmpc.export.sil import RPM_CMD_COLUMNS
    n = len(sil64.c.log)
    d32 = max(float(np.max(np.abs(sil32.c.log[k][:n] - sil32.python.log[k][:n]))) for k in RPM_CMD_COLUMNS)
    d64 = sil64.max_rpm_cmd_diff
    bound = FLOAT32_FACTOR * (U32 / (2.0 ** -53)) * d64
    assert d32 <= bound, (d32, bound)


def test_sil_command_refuses_an_attitude_scenario_and_an_unknown_one():
    import sys
    for args in (["attitude"], ["nowhere"]):
        done = subprocess.run([sys.executable, "-m", "quadmpc.cli", "sil", *args], capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr


T_REPLAY = T_STEP
"""s of recorded inputs replayed on the Cortex-M4F: the step-by-step flight's 20 plans (most of
them DAQP solves, the start error's active bounds) and 200 attitude steps."""

HAVE_M4 = shutil.which("arm-none-eabi-gcc") is not None and shutil.which("qemu-system-arm") is not None


@pytest.mark.skipif(not HAVE_M4, reason="arm-none-eabi-gcc or qemu-system-arm not installed")
def test_the_cortex_m4_build_replays_the_host_float32_build_bit_for_bit(tmp_path, recorded):
    """The float32 library cross-built for a Cortex-M4F (-ffp-contract=off) and run on qemu's
    netduinoplus2 prints, for every recorded plan and attitude step, the same bits as the host's
    float32 build of the same sources: IEEE single arithmetic in the same order, and libm
    functions that round alike on these inputs."""
    from quadmpc.export.build import build_host_replay, build_m4, run_qemu
    from quadmpc.export.replay import parse_replay_output, write_replay
    events, _ = recorded
    export_c(make_controller("proposed", PAPER), tmp_path, float32=True)
    write_replay([e for e in events if e[1] < T_REPLAY - 1e-9], tmp_path)
    on_m4 = parse_replay_output(run_qemu(build_m4(tmp_path, replay=True)))
    host = subprocess.run([str(build_host_replay(tmp_path))], capture_output=True, text=True, check=True).stdout
    on_host = parse_replay_output(host)
    n = sum(e[1] < T_REPLAY - 1e-9 for e in events)
    assert len(on_host) == len(on_m4) == n
    assert all(line[-1] == "code=0" for line in on_host)
    differ = [i for i, (a, b) in enumerate(zip(on_m4, on_host)) if a != b]
    assert not differ, f"{len(differ)} of {n} calls differ, the first at call {differ[0]}"


def test_the_c_api_refuses_an_update_before_a_plan_and_non_finite_inputs(built, recorded):
    """qm_update before the first qm_plan is QM_ERR_NO_PLAN; a NaN in a measurement or the
    reference is QM_ERR_INPUT and leaves the state as it was: the next calls give the same
    outputs as without the bad one."""
    from dataclasses import replace
    ctrl, _, path = built
    events, inner = recorded
    lib = CLibrary(path, inner.mpc.settings.N)
    lib.reset()
    plan, update = events[0], events[1]
    assert lib.update(update[1], update[2], *update[3])[0] == 4
    bad = replace(plan[2], p_W=np.array([np.nan, 0.0, 0.0]))
    assert lib.plan(plan[1], bad, plan[3]) == 3
    ref = plan[3].copy()
    ref[7, 1] = np.inf
    assert lib.plan(plan[1], plan[2], ref) == 3
    assert lib.plan(plan[1], plan[2], plan[3]) == 0
    assert lib.update(update[1], replace(update[2], w_B=np.array([0.0, np.nan, 0.0])), *update[3])[0] == 3
    code, cmd = lib.update(update[1], update[2], *update[3])
    rpm = list(cmd.rpm[:])   # the library reuses its command struct
    assert code == 0 and rpm == _first_rpm(lib, events)


def _first_rpm(lib, events):
    """The first attitude step's command of a clean replay."""
    for ev, out in _replay(lib, events[:2]):
        if ev[0] == "update":
            return list(out.rpm[:])


def test_sil_command_prints_both_tables_and_the_command_difference(sil64, monkeypatch, capsys):
    import quadmpc.export.sil as sil
    from quadmpc.cli import main
    monkeypatch.setattr(sil, "software_in_the_loop", lambda *a, **k: sil64)
    assert main(["sil", "aggressive"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[2].startswith("proposed ") and out[3].startswith("proposed (C)")
    # the fixture's short flight leaves Eq. (45)'s later windows without data: '-' and their footnote
    assert out[-1] == f"largest difference in commanded motor speeds: {sil64.max_rpm_cmd_diff:.3g} RPM"
    assert main(["sil", "aggressive", "--json"]) == 0
    from test_strict_json import strict
    doc = strict(capsys.readouterr().out)          # strict JSON: no NaN or Infinity
    assert doc["max_rpm_cmd_diff"] == sil64.max_rpm_cmd_diff and doc["c"]["status"] == "ok"


DAQP_RECURSION = {"daqp_pivot_last", "daqp_remove_constraint", "daqp_add_constraint_keep_slack", "daqp_solve_avi"}
"""DAQP's own recursive functions: its working-set pivoting (daqp_pivot_last calls
daqp_remove_constraint and daqp_add_constraint_keep_slack, which may pivot again) and its AVI
solver (not reached by this QP). docs/design/c-export.md "C export"."""


def _call_graph(src_dir, tmp):
    """Caller -> callees of the exported library as written (-O0: no call inlined or turned into a
    jump), from gcc's -fcallgraph-info."""
    from quadmpc.export.generator import c_sources
    ours, daqp, incs = c_sources(src_dir)
    edges = {}
    for src in ours + daqp:
        forced = ["-include", "qm_daqp_alloc.h"] if src in daqp else []
        subprocess.run(["gcc", "-std=c99", "-O0", "-fcallgraph-info", *[f"-I{p}" for p in incs], *forced, "-c",
                        str(src), "-o", str(tmp / (src.stem + ".o")), "-dumpdir", f"{tmp}/"], check=True,
                       capture_output=True)
    for ci in tmp.glob("*.ci"):
        for a, b in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci.read_text()):
            edges.setdefault(a.split(":")[-1], set()).add(b.split(":")[-1])
    return edges


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc (for -fcallgraph-info) not installed")
def test_no_recursion_reachable_from_the_api_but_daqps_own(built, tmp_path):
    _, src, _ = built
    edges = _call_graph(src, tmp_path)
    roots = ("qm_init", "qm_reset", "qm_plan", "qm_update")
    reach, todo = set(), list(roots)
    while todo:
        f = todo.pop()
        if f not in reach:
            reach.add(f)
            todo.extend(edges.get(f, ()))
    assert "qm_plan" in edges and "daqp_ldp" in reach, "no call graph read"
    # a function on a cycle reaches itself
    on_cycle = set()
    for f in reach:
        seen, todo = set(), list(edges.get(f, ()))
        while todo:
            g = todo.pop()
            if g == f:
                on_cycle.add(f)
                break
            if g not in seen:
                seen.add(g)
                todo.extend(edges.get(g, ()))
    assert on_cycle <= DAQP_RECURSION, on_cycle - DAQP_RECURSION
    assert not any(f.startswith("qm_") or not f.startswith("daqp_") for f in on_cycle)


MATHF_ULP = 2.0
"""Largest error of the float32 build's own sine, cosine, arc cosine and hyperbolic tangent
(qm_mathf.c), in units in the last place of the float32 result: Cephes' single-precision
polynomials are accurate to about 1 ulp on their reduced ranges, the argument reduction and the
final additions add at most about one more rounding."""


def test_the_float32_builds_own_math_functions_are_accurate_to_two_ulp(tmp_path):
    """qm_mathf.c against numpy in double on dense grids of the ranges the law uses (yaw angles
    to 30 rad, the cosine of log(R)'s angle on [-1, 1], tanh's boundary layer to 12 and past its
    saturation)."""
    import ctypes
    from quadmpc.export import generator
    lib_path = tmp_path / "libmathf.so"
    subprocess.run([find_cc(), "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", f"-I{generator._TEMPLATES}",
                    str(generator._TEMPLATES / "qm_mathf.c"), "-o", str(lib_path), "-lm"], check=True)
    lib = ctypes.CDLL(str(lib_path))
    grids = {"qm_sinf": (np.sin, -30, 30), "qm_cosf": (np.cos, -30, 30), "qm_acosf": (np.arccos, -1, 1),
             "qm_tanhf": (np.tanh, -12, 12)}
    for name, (ref, lo, hi) in grids.items():
        f = getattr(lib, name)
        f.restype, f.argtypes = ctypes.c_float, [ctypes.c_float]
        x = np.linspace(lo, hi, 200001, dtype=np.float32)
        got = np.array([f(float(v)) for v in x], dtype=np.float64)
        exact = ref(x.astype(np.float64))
        ulp = np.spacing(np.abs(exact).astype(np.float32)).astype(np.float64)
        err = np.abs(got - exact) / ulp
        assert err.max() <= MATHF_ULP, (name, float(err.max()), float(x[np.argmax(err)]))


def test_the_float32_library_takes_only_exact_or_correctly_rounded_libm_functions(tmp_path):
    export_c(make_controller("proposed", PAPER), tmp_path, float32=True)
    taken = set(undefined_symbols(build_shared(tmp_path))) - TOOLCHAIN - LIBC
    assert taken <= set(LIBM_FLOAT), taken - set(LIBM_FLOAT)


def test_daqps_ldp_tables_are_its_setup_of_the_axis_qp(tmp_path):
    """The const tables of DAQP's LDP (its setup run on the host at export) against numpy:
    R^-1 is the inverse of the Cholesky factor of H (R' R = H), its rows normalised for the N
    simple bounds; M = Pa R^-1 with unit rows. Tolerance: the Cholesky factor and its inverse
    carry a relative error of about kappa(H) times the unit round-off per entry (H's
    condition number, 6.5e5); 10 times that covers the row norms."""
    ctrl = make_controller("proposed", PAPER)
    export_c(ctrl, tmp_path)
    tables = (tmp_path / "qm_tables.c").read_text()

    def array(name):
        body = re.search(rf"{name}\[\d+\] = \{{([^}}]*)\}}", tables).group(1)
        return np.array([float(x) for x in body.replace("\n", " ").split(",")])

    N = ctrl.mpc.settings.N
    H, Pa = ctrl.mpc.hessian, ctrl.mpc._Pa
    R_inv = np.linalg.inv(np.linalg.cholesky(H).T)            # upper triangular, R' R = H
    packed, scaling, M = array("QM_DAQP_RINV"), array("QM_DAQP_SCALING"), array("QM_DAQP_M").reshape(N, N)
    Rn = np.zeros((N, N))
    Rn[np.triu_indices(N)] = packed
    tol = 10 * np.linalg.cond(H) * np.finfo(float).eps
    np.testing.assert_allclose(Rn / scaling[:N, None], R_inv, rtol=0, atol=tol * np.abs(R_inv).max())
    np.testing.assert_allclose(np.linalg.norm(Rn, axis=1), 1.0, rtol=tol)
    want = Pa @ R_inv
    np.testing.assert_allclose(M / scaling[N:, None], want, rtol=0, atol=tol * np.abs(want).max())
    np.testing.assert_allclose(np.linalg.norm(M, axis=1), 1.0, rtol=tol)


def test_export_c_without_a_host_compiler_says_so(tmp_path, monkeypatch):
    import quadmpc.export.generator as generator
    monkeypatch.setattr(generator, "find_cc", lambda: None)
    with pytest.raises(ExportError, match="no host C compiler"):
        export_c(make_controller("proposed", PAPER), tmp_path)


FLASH_BUDGET, RAM_BUDGET = 64 * 1024, 16 * 1024
"""The Crazyflie 2.1's STM32F405 budget for the controller: 64 KB of its 1 MB flash and 16 KB of
its 192 KB RAM (the firmware keeps the rest)."""


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_the_cortex_m4_build_fits_64_kb_of_flash_and_16_kb_of_static_ram(tmp_path):
    """arm-none-eabi-size of the size image (every API function called once, --gc-sections):
    text + data within the flash budget, data + bss within the RAM budget."""
    from quadmpc.export.build import build_m4, m4_size
    export_c(make_controller("proposed", PAPER), tmp_path, float32=True)
    flash, ram = m4_size(build_m4(tmp_path))
    assert flash <= FLASH_BUDGET and ram <= RAM_BUDGET, (flash, ram)


def test_bench_mcu_without_the_arm_toolchain_is_a_one_line_error(monkeypatch, capsys):
    import quadmpc.export.mcu as mcu
    from quadmpc.cli import main
    monkeypatch.setattr(mcu.shutil, "which", lambda name: None)
    assert main(["bench", "--mcu", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "arm-none-eabi-gcc" in err and "qemu-system-arm" in err


@pytest.mark.long   # among the slowest (docs/design/test-suite.md "Measurements")
@pytest.mark.skipif(not HAVE_M4, reason="arm-none-eabi-gcc or qemu-system-arm not installed")
def test_mcu_measurement_counts_every_call_and_says_counts_are_not_timings(tmp_path):
    """measure_mcu on 0.3 s of aggressive (6 plans, 2 of them with a QP on one axis, 60
    attitude steps): one count per call, every call bit for bit the host float32 build's, a plan
    with a QP dearer than one by the shortcut, and the plain statement in its text."""
    from quadmpc.export.mcu import format_mcu, measure_mcu
    m = measure_mcu("proposed", "aggressive", 0.3, out=tmp_path)
    assert m["plan"]["calls"] == 6 and m["update"]["calls"] == 60 and m["identical"] == m["calls"] == 66
    assert m["qp_axes"] >= 1 and m["plan_qp"]["median"] > m["plan_shortcut"]["max"] > m["update"]["max"]
    assert m["flash"] <= FLASH_BUDGET and m["ram"] <= RAM_BUDGET
    assert "lower bound on cycles, not a timing" in format_mcu(m)


@pytest.fixture(scope="module")
def adaptive_recorded():
    """T_STEP s of Eq. (45) with Table 6's errors flown by ``proposed`` with the adaptive
    acceleration box (upright; docs/design/mpc.md "MPC constraints", its adaptive acceleration box)."""
    sc = SCENARIOS["aggressive-disturbed"]
    ref = sc.make_reference()
    inner = make_controller("proposed", PAPER, mpc_overrides={"box": "adaptive"})
    rec = InputRecorder(inner, inner.mpc.settings.Ts * np.arange(1, inner.mpc.settings.N + 1))
    res = simulate(PAPER, rec, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=T_STEP, fast_loop=False),
                   noise=sc.noise, seed=3)
    assert res.status == "ok"
    return rec.events, rec.inner


@pytest.fixture(scope="module")
def adaptive_built(tmp_path_factory):
    """The double and the float32 export of ``proposed`` with the adaptive box: {float32: library path}."""
    out = {}
    for f32 in (False, True):
        d = tmp_path_factory.mktemp("adaptive32" if f32 else "adaptive64")
        export_c(make_controller("proposed", PAPER, mpc_overrides={"box": "adaptive"}), d, float32=f32)
        out[f32] = build_shared(d)
    return out


def _box_differences(lib, events):
    """Per plan: the largest |C - Python| of the adaptive box's bounds; the largest of the plans'
    snaps (of their largest snap) and of the commanded speeds (of omega_max); the QP plans."""
    box, plan, rpm, qp = [], 0.0, 0.0, 0
    for ev, out in _replay(lib, events):
        if ev[0] == "plan":
            lo, hi = lib.plan_box()
            box.append(max(float(np.max(np.abs(lo - ev[4].accel_lo))), float(np.max(np.abs(hi - ev[4].accel_hi)))))
            qp += any(ev[4].iterations)
            plan = max(plan, float(np.max(np.abs(out[0] - ev[4].snaps))) / max(1.0, float(np.max(np.abs(ev[4].snaps)))))
        else:
            rpm = max(rpm, float(np.max(np.abs(np.array(out.rpm[:]) - ev[4].rpm))) / PAPER.omega_max)
    return np.array(box), plan, rpm, qp


@pytest.mark.long   # among the slowest (docs/design/test-suite.md "Measurements")
def test_the_adaptive_box_in_c_is_the_python_law_step_by_step(adaptive_recorded, adaptive_built):
    """The adaptive box of every replayed plan, C against Python. Bound, double: the box is a
    function of the predicted |c| (the reference's, exact in both, and the previous plan's,
    which carries the plans' bound rtol = n kappa(H) gamma(N) of the step-by-step test) with
    Lipschitz constant at most 1/s_min = 1/sqrt(0.04 / 3) = 8.7 in units of Tm (d s_i / d d_j,
    the shares s_i >= sqrt((1 - 0.98^2) / 3)), plus the round-off of its own 12 operations:
    |dbox| <= 8.7 rtol max|c| + gamma(16) Tm. Float32: the first-order bound of the closed loop
    (docs/design/c-export.md), 10 (2^-24 / 2^-53) times the double build's largest difference
    (at least one ulp of Tm in double), on the box and on the commands."""
    events, inner = adaptive_recorded
    st, v = inner.mpc.settings, PAPER
    Tm = st.thrust_fraction * v.thrust_max / v.mass
    n_plans = sum(ev[0] == "plan" for ev in events)
    rtol = n_plans * np.linalg.cond(inner.mpc.hessian) * gamma(st.N)
    c_max = max(float(np.max(np.abs(ev[4].accel_hi))) for ev in events if ev[0] == "plan") + 9.81
    got = {}
    for f32 in (False, True):
        got[f32] = _box_differences(CLibrary(adaptive_built[f32], st.N, float32=f32), events)
    box64, plan64, rpm64, qp = got[False]
    assert qp >= 1, "no plan needed the QP"
    assert np.max(box64) <= 8.7 * rtol * c_max + gamma(16) * Tm, (np.max(box64), rtol)
    assert plan64 <= rtol and rpm64 <= rtol, (plan64, rpm64, rtol)
    box32, _, rpm32, _ = got[True]
    first_order = 10 * 2.0 ** (53 - 24)
    assert np.max(box32) <= first_order * max(np.max(box64), 2.0 ** -52 * Tm), (np.max(box32), np.max(box64))
    assert rpm32 <= first_order * max(rpm64, 2.0 ** -52), (rpm32, rpm64)


def test_the_adaptive_box_in_c_is_the_python_law_where_the_share_is_capped(adaptive_built):
    """The adaptive box of a first plan (the reference's |c| alone) against
    constraints.adaptive_accel_box on a reference whose acceleration swings past 0.98 Tm, so
    that the cap of the predicted share (ADAPTIVE_MAX_SHARE) acts on some stages and not on
    others. Same inputs on both sides: the difference is the law's own round-off, at most
    gamma(16) Tm (16 operations on any path, O(1) condition: the shares are >= 0.115)."""
    from quadmpc.control.mpc import adaptive_accel_box
    ctrl = make_controller("proposed", PAPER, mpc_overrides={"box": "adaptive"})
    st = ctrl.mpc.settings
    lib = CLibrary(adaptive_built[False], st.N)
    t = st.Ts * np.arange(1, st.N + 1)
    ref = np.stack([2.0 * np.sin(6.0 * t), 0.5 * np.cos(3.0 * t), 1.0 + 0.2 * t ** 2], axis=1)
    meas = Measurement(t=0.0, p_W=np.array([0.0, 0.0, 1.0]), v_W=np.zeros(3), a_W=np.zeros(3), R_WB=np.eye(3),
                       w_B=np.zeros(3))
    lib.reset()
    assert lib.plan(0.0, meas, ref) == 0
    got_lo, got_hi = lib.plan_box()
    ctrl.mpc.reset()
    c = ctrl.mpc.predicted_thrust_accel(ref)
    lo, hi = adaptive_accel_box(PAPER, st, c)
    Tm = st.thrust_fraction * PAPER.thrust_max / PAPER.mass
    share = np.sqrt(np.sum((np.abs(c) / Tm) ** 2, axis=1))
    assert np.any(share > 0.98) and np.any(share < 0.98), share
    np.testing.assert_allclose(got_lo, lo, rtol=0, atol=gamma(16) * Tm)
    np.testing.assert_allclose(got_hi, hi, rtol=0, atol=gamma(16) * Tm)


def test_the_float32_log_of_an_attitude_error_near_pi_is_accurate(built, tmp_path):
    """Eq. (27)'s log(R_e) for attitude errors from 1.6 rad to pi about x, the float32 build
    against the double build (which equals so3.angle_log_nb to round-off), read from the torque
    at rest at a hover plan (w = w_d = 0: torque = J K_R xi). Bound: theta = acos(ct) with the
    trace's float32 round-off dct <= 24 u (three dot products of unit vectors, 15 u each, halved,
    and the -1) moves theta by at most min(dct / sin(theta), sqrt(2 dct)); the axis from sym(R)
    is within 80 u (its entries are within 15 u, divided by 1 - cos >= 1 and by the root of the
    largest diagonal >= 1/3, then normalised); J K_R xi adds 10 u |xi|. Without the float32
    build's own switch to the sym(R) branch above pi/2 (generator.LOG_NEAR_PI_FLOAT32), theta /
    sin(theta) sin(theta) n is off by up to pi dct / sin^2(theta) just below 1e-3 from pi."""
    ctrl = make_controller("proposed", PAPER)
    st = ctrl.mpc.settings
    ref = np.tile([0.0, 0.0, 1.0], (st.N, 1))
    u = 2.0 ** -24
    dct = 24 * u
    xi = {}
    thetas = np.pi - np.array([np.pi / 2 - 0.03, 0.6, 0.1, 1e-2, 3e-3, 1.5e-3, 1.01e-3, 9.9e-4, 1e-4, 0.0])
    export_c(ctrl, tmp_path, float32=True)
    for f32, path in ((False, built[2]), (True, build_shared(tmp_path))):
        lib = CLibrary(path, st.N, float32=f32)
        lib.reset()
        hover = Measurement(t=0.0, p_W=np.array([0.0, 0.0, 1.0]), v_W=np.zeros(3), a_W=np.zeros(3),
                            R_WB=np.eye(3), w_B=np.zeros(3))
        assert lib.plan(0.0, hover, ref) == 0
        rows = []
        for th in thetas:
            c, s = np.cos(th), np.sin(th)
            R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
            code, cmd = lib.update(0.0, Measurement(t=0.0, p_W=hover.p_W, v_W=hover.v_W, a_W=hover.a_W, R_WB=R,
                                                    w_B=np.zeros(3)), 0.0, 0.0, 0.0)
            assert code == 0, code
            rows.append(np.linalg.solve(ctrl.attitude.params.J, np.array(cmd.torque_B[:])) / ctrl.attitude.params.K_R)
        xi[f32] = np.array(rows)
    # the double build: log(Rx(theta)^T) = -theta e_x (theta = pi: either sign)
    np.testing.assert_allclose(np.abs(xi[False][:, 0]), thetas, rtol=1e-9)
    bound = np.minimum(dct / np.maximum(np.sin(thetas), 1e-300), np.sqrt(2 * dct)) + 80 * u * np.pi + 10 * u * thetas
    err = np.linalg.norm(np.abs(xi[True]) - np.abs(xi[False]), axis=1)
    assert np.all(err <= bound), np.stack([thetas, err, bound], axis=1)
