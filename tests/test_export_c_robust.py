"""robust's per-step C (quadmpc.export.robust_filters) against the numba kernels it transcribes.

The recorded flight: 0.6 s of ``aggressive-disturbed`` (Eq. 45 with Table 6's observation
errors) flown by ``robust``, with one injected measurement fault (position garbage at
0.30-0.33 s, so that the guard rejects, predicts and takes the channel back). Its measurements
and the motor model's predicted speeds are replayed, step by step, into the Python kernels
(``guard_nb``, ``estimator_update_nb``, ``StateEstimator.predict``, ``robust_torque_nb`` minus
J alpha_d, ``thrust_nb``) and into the C, each step from the same state (the Python state written
into the C's before it), so that each comparison is one evaluation of the same formulas.

The bound (first-order round-off analysis, tests/roundoff.py's model). Each output entry y is
at most about 20 rounded operations deep from the step's inputs (the float32 build also
rounds the inputs, one more relative u each), and each operation's error is at most u times
the magnitude of what it combines; so |y_C - y_Py| <= K u S_y with K = ERR_OPS and S_y the
sum of the magnitudes that enter y, bounded from the inputs by the test (below, per quantity:
the states and measurements, the Kalman gains |P_jc| / var_c that multiply an innovation's
error, the terms of Eq. 27, the weighted thrust's slope in its weight). The same S_y with
u = 2^-53 (double) and u = 2^-24 (float32): to first order every rounding error is a multiple
of u, so the float32 bound is the double one times 2^29. The guard's decisions (accepted or
rejected, why, since when, its code) are discrete and must be equal.
"""
import math

import numpy as np
import pytest

from quadmpc.control.estimation import estimator_update_nb
from quadmpc.control.guard import guard_nb
from quadmpc.control.registry import make_controller
from quadmpc.control.robust import THRUST_MODES, robust_torque_nb, thrust_nb
from quadmpc.export.build import find_cc, undefined_symbols
from quadmpc.export.generator import ExportError
from quadmpc.export.robust_filters import (ROBUST_LIBM_DOUBLE, ROBUST_LIBM_FLOAT, RobustFiltersLibrary,
                                           build_robust_filters, export_robust_filters)
from quadmpc.interfaces import KERNEL_OK, measurement_buffers
from quadmpc.scenarios import SCENARIOS, _initial_state
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import G, PAPER

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no host C compiler (cc, gcc or clang)")

T_FLIGHT = 0.6
"""s of the recorded flight: 121 attitude steps, 13 plans."""
FAULT = "position:garbage@0.3-0.33"
"""The injected measurement fault: garbage positions for 6 steps (NaN or wild values)."""
ERR_OPS = 64
"""K of the bound: rounded operations per output entry (about 20) with margin 3."""
U64, U32 = 2.0 ** -53, 2.0 ** -24


class _Recorder:
    """Flies ``inner`` and records, per attitude step, (t, measurement, predicted speeds, command)."""

    def __init__(self, inner):
        self.inner, self.name, self.dt, self.plan_period = inner, inner.name, inner.dt, inner.plan_period
        self.steps, self.plans, self.events = [], [], []

    def reset(self):
        self.inner.reset()
        self.steps.clear()
        self.plans.clear()
        self.events.clear()

    def plan(self, t, meas, reference):
        self.plans.append(t)
        self.inner.plan(t, meas, reference)
        p = self.inner.plan_
        self.events.append(("plan", p.t0, p.Ts, np.array(p.states()[0]), np.array(p.snaps)))

    def update(self, t, meas, reference):
        rpm = np.array(self.inner.motors.rpm, dtype=float)
        cmd = self.inner.update(t, meas, reference)
        self.steps.append((t, meas, rpm, cmd))
        y = reference.sample(t)
        self.events.append(("update", t, meas, (y.yaw, y.yaw_rate, y.yaw_acc), cmd))
        return cmd


