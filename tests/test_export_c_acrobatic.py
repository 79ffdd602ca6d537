"""The C export of Table 5's controller (``acrobatic``: inverted flight and the jerk box)
against the Python controller it transcribes.

The acrobatic controller plans inverted flight (``MPCSettings.inverted``: flatness's
continuous branch with the heading transported, ``flatness.flat_transported_nb``, and the
acceleration box's c_z without the thrust floor) and bounds the jerk (``rate_limit``: N more
rows per axis QP, in the unconstrained shortcut's check, in DAQP's d and in the relaxation).
Step by step: the Python controller flies the loop's first T_STEP s (through pitch 90 degrees
and upside down), its inputs are recorded and replayed into the double and the float32 build.

Bounds (tests/test_export_c.py's model; docs/design/c-export.md "Table 5 in float32: inverted
flight and the jerk box"): both solve the same QP with
the same active set (asserted per axis and plan), so the double build differs from Python by
at most ``n kappa(H) gamma(N)`` relative over ``n`` plans; the transported flatness has no
division by cos(theta) (pitch 90 degrees is a regular point of it) and divides only by |c|,
at least C_MIN_FLOWN on this flight, so the attitude step keeps that bound. Float32: the
first-order bound, FIRST_ORDER = 10 (2^-24 / 2^-53) times the double build's difference.
"""
import ctypes

import numpy as np
import pytest

from roundoff import gamma
from quadmpc.export import export_c
from quadmpc.export.build import CLibrary, build_shared, find_cc
from quadmpc.export.replay import InputRecorder
from quadmpc.scenarios import SCENARIOS, _initial_state, scenario_controller
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no host C compiler (cc, gcc or clang)")

T_STEP = 2.5
"""s of Eq. (47) replayed step by step: 51 plans, every one with a DAQP solve (the loop's
acceleration box is active on x or z), jerk rows active from the first plan on; pitch 90
degrees near 0.98 s and upside down (z_b . e3 < -0.99) near 2.3 s."""

C_MIN_FLOWN = 1.0
"""m/s^2: a floor of |c| on the recorded flight (measured 4.1), asserted, so that the
transported flatness's 1/|c| stays O(1)-conditioned."""

FIRST_ORDER = 10 * 2.0 ** (53 - 24)
"""The float32 build's difference from Python as a multiple of the double build's
(docs/design/c-export.md "C export": FLOAT32_FACTOR (U32 / U))."""


@pytest.fixture(scope="module")
def acro_recorded():
    sc = SCENARIOS["acrobatic"]
    ref = sc.make_reference()
    inner = scenario_controller(sc, "proposed", PAPER)
    st = inner.mpc.settings
    assert st.inverted and st.rate_limit > 0 and st.box == "adaptive"
    rec = InputRecorder(inner, st.Ts * np.arange(1, st.N + 1))
    res = simulate(PAPER, rec, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=T_STEP, fast_loop=False),
                   noise=sc.noise, seed=0)
    assert res.status == "ok"
    return rec.events, inner


@pytest.fixture(scope="module")
def acro_built(tmp_path_factory):
    """{float32: library path} of the acrobatic controller's export."""
    out = {}
    for f32 in (False, True):
        d = tmp_path_factory.mktemp("acro32" if f32 else "acro64")
        export_c(scenario_controller(SCENARIOS["acrobatic"], "proposed", PAPER), d, float32=f32)
        out[f32] = build_shared(d)
    return out


def _jerk_box(lib):
    J = np.zeros(lib.N, dtype=lib.dtype)
    lib.lib.qm_plan_jerk_box(ctypes.c_void_p(J.ctypes.data))
    return J.astype(float)


def _differences(lib, events):
    """Replays ``events``; returns the largest differences from Python: plans (of their largest
    snap), commanded speeds (of omega_max), thrust (relative), torque (of its largest), R^d, the
    jerk box (m/s^3) and the acceleration box (m/s^2), and the branch mismatches."""
    d = dict(plan=0.0, rpm=0.0, thrust=0.0, torque=0.0, R=0.0, jerk=0.0, box=0.0, branch=0, saturated=0)
    lib.reset()
    for ev in events:
        if ev[0] == "plan":
            assert lib.plan(ev[1], ev[2], ev[3]) == 0
            p = ev[4]
            snaps = lib.plan_snaps()[1]
            shortcut = lib.plan_info()[0]
            d["branch"] += tuple(bool(s) for s in shortcut) != tuple(i == 0 for i in p.iterations)
            d["plan"] = max(d["plan"], float(np.max(np.abs(snaps - p.snaps))) / max(1.0, float(np.max(np.abs(p.snaps)))))
            d["jerk"] = max(d["jerk"], float(np.max(np.abs(_jerk_box(lib) - p.jerk_limits[:, 0]))))
            lo, hi = lib.plan_box()
            d["box"] = max(d["box"], float(np.max(np.abs(lo - p.accel_lo))), float(np.max(np.abs(hi - p.accel_hi))))
        else:
            code, out = lib.update(ev[1], ev[2], *ev[3])
            assert code == 0, code
            cmd = ev[4]
            d["rpm"] = max(d["rpm"], float(np.max(np.abs(np.array(out.rpm[:]) - cmd.rpm))) / PAPER.omega_max)
            d["thrust"] = max(d["thrust"], abs(out.thrust - cmd.thrust) / cmd.thrust)
            d["torque"] = max(d["torque"], float(np.max(np.abs(np.array(out.torque_B[:]) - cmd.torque_B)))
                              / max(1e-3, float(np.max(np.abs(cmd.torque_B)))))
            d["R"] = max(d["R"], float(np.max(np.abs(np.array(out.R_WB_des[:]).reshape(3, 3) - cmd.R_WB_des))))
            d["saturated"] += bool(out.saturated) != cmd.saturated
    return d