@pytest.fixture(scope="module")
def flight():
    sc = SCENARIOS["aggressive-disturbed"]
    ref = sc.make_reference()
    rec = _Recorder(make_controller("robust", PAPER))
    res = simulate(PAPER, rec, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=T_FLIGHT, fast_loop=False),
                   noise=sc.noise, seed=3, faults=[FAULT])
    assert res.status == "ok", res.status
    return rec


@pytest.fixture(scope="module", params=[False, True], ids=["double", "float32"])
def lib(request, tmp_path_factory):
    ctrl = make_controller("robust", PAPER)
    out = tmp_path_factory.mktemp("robust32" if request.param else "robust64")
    export_robust_filters(ctrl, out, float32=request.param)
    path = build_robust_filters(out)
    return RobustFiltersLibrary(path, ctrl.estimator.params.accel_lag + 1, request.param), request.param, path


def _raw(meas):
    mb = measurement_buffers()
    mb.p_W[:], mb.v_W[:], mb.a_W[:], mb.R_WB[:], mb.w_B[:] = meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B
    mb.valid[:] = np.asarray(meas.valid, dtype=float)
    return mb


def _inf(x):
    x = np.asarray(x, dtype=float)
    return float(np.max(np.abs(x[np.isfinite(x)]))) if np.any(np.isfinite(x)) else 0.0


def _diff(a, b):
    """max |a - b| of two arrays of the same values (any shapes); inf where one is NaN and the other not."""
    a, b = np.ravel(np.asarray(a, dtype=float)), np.ravel(np.asarray(b, dtype=float))
    if not np.array_equal(np.isnan(a), np.isnan(b)):
        return math.inf
    ok = ~np.isnan(a)
    return float(np.max(np.abs(a[ok] - b[ok]), initial=0.0))


def _gain_bound(P_prior, var):
    """|K_jc| of every sequential scalar update of channel c (measured with variance var_c),
    per state j: K_jc = P_jc / (P_cc + var_c) with P the covariance at that update, which is
    below the prior, so |P_jc| <= sqrt(P_jj P_cc) of the prior; and sqrt(x) / (x + var) <=
    1 / (2 sqrt(var)) gives the second bound. (states, channels)."""
    d = np.sqrt(np.abs(np.diag(P_prior)))
    var = np.asarray(var, dtype=float)
    return np.minimum(np.outer(d, d[:var.size]) / var[None, :], d[:, None] / (2.0 * np.sqrt(var))[None, :])


def _replay(flight, lib):
    """The step-by-step comparison; yields per step a dict of (difference, scale) pairs and the
    guard's decisions on both sides."""
    ctrl = make_controller("robust", PAPER)     # fresh Python kernels' state
    c, float32 = lib[0], lib[1]
    gk, gs = ctrl.guard.params, ctrl.guard.state
    ek, es = ctrl.estimator.params, ctrl.estimator.state
    law, ys = ctrl.attitude.params, ctrl.attitude.yaw_share
    mode, kv = THRUST_MODES.index(ctrl.robust_settings.thrust), ctrl.robust_settings.vertical_weight
    scalars = np.full(6, np.nan)
    c.reset()
    ctrl.guard.reset()
    ctrl.estimator.reset()
    plans = set(flight.plans)
    for t, meas, rpm, cmd in flight.steps:
        out = {}
        raw = _raw(meas)
        # the guard, from the same state
        c.set_guard_state(gs)
        prev = {n: np.array(getattr(gs.prev, n), dtype=float) for n in ("p_W", "v_W", "a_W", "R_WB", "w_B")}
        code_py = guard_nb(t, raw, gk, gs, rpm, scalars)
        code_c, _ = c.guard_step(t, c.meas(*raw), rpm)
        cg = c.guard_state()
        decisions = {"code": (code_py, code_c)}
        for n in ("since", "reason", "good", "t_ok", "motor_since", "saturation", "saturated_before"):
            decisions[n] = (np.array(getattr(gs, n), dtype=c.dtype).astype(float), cg[n])   # C's number type
        tau_scale = _inf(np.abs(gk.D[:3]) @ (rpm ** 2))
        thrust_scale = _inf(np.abs(gk.D[3]) @ (rpm ** 2))
        rate_scale = _inf(prev["w_B"]) + gk.dt * _inf(gk.J_inv) * 3 * (tau_scale + 3 * _inf(gk.J) * _inf(prev["w_B"]) ** 2)
        amod = thrust_scale / gk.mass + gk.g
        scales = {"p_W": _inf(prev["p_W"]) + gk.dt * (_inf(prev["v_W"]) + _inf(gs.meas.v_W)) + _inf(meas.p_W),
                  "v_W": _inf(prev["v_W"]) + gk.dt * (_inf(prev["a_W"]) + _inf(gs.meas.a_W)) + _inf(meas.v_W),
                  "a_W": _inf(prev["a_W"]) + 2 * amod + _inf(meas.a_W), "R_WB": 3.0, "w_B": rate_scale + _inf(meas.w_B)}
        for n, s in scales.items():
            out["guard " + n] = (_diff(np.asarray(getattr(gs.meas, n), dtype=float), cg["meas"][n]), s)
        L = gk.J @ gs.meas.w_B
        obs = gk.motor_gain * (_inf(L) + _inf(gs.L0) + _inf(gs.integral) + gk.dt * (tau_scale + 3 * _inf(L) * _inf(gs.meas.w_B)))
        out["guard residual"] = (_diff(gs.residual, cg["residual"]), obs)
        # the filters, from the same state and the Python guard's output
        valid = np.asarray(meas.valid, dtype=float) * np.isnan(gs.since)
        m = gs.meas
        c.set_estimator_state(es)
        before = {n: np.array(getattr(es, n), dtype=float) for n in ("p", "v", "d", "w", "alpha_d", "b", "eta", "P_t",
                                                                     "P_r", "P_s", "u_prev")}
        estimator_update_nb(t, m.p_W, m.v_W, m.a_W, m.R_WB, m.w_B, valid, rpm, ek, es)
        c.estimator_update(t, c.meas(m.p_W, m.v_W, m.a_W, m.R_WB, m.w_B, valid), rpm)
        ce = c.estimator_state()
        Pt = ek.F @ before["P_t"] @ ek.F.T + ek.Q_t
        Pr = ek.F @ before["P_r"] @ ek.F.T + ek.Q_r
        Kt, Kr = _gain_bound(Pt, ek.var[:3]), _gain_bound(Pr, ek.var[3:])
        u_mag = thrust_scale / ek.mass + ek.g
        alpha_mag = _inf(ek.J_inv) * 3 * (tau_scale + 3 * _inf(ek.J) * _inf(before["w"]) ** 2) + _inf(before["alpha_d"])
        # each channel's innovation: the magnitudes of the measurement and of the prediction it is taken against
        innov_t = np.array([_inf(m.p_W) + _inf(before["p"]) + ek.dt * (_inf(before["v"]) + ek.dt * u_mag),
                            _inf(m.v_W) + _inf(before["v"]) + ek.dt * (2 * u_mag + _inf(before["d"])),
                            _inf(m.a_W) + u_mag + _inf(before["d"])])
        innov_r = np.array([3.0, _inf(m.w_B) + _inf(before["w"]) + ek.dt * alpha_mag])
        for j, n in enumerate(("p", "v", "d")):
            s = _inf(before[n]) + _inf(getattr(es, n)) + Kt[j] @ innov_t + ek.dt * (_inf(before["v"]) + u_mag)
            out["filters " + n] = (_diff(getattr(es, n), ce[n]), s)
        for j, n in enumerate(("R", "w", "alpha_d")):
            s = (3.0 if n == "R" else _inf(before[n]) + _inf(getattr(es, n))) + Kr[j] @ innov_r + ek.dt * alpha_mag
            out["filters " + n] = (_diff(getattr(es, n), ce[n]), s)
        out["filters P_t"] = (_diff(es.P_t, ce["P_t"]), _inf(Pt) + _inf(before["P_t"]))
        out["filters P_r"] = (_diff(es.P_r, ce["P_r"]), _inf(Pr) + _inf(before["P_r"]))
        # the thrust-scale split, h = (u_T_i, e_i): |K_r| <= sqrt(P_rr) / (2 sqrt(r)) as above, on
        # innovations of d's size, and d's own error; |P h| <= sqrt(P_rr) sqrt(h' P h) <= |P| (|u_T| + 1)
        uT = u_mag
        Ps = _inf(np.asarray(before["P_s"]).reshape(4, 4) + np.diag(ek.split_q))
        Ks = math.sqrt(Ps) / (2.0 * math.sqrt(ek.split_r))
        split = (1 + Ks) * 3 * (_inf(before["b"]) + _inf(es.d) + uT * _inf(before["eta"]) + out["filters d"][1])
        out["filters b"] = (_diff(es.b, ce["b"]), split)
        out["filters eta"] = (_diff(es.eta, ce["eta"]), split)
        out["filters P_s"] = (_diff(es.P_s, ce["P_s"]), 3 * (Ps + Ks * Ps * (uT + 1)))
        # StateEstimator.predict at the plan times (the numpy form)
        if t in plans:
            c.set_estimator_state(es)
            for h in (0.0, 0.5 * ek.dt):
                p_py, v_py = ctrl.estimator.predict(t + h)
                p_c, v_c = c.estimator_predict(t + h)
                acc = _inf(es.u_prev) + _inf(es.d)
                out["predict p"] = (_diff(p_py, p_c), _inf(es.p) + h * (_inf(es.v) + h * acc) + _inf(p_py))
                out["predict v"] = (_diff(v_py, v_c), _inf(es.v) + h * acc + _inf(v_py))
        # Eq. (27) with the tilt/heading error on the estimate, minus J alpha_d
        R, w, ad = np.array(es.R), np.array(es.w), np.array(es.alpha_d)
        Rd, wd, dwd = cmd.R_WB_des, cmd.w_B_des, cmd.dw_B_des
        cols = tuple(tuple(float(x) for x in Rd[:, k]) for k in range(3))
        tq_py = np.array(robust_torque_nb(R, (w[0], w[1], w[2]), *cols, tuple(wd), tuple(dwd), law, ys)) - law.J @ ad
        tq_c = c.torque(R, w, Rd, wd, dwd, ad)
        we = _inf(wd) + _inf(w)
        rob = (math.pi * _inf(wd) * 3 + law.K2 * math.pi ** 2) / law.w_reg ** 2
        s_tq = (_inf(law.J) * 3 * (_inf(dwd) * 3 + law.h_max + (law.h_max / law.sign_boundary + law.K1 + rob) * we
                                   + law.K_R * math.pi + (we + 2 * law.K2 * math.pi) / law.w_reg ** 2 * we * 3
                                   + _inf(ad)) + 3 * _inf(law.J) * _inf(w) ** 2 * 3)
        out["torque"] = (_diff(tq_py, tq_c), s_tq)
        # the thrust for c = a - d + g e3 (the weighted law; its slope in the weight kv included)
        cvec = np.asarray(cmd.a_W_des, dtype=float) - np.asarray(es.d) + np.array([0.0, 0.0, G])
        T_py = thrust_nb(cvec, R, w, ek.dt, PAPER.mass, mode, False, kv)
        T_c = c.thrust(cvec, R, w)
        z = R @ np.array([ek.dt * w[1], -ek.dt * w[0], 1.0])
        z /= np.linalg.norm(z)
        p_, q_ = cvec[0] * z[0] + cvec[1] * z[1], z[0] ** 2 + z[1] ** 2
        slope = abs(PAPER.mass * (cvec[2] * z[2] * (kv * z[2] ** 2 + q_) - (kv * cvec[2] * z[2] + p_) * z[2] ** 2)
                    / (kv * z[2] ** 2 + q_) ** 2)
        from quadmpc.control.robust import ALIGNED_COS
        s_T = PAPER.mass * _inf(cvec) * 3 * (1 + kv) + slope * (kv - 1) / (ALIGNED_COS[0] - ALIGNED_COS[1])
        out["thrust"] = (_diff(T_py, T_c), s_T)
        yield t, out, decisions