def test_the_recorded_flight_is_inverted_through_pitch_90_with_the_jerk_box_active(acro_recorded):
    """What the step-by-step test below covers: the desired thrust axis passes the horizontal
    and points down, |c| stays above C_MIN_FLOWN, every plan solves a QP on some axis, and some
    plans' jerks reach the jerk box (rows active at the optimum)."""
    events, _ = acro_recorded
    zz = np.array([ev[4].R_WB_des[2, 2] for ev in events if ev[0] == "update"])
    c = np.array([ev[4].thrust for ev in events if ev[0] == "update"]) / PAPER.mass
    assert zz.min() < -0.99 and np.any(np.abs(zz) < 0.05), (zz.min(), np.abs(zz).min())
    assert c.min() > C_MIN_FLOWN, c.min()
    plans = [ev[4] for ev in events if ev[0] == "plan"]
    assert all(any(p.iterations) for p in plans)
    active = [np.any(np.abs(p.states()[1:, :, 3]) >= p.jerk_limits * (1 - 1e-7)) for p in plans]
    assert sum(active) >= 5, sum(active)


def test_the_acrobatic_controller_in_c_is_the_python_law_step_by_step(acro_recorded, acro_built):
    """Double: plans, commands, thrust, torque and R^d within rtol = n kappa(H) gamma(N), the
    same branch (shortcut or QP) per axis and plan, the same saturation; the jerk box within
    rate_limit (rtol + gamma(8)) max|c| (it is rate_limit |c| of the previous plan's c) and the
    adaptive box within 8.7 rtol max|c| + gamma(16) Tm (test_export_c.py's adaptive-box bound).
    Float32: plans, commands and both boxes within FIRST_ORDER times the double build's
    difference (at least one ulp of the quantity's scale in double)."""
    events, inner = acro_recorded
    st = inner.mpc.settings
    n_plans = sum(ev[0] == "plan" for ev in events)
    rtol = n_plans * np.linalg.cond(inner.mpc.hessian) * gamma(st.N)
    c_max = max(float(np.max(np.abs(ev[4].accel_hi))) for ev in events if ev[0] == "plan") + 9.81
    Tm = st.thrust_fraction * PAPER.thrust_max / PAPER.mass
    got = {f32: _differences(CLibrary(acro_built[f32], st.N, float32=f32), events) for f32 in (False, True)}
    d64, d32 = got[False], got[True]
    assert d64["branch"] == 0 and d64["saturated"] == 0, d64
    for key in ("plan", "rpm", "thrust", "torque", "R"):
        assert d64[key] <= rtol, (key, d64[key], rtol)
    assert d64["jerk"] <= st.rate_limit * (rtol + gamma(8)) * c_max, d64["jerk"]
    assert d64["box"] <= 8.7 * rtol * c_max + gamma(16) * Tm, d64["box"]
    assert d32["branch"] == 0, d32
    for key, scale in (("plan", 1.0), ("rpm", 1.0), ("jerk", st.rate_limit * c_max), ("box", Tm)):
        assert d32[key] <= FIRST_ORDER * max(d64[key], 2.0 ** -52 * scale), (key, d32[key], d64[key])


T_LOOP = 1.0
"""s of Eq. (47) in the closed loop: the climb into the loop, to pitch 90 degrees (0.98 s),
with the largest float32 command difference of the 8 s flight (t = 0.945 s)."""


def test_the_acrobatic_c_controller_flies_the_python_controllers_loop(tmp_path):
    """Software in the loop over T_LOOP s: the double and the float32 build in quadmpc's Python
    loop against the Python controller, all three flights "ok". Double: the commanded speeds
    within LOOP_RTOL (1e-8) of omega_max, as on Eq. (45) (tests/test_export_c.py). Float32:
    within FIRST_ORDER times the double build's difference (the requirement's bound on the
    motor commands, docs/design/c-export.md "C export")."""
    from quadmpc.export.build import CController
    from quadmpc.export.sil import RPM_CMD_COLUMNS
    from quadmpc.scenarios import run_scenario
    sc, cfg = SCENARIOS["acrobatic"], SimConfig(t_final=T_LOOP)
    py = run_scenario(sc, "proposed", vehicle=PAPER, config=cfg)
    diff = {}
    for f32 in (False, True):
        c_ctrl = CController(scenario_controller(sc, "proposed", PAPER), tmp_path / str(f32), float32=f32)
        c = run_scenario(sc, c_ctrl, vehicle=PAPER, config=cfg)
        assert py.status == c.status == "ok", (py.status, c.status)
        assert c.log["solver_ok"].all()
        n = min(len(py.log), len(c.log))
        diff[f32] = max(float(np.max(np.abs(py.log[k][:n] - c.log[k][:n]))) for k in RPM_CMD_COLUMNS)
    assert diff[False] <= 1e-8 * PAPER.omega_max, diff
    assert diff[True] <= FIRST_ORDER * diff[False], diff