@pytest.fixture(scope="module")
def replayed(flight, lib):
    return list(_replay(flight, lib)), lib[1]


def test_robusts_guard_in_c_decides_as_the_python_guard_on_a_faulty_flight(flight, replayed):
    steps, float32 = replayed
    rejected = 0
    for t, _, dec in steps:
        code_py, code_c = dec["code"]
        assert code_py == code_c == KERNEL_OK, (t, code_py, code_c)
        for n, (a, b) in dec.items():
            if n != "code":
                np.testing.assert_array_equal(a, b, err_msg=f"guard {n} at t={t}")
        rejected += int(not np.isnan(dec["since"][0][0]))
    assert rejected >= 6, "the injected garbage positions were not rejected"


def test_robusts_filters_guard_attitude_law_and_thrust_in_c_are_the_python_kernels_step_by_step(replayed):
    """Every compared quantity within K u S (module docstring), double and float32."""
    steps, float32 = replayed
    u = U32 if float32 else U64
    worst = {}
    for t, out, _ in steps:
        for name, (diff, scale) in out.items():
            ratio = diff / (ERR_OPS * u * scale)
            assert ratio <= 1.0, f"{name} at t={t}: |C - Python| = {diff:.3g} > {ERR_OPS} u S = {ERR_OPS * u * scale:.3g}"
            worst[name] = max(worst.get(name, 0.0), ratio)
    assert set(worst) >= {"guard p_W", "guard residual", "filters d", "filters R", "filters b", "predict p", "torque",
                          "thrust"}


def test_robusts_per_step_c_takes_only_the_named_libm_functions(lib):
    _, float32, path = lib
    libm = set(ROBUST_LIBM_FLOAT if float32 else ROBUST_LIBM_DOUBLE) | {"sincos", "sincosf"}
    toolchain = {"_ITM_deregisterTMCloneTable", "_ITM_registerTMCloneTable", "__cxa_finalize", "__gmon_start__"}
    extra = set(undefined_symbols(path)) - libm - toolchain
    assert not extra, extra


def test_robusts_per_step_export_refuses_another_controller(tmp_path):
    with pytest.raises(ExportError, match="is not robust"):
        export_robust_filters(make_controller("proposed", PAPER), tmp_path)


def _ulps(got, exact):
    """|got - exact| in units in the last place of the float32 result (exact in double)."""
    ref = exact.astype(np.float32)
    ulp = np.spacing(np.abs(ref)).astype(float)
    return np.abs(got.astype(float) - exact) / ulp


def test_the_float32_builds_own_atan2_and_hypot_are_accurate_to_three_ulp(tmp_path):
    """qm_robust_mathf.c against numpy in double over every quadrant and the axes. Bound: Cephes'
    atanf within 2 ulp, the quotient y/x's rounding (0.5 ulp, atan's relative condition <= 1)
    and the quadrant's +-pi (0.5 ulp of a result at least as large): 3 ulp. hypot: three
    roundings of sqrtf(x^2 + y^2), each at most 0.5 ulp relative: 1.5 ulp."""
    from quadmpc.export.generator import _TEMPLATES
    import ctypes
    import subprocess
    lib_path = tmp_path / "librobustmathf.so"
    subprocess.run([find_cc(), "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", f"-I{_TEMPLATES}",
                    str(_TEMPLATES / "qm_robust_mathf.c"), "-o", str(lib_path), "-lm"], check=True)
    lib = ctypes.CDLL(str(lib_path))
    for f in (lib.qm_atan2f, lib.qm_hypotf):
        f.restype, f.argtypes = ctypes.c_float, [ctypes.c_float, ctypes.c_float]
    ang = np.linspace(-math.pi, math.pi, 4001)
    r = np.array([1e-6, 1e-3, 0.3, 1.0, 7.0])
    y = (np.sin(ang)[None, :] * r[:, None]).astype(np.float32).ravel()
    x = (np.cos(ang)[None, :] * r[:, None]).astype(np.float32).ravel()
    y = np.concatenate([y, np.float32([0, 0, 1, -1, 0])])
    x = np.concatenate([x, np.float32([1, -1, 0, 0, 0])])
    got = np.array([lib.qm_atan2f(float(a), float(b)) for a, b in zip(y, x)], dtype=np.float32)
    exact = np.arctan2(y.astype(float), x.astype(float))
    assert np.max(_ulps(got, exact)) <= 3.0
    got = np.array([lib.qm_hypotf(float(a), float(b)) for a, b in zip(y, x)], dtype=np.float32)
    exact = np.hypot(y.astype(float), x.astype(float))
    ok = exact > 0
    assert np.max(_ulps(got[ok], exact[ok])) <= 1.5


def test_robusts_float32_per_step_c_on_a_cortex_m4_prints_the_host_builds_bits(tmp_path):
    """The float32 per-step C cross-built for the Cortex-M4F and replayed on qemu (1 s of the
    faulty flight) gives the host float32 build's torque and thrust bit for bit: IEEE single in
    the same order and the build's own sine, cosine, arc cosine, tanh, atan2 and hypot."""
    from quadmpc.export.mcu import have_mcu_toolchain
    from quadmpc.export.robust_filters import measure_robust_filters_mcu
    if have_mcu_toolchain():
        pytest.skip(f"needs {', '.join(have_mcu_toolchain())}")
    m = measure_robust_filters_mcu(seconds=1.0, faults=(FAULT,), out=tmp_path)
    assert m["status"] == "ok" and m["codes"] == ["code=0"]
    assert m["identical"] == m["calls"] == 201
    assert m["step"]["max"] > 0


@pytest.fixture(scope="module")
def torque_flight():
    """robust holding the paper's vehicle at a point through a body-x torque step of 0.45 m g l
    at 0.1 s: the motors' lag tilts it before the counter-torque builds up, and roll and pitch
    come before the thrust (``roll_pitch_thrust_nb`` moves the thrust) in the steps that follow."""
    from quadmpc.plant import Disturbance, make_state
    from quadmpc.references import WaypointReference
    torque = 0.45 * PAPER.mass * G * PAPER.arm
    ref = WaypointReference([0.0, 10.0], [[0, 0, 1.0], [0, 0, 1.0]])
    rec = _Recorder(make_controller("robust", PAPER))
    res = simulate(PAPER, rec, ref, make_state(p=(0, 0, 1)), SimConfig(t_final=T_FLIGHT, fast_loop=False),
                   disturbance=Disturbance(torque_B=lambda t: np.array([torque, 0.0, 0.0]) * (t >= 0.1)))
    assert res.status == "ok", res.status
    return rec


def test_the_torque_flight_moves_the_thrust_for_roll_and_pitch(torque_flight):
    """The flight the next test replays exercises roll and pitch before the thrust: at some steps
    the commanded thrust is not the one Eq. (43) would have been asked for by the thrust law
    (the commanded torque's roll and pitch need a thrust the law's is outside of)."""
    from quadmpc.control.allocation import roll_pitch_thrust_nb
    al = torque_flight.inner.allocator.arrays
    weight = PAPER.mass * G
    moved = 0
    for _, _, _, cmd in torque_flight.steps:
        tq = cmd.torque_B
        # a thrust the clip leaves alone maps to itself; one it moved is at an end of the range
        if roll_pitch_thrust_nb(tq[0], tq[1], 0.0, al, weight) == cmd.thrust or \
                roll_pitch_thrust_nb(tq[0], tq[1], 1e9, al, weight) == cmd.thrust:
            moved += 1
    assert moved >= 5, moved


@pytest.mark.parametrize("recorded", ["flight", "torque_flight"])
def test_robusts_attitude_step_in_c_is_robust_step_given_the_same_plans(recorded, request, tmp_path):
    """qm_robust_update (guard, filters, flatness of the plan less d at t and t + dt, the thrust
    law, Eq. (27), Eq. (43) within the reachable speeds, the motor lead) fed the recorded
    flight's plans and raw measurements, its own state carried from step to step, against the
    commands robust_step gave (the flight was flown by the compiled step). Double. Bound: each
    step adds at most K u S of round-off per quantity (the per-part bounds above, S <= omega_max
    for the speeds), the lead multiplies a speed's error by at most 1 / (1 - decay) and the
    filters, contractive, do not grow what they carry: over n steps n K u omega_max / (1 - decay),
    7.4e-7 RPM for the 121 steps; measured 0 (the same IEEE operations in the same order)."""
    from quadmpc.export.robust_filters import RobustAttitudeLibrary, build_robust_attitude, export_robust_attitude
    flight = request.getfixturevalue(recorded)
    ctrl = make_controller("robust", PAPER)
    assert flight.inner.compiled
    export_robust_attitude(ctrl, tmp_path)
    lib = RobustAttitudeLibrary(build_robust_attitude(tmp_path), ctrl.estimator.params.accel_lag + 1,
                                ctrl.mpc.settings.N)
    decay = ctrl.motors.params.decay
    n = sum(ev[0] == "update" for ev in flight.events)
    bound = n * ERR_OPS * U64 * PAPER.omega_max / (1.0 - decay)
    lib.reset()
    worst = [0.0, 0.0, 0.0, 0.0]
    for ev in flight.events:
        if ev[0] == "plan":
            assert lib.set_plan(*ev[1:]) == 0
            continue
        _, t, m, yaw, py = ev
        code, cmd, _ = lib.update(t, lib.meas(m.p_W, m.v_W, m.a_W, m.R_WB, m.w_B, np.asarray(m.valid, dtype=float)), *yaw)
        assert code == 0, (t, code)
        worst[0] = max(worst[0], _diff(cmd.rpm[:], py.rpm))
        worst[1] = max(worst[1], _diff(cmd.thrust, py.thrust))
        worst[2] = max(worst[2], _diff(cmd.torque_B[:], py.torque_B))
        worst[3] = max(worst[3], _diff(cmd.R_WB_des[:], py.R_WB_des))
    assert worst[0] <= bound, (worst, bound)
    # the thrust and torque likewise, n K u S: S the weighted thrust's m |c| (1 + kv) <= thrust_max (1 + kv),
    # and Eq. (27)'s terms at the flight's largest rates W and desired angular acceleration DW
    law = ctrl.attitude.params
    ups = [ev for ev in flight.events if ev[0] == "update"]
    W = max(_inf(ev[2].w_B) + _inf(ev[4].w_B_des) for ev in ups)
    DW = max(_inf(ev[4].dw_B_des) for ev in ups)
    s_tq = 3 * _inf(law.J) * (DW + law.h_max + (law.K1 + law.h_max / law.sign_boundary) * W + law.K_R * math.pi
                              + W * W)
    scale = n * ERR_OPS * U64
    assert worst[1] <= scale * PAPER.thrust_max * (1.0 + ctrl.robust_settings.vertical_weight), worst
    assert worst[2] <= scale * s_tq and worst[3] <= scale * 3.0, worst
