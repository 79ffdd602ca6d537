"""examples/crazyflie on the host: its unit and frame conversions and the whole out-of-tree controller.

The app is compiled with the host C compiler against stand-ins of the firmware headers
(tests/crazyflie_stubs, written from crazyflie-firmware 2026.08-2-g2a18fc29) and a fresh
``quadmpc export-c --vehicle crazyflie`` (double and float32), and driven through a small
harness that fills the firmware's structs by field name (tests/crazyflie_stubs/cf_harness.c).
Its conversions are checked against independent Python conversions (scipy's rotations, numpy's
deg2rad, the vehicle's rotor geometry).

Tolerances: the inputs are floats; in the double build every conversion is a few double
operations on them, exact to DBL_TOL = 1e-12 of values of order one (tens of roundings of 1.1e-16).
In the float32 build the same handful of operations (at most about 12 on values <= 1 in size
for R_WB, one product for the rest) round at 6e-8 each: F32_TOL = 12 * 2^-24 * 1.5 = 1.1e-6.
"""
import ctypes
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadmpc.export.build import C_FLAGS, find_cc
from quadmpc.export.generator import c_sources
from quadmpc.vehicle import get_vehicle

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "examples" / "crazyflie"
STUBS = Path(__file__).resolve().parent / "crazyflie_stubs"
CC = find_cc()
pytestmark = pytest.mark.skipif(CC is None, reason="no host C compiler (set CC or install cc/gcc/clang)")

DBL_TOL = 1e-12
F32_TOL = 12 * 2.0 ** -24 * 1.5
G_FW = float(np.float32(9.81))           # the firmware's GRAVITY_MAGNITUDE, 9.81f
MODE_DISABLE, MODE_ABS, MODE_VELOCITY = 0, 1, 2

F = ctypes.POINTER(ctypes.c_float)
D = ctypes.POINTER(ctypes.c_double)
I = ctypes.POINTER(ctypes.c_int)


def _build(tmp, float32, wrench_from_rpm=1, defines=()):
    out = tmp / ("f32" if float32 else "f64")
    cmd = [sys.executable, "-m", "quadmpc.cli", "export-c", "--vehicle", "crazyflie", "--out", str(out)]
    done = subprocess.run(cmd + (["--float32"] if float32 else []), capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert done.returncode == 0, done.stderr
    ours, daqp, incs = c_sources(out)
    inc = [f"-I{p}" for p in [*incs, STUBS, APP / "src"]]
    objs = []
    app = [APP / "src" / "cf_convert.c", APP / "src" / "quadmpc_controller.c", STUBS / "cf_harness.c"]
    for src in ours + daqp + app:
        obj = out / "obj" / (src.stem + ".o")
        obj.parent.mkdir(exist_ok=True)
        forced = ["-include", "qm_daqp_alloc.h"] if src in daqp else []
        # the firmware builds with -Wall -Wdouble-promotion -Werror (tools/kbuild/Makefile.kbuild)
        warn = ["-Wextra", "-Wdouble-promotion", "-Wmissing-braces", "-Werror"] if src in app else []
        # -O0: a quick build; the app and the export round alike at any level (-ffp-contract=off)
        cmd = [CC, *C_FLAGS, "-O0", *warn, "-fPIC", "-DCF_QM_HOST_TEST", f"-DCF_QM_WRENCH_FROM_RPM={wrench_from_rpm}",
               *defines, *inc, *forced, "-c", str(src), "-o", str(obj)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        objs.append(str(obj))
    lib = out / f"libcfapp{wrench_from_rpm}.so"
    done = subprocess.run([CC, "-shared", "-o", str(lib), *objs, "-lm"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    h = ctypes.CDLL(str(lib))
    for name, args, res in [("h_measurement", [F, D], None), ("h_rot_from_legacy_euler", [F, D], None),
                            ("h_yaw_reference", [F, I, ctypes.c_double, D, D], None),
                            ("h_reference_positions", [F, I, F, ctypes.c_double, D], None),
                            ("h_wrench_from_rpm", [D, D], ctypes.c_int),
                            ("h_ticks", [ctypes.c_double, ctypes.c_uint], ctypes.c_uint),
                            ("h_init", [], ctypes.c_int), ("h_step", [F, F, I, ctypes.c_uint, D], ctypes.c_int),
                            ("h_qm_n", [], ctypes.c_int), ("h_plan_period", [], ctypes.c_double),
                            ("h_dt", [], ctypes.c_double), ("h_real_size", [], ctypes.c_int),
                            ("cf_qm_errors", [], ctypes.c_uint), ("cf_qm_last_rpm", [D], None)]:
        fn = getattr(h, name)
        fn.argtypes, fn.restype = args, res
    return h


@pytest.fixture(scope="module", params=[False, True], ids=["double", "float32"])
def app(request, tmp_path_factory):
    h = _build(tmp_path_factory.mktemp("cfapp"), request.param)
    assert h.h_real_size() == (4 if request.param else 8)
    return h, (F32_TOL if request.param else DBL_TOL)


def _f(vals):
    a = np.ascontiguousarray(vals, dtype=np.float32)
    return a, a.ctypes.data_as(F)


def _d(n):
    a = np.zeros(n)
    return a, a.ctypes.data_as(D)


def _i(vals):
    a = np.ascontiguousarray(vals, dtype=np.int32)
    return a, a.ctypes.data_as(I)


def _state(q_xyzw, p=(0.0, 0.0, 1.0), v=(0.0, 0.0, 0.0), acc_g=(0.0, 0.0, 0.0), gyro_dps=(0.0, 0.0, 0.0)):
    """The state as the Kalman estimator writes it (kalman_core.c): Z-Y-X angles with pitch negated."""
    q = np.asarray(q_xyzw, float) / np.linalg.norm(q_xyzw)
    yaw, pitch, roll = Rotation.from_quat(q).as_euler("ZYX", degrees=True)
    return np.concatenate([p, v, acc_g, q, [roll, -pitch, yaw], gyro_dps])


def _hover_setpoint(p=(0.0, 0.0, 1.0), yaw_deg=0.0):
    return np.concatenate([p, [0, 0, 0], [0, 0, 0], [yaw_deg, 0.0], [0, 0, 0, 1]])


@pytest.mark.long   # among the slowest (docs/design/test-suite.md "Measurements")
def test_measurement_converts_units_quaternion_order_and_legacy_pitch(app):
    h, tol = app
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        s = _state(q, p=rng.uniform(-3, 3, 3), v=rng.uniform(-2, 2, 3), acc_g=rng.uniform(-1, 1, 3),
                   gyro_dps=rng.uniform(-500, 500, 3))
        s32, sp = _f(s)
        out, op = _d(21)
        h.h_measurement(sp, op)
        s = s32.astype(float)                      # what the firmware holds
        np.testing.assert_allclose(out[0:3], s[0:3], rtol=tol, atol=tol)
        np.testing.assert_allclose(out[3:6], s[3:6], rtol=tol, atol=tol)
        np.testing.assert_allclose(out[6:9], s[6:9] * G_FW, rtol=tol, atol=tol * 10)
        R_want = Rotation.from_quat(s[9:13]).as_matrix()          # scipy: scalar-last [x, y, z, w]
        np.testing.assert_allclose(out[9:18].reshape(3, 3), R_want, atol=tol * 4)
        np.testing.assert_allclose(out[18:21], np.deg2rad(s[16:19]), rtol=tol, atol=tol)
        R_legacy, rp = _d(9)
        h.h_rot_from_legacy_euler(sp, rp)
        # the legacy angles give the same attitude: rounding of the float degrees (6e-8 relative
        # of up to 180 deg, i.e. 2e-7 rad) bounds the difference
        np.testing.assert_allclose(R_legacy.reshape(3, 3), R_want, atol=2e-7 * 3 + tol * 10)


def test_a_nose_down_pitch_is_a_positive_rotation_about_body_y(app):
    """Rotating about +y (y left) by +10 deg tilts the thrust axis towards +x: nose down; the
    legacy state->attitude.pitch reads -10 deg there (kalman_core.c negates pitch)."""
    h, tol = app
    q = Rotation.from_euler("y", 10.0, degrees=True).as_quat()
    s = _state(q)
    assert s[14] == pytest.approx(-10.0)
    _, sp = _f(s)
    out, op = _d(21)
    h.h_measurement(sp, op)
    z_b = out[9:18].reshape(3, 3)[:, 2]
    assert z_b[0] == pytest.approx(math.sin(math.radians(10.0)), abs=1e-6) and z_b[2] > 0.98


def test_reference_positions_per_axis_mode(app):
    h, tol = app
    n, Tp = h.h_qm_n(), h.h_plan_period()
    horizon = 0.5
    v = _hover_setpoint(p=(1.0, -2.0, 1.5))
    v[3:6] = (0.4, 0.0, -0.2)
    v[6:9] = (0.3, 0.0, 0.1)
    s = _state([0, 0, 0, 1], p=(0.2, -1.7, 1.1))
    vv, vp = _f(v)
    ss, spp = _f(s)
    vv, ss = vv.astype(float), ss.astype(float)
    taus = (np.arange(n) + 1) * Tp
    ta = np.minimum(taus, horizon)
    for modes, want in [
        ((MODE_ABS,) * 3, vv[0:3] + np.outer(taus, vv[3:6]) + np.outer(ta ** 2 / 2 + ta * (taus - ta), vv[6:9])),
        ((MODE_VELOCITY,) * 3, ss[0:3] + np.outer(taus, vv[3:6])),
        ((MODE_DISABLE, MODE_DISABLE, MODE_ABS),
         np.column_stack([np.full(n, ss[0]), np.full(n, ss[1]),
                          vv[2] + taus * vv[5] + (ta ** 2 / 2 + ta * (taus - ta)) * vv[8]]))]:
        _, mp = _i([*modes, MODE_DISABLE, MODE_DISABLE])
        out, op = _d(3 * n)
        h.h_reference_positions(vp, mp, spp, horizon, op)
        np.testing.assert_allclose(out.reshape(n, 3), want, rtol=tol * 10, atol=tol * 10)


def test_yaw_reference_from_degrees_rates_and_the_setpoint_quaternion(app):
    h, tol = app
    v = _hover_setpoint(yaw_deg=30.0)
    v[10] = 90.0                                         # attitudeRate.yaw, deg/s
    q = Rotation.from_euler("ZYX", [50.0, 20.0, -15.0], degrees=True).as_quat()
    v[11:15] = q
    vv, vp = _f(v)
    hold = np.array([0.25])
    for modes, want in [((MODE_ABS, MODE_DISABLE), (math.radians(30.0), math.radians(90.0))),
                        ((MODE_VELOCITY, MODE_DISABLE), (0.25 + math.radians(90.0) * 0.005, math.radians(90.0))),
                        ((MODE_DISABLE, MODE_DISABLE), (0.25, 0.0))]:
        hold[0] = 0.25
        _, mp = _i([MODE_ABS, MODE_ABS, MODE_ABS, *modes])
        out, op = _d(3)
        h.h_yaw_reference(vp, mp, 0.005, hold.ctypes.data_as(D), op)
        np.testing.assert_allclose(out, [*want, 0.0], atol=1e-6)
        assert hold[0] == pytest.approx(want[0], abs=1e-6)
    # from the quaternion: the heading of Eq. (35), x_c(yaw) orthogonal to the body y axis
    _, mp = _i([MODE_ABS, MODE_ABS, MODE_ABS, MODE_DISABLE, MODE_ABS])
    out, op = _d(3)
    h.h_yaw_reference(vp, mp, 0.005, hold.ctypes.data_as(D), op)
    R = Rotation.from_quat(vv.astype(float)[11:15]).as_matrix()
    x_c = np.array([math.cos(out[0]), math.sin(out[0]), 0.0])
    assert abs(x_c @ R[:, 1]) < 1e-6 and x_c @ R[:, 0] > 0.0
    assert out[1] == pytest.approx(math.radians(90.0), rel=1e-6)


def _rotor_wrench(veh, rpm):
    """The vehicle's rotors: T = sum k_f w^2, tau = sum r_i x (0, 0, k_f w_i^2) - s_i k_n w_i^2 e3."""
    pos, spins = np.asarray(veh.rotor_positions), np.asarray(veh.rotor_spins)
    f = veh.k_f * rpm ** 2
    tau = sum(np.cross(r, [0.0, 0.0, fi]) for r, fi in zip(pos, f)) - (spins * veh.k_n * rpm ** 2).sum() * np.array([0, 0, 1.0])
    return f.sum(), tau


def _wrench_bound(veh, tol):
    """The elimination's error relative to |wrench|: 10 cond(D) 4 eps of the working precision."""
    eps = 2.0 ** -24 if tol > DBL_TOL else 2.0 ** -53
    return 10 * np.linalg.cond(veh.mixer) * 4 * eps


def test_wrench_from_rpm_is_the_vehicles_rotor_model(app):
    h, tol = app
    veh = get_vehicle("crazyflie")
    rng = np.random.default_rng(5)
    bound = _wrench_bound(veh, tol)
    for _ in range(20):
        rpm = rng.uniform(veh.omega_min, veh.omega_max, 4)
        T, tau = _rotor_wrench(veh, rpm)
        out, op = _d(4)
        assert h.h_wrench_from_rpm(np.ascontiguousarray(rpm).ctypes.data_as(D), op) == 0
        assert out[0] == pytest.approx(T, rel=bound)
        scale = np.linalg.norm(np.concatenate([tau, [T]]))
        np.testing.assert_allclose(out[1:], tau, atol=bound * scale)


def test_ticks_are_whole_numbers_of_the_1khz_loop(app):
    h, _ = app
    assert h.h_ticks(h.h_dt(), 1000) == round(h.h_dt() * 1000) >= 1
    assert h.h_ticks(h.h_plan_period(), 1000) == round(h.h_plan_period() * 1000)
    assert h.h_ticks(0.0025, 1000) == 0 and h.h_ticks(0.0, 1000) == 0


def _fly(h, s, v, modes, ticks):
    ss, sp = _f(s)
    vv, vp = _f(v)
    _, mp = _i(modes)
    outs = []
    for tick in ticks:
        out, op = _d(4)
        mode = h.h_step(sp, vp, mp, tick, op)
        outs.append((mode, out.copy()))
    return outs


def test_the_app_hovers_with_the_weight_and_no_torque(app):
    h, tol = app
    assert h.h_init() == 1
    veh = get_vehicle("crazyflie")
    outs = _fly(h, _state([0, 0, 0, 1]), _hover_setpoint(), [MODE_ABS] * 3 + [MODE_ABS, MODE_DISABLE],
                range(1000, 1200))
    assert h.cf_qm_errors() == 0
    for mode, out in outs:
        assert mode == 1 and np.all(np.isfinite(out))          # controlModeForceTorque
        # at rest at the setpoint: the plan is zero snap and the motors stay at hover speed
        assert out[0] == pytest.approx(veh.mass * 9.81, rel=1e-5)
        assert np.max(np.abs(out[1:])) < 1e-9 * veh.mass * 9.81 * veh.arm + 1e-7 * (tol > DBL_TOL)


def test_the_app_holds_its_output_between_updates_and_stops_without_z(app):
    h, _ = app
    assert h.h_init() == 1
    s = _state([0, 0, 0, 1], p=(-0.3, 0.0, 1.0))
    outs = _fly(h, s, _hover_setpoint(), [MODE_ABS] * 3 + [MODE_ABS, MODE_DISABLE], range(500, 520))
    period = round(h.h_dt() * 1000)
    for k, (_, out) in enumerate(outs):
        np.testing.assert_array_equal(out, outs[k - k % period][1])
    assert not np.array_equal(outs[0][1], outs[period][1])     # a new update every QM_DT
    mode, out = _fly(h, s, _hover_setpoint(), [MODE_ABS, MODE_ABS, MODE_DISABLE, MODE_ABS, MODE_DISABLE], [520])[0]
    assert mode == 1 and np.all(out == 0.0)


@pytest.mark.parametrize("offset, axis, sign", [((-0.3, 0.0, 1.0), 2, +1),    # behind in x: pitch nose down (+tau_y)
                                                ((0.0, -0.3, 1.0), 1, -1),    # right of it (y < 0): roll left (-tau_x)
                                                ((0.0, 0.0, 1.0), 3, +1)])    # yaw setpoint +20 deg: +tau_z
def test_the_app_turns_towards_the_setpoint_in_the_firmwares_body_frame(app, offset, axis, sign):
    h, _ = app
    assert h.h_init() == 1
    yaw = 20.0 if axis == 3 else 0.0
    outs = _fly(h, _state([0, 0, 0, 1], p=offset), _hover_setpoint(yaw_deg=yaw),
                [MODE_ABS] * 3 + [MODE_ABS, MODE_DISABLE], [100])
    out = outs[0][1]
    others = [i for i in (1, 2, 3) if i != axis]
    assert sign * out[axis] > 0.0
    assert np.all(np.abs(out[others]) < 1e-3 * abs(out[axis]))


def test_kbuild_of_the_export_lists_every_c_source(tmp_path):
    """export.mk writes the export and its Kbuild files; every C source of the export is built."""
    if shutil.which("make") is None:
        pytest.skip("no make")
    quadmpc = f"{sys.executable} -m quadmpc.cli"
    out = tmp_path / "export"
    done = subprocess.run(["make", "-s", "-f", str(APP / "export.mk"), f"QUADMPC={quadmpc}", f"EXPORT={out}"],
                          capture_output=True, text=True, cwd=APP, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert done.returncode == 0, done.stderr
    listed = set()
    for kb in out.rglob("Kbuild"):
        for line in kb.read_text().splitlines():
            if line.startswith("obj-y"):
                listed |= {str((kb.parent / o).with_suffix(".c").relative_to(out))
                           for o in line.split("+=")[1].split() if o.endswith(".o")}
    ours, daqp, _ = c_sources(out)
    assert listed == {str(p.relative_to(out)) for p in ours + daqp}
    assert "-include qm_daqp_alloc.h" in (out / "daqp" / "src" / "Kbuild").read_text()


def test_the_apps_wrench_is_that_of_the_commanded_motor_speeds_when_they_saturate(app):
    """Tilted 60 deg and spinning: the allocation saturates and the motor lead acts, so the
    output is the wrench of the export's motor commands, not the attitude law's request."""
    h, tol = app
    veh = get_vehicle("crazyflie")
    assert h.h_init() == 1
    q = Rotation.from_euler("x", 60.0, degrees=True).as_quat()
    _, out = _fly(h, _state(q, gyro_dps=(300.0, -200.0, 100.0)), _hover_setpoint(),
                  [MODE_ABS] * 3 + [MODE_ABS, MODE_DISABLE], [100])[0]
    rpm, rp = _d(4)
    h.cf_qm_last_rpm(rp)
    assert np.any(np.isclose(rpm, veh.omega_max, rtol=1e-6)) or np.any(np.isclose(rpm, veh.omega_min, rtol=1e-6))
    T, tau = _rotor_wrench(veh, rpm)
    scale = np.linalg.norm(np.concatenate([tau, [T]]))
    # the float output of a real_t wrench: + one float rounding of each component
    np.testing.assert_allclose(out, [T, *tau], atol=(_wrench_bound(veh, tol) + 2.0 ** -24) * scale)


def _firmware_state(x):
    """quadmpc's plant state as the Kalman estimator would report it (quaternion x, y, z, w)."""
    from quadmpc.plant import P, Q, V, W
    qw, qx, qy, qz = x[Q]
    return _state([qx, qy, qz, qw], p=x[P], v=x[V], gyro_dps=np.degrees(x[W]))


def test_the_app_flies_quadmpcs_plant_to_a_step_setpoint(app):
    """Closed loop on quadmpc's own plant (RK4 at the update period, the crazyflie vehicle): the
    app's wrench is turned into motor speeds as the firmware's power distribution would, by the
    vehicle's exact inverse mixer, clipped. A 0.5 m step in x settles; a wrong sign anywhere in
    the conversions diverges. Measured 2026-12-20: 3.6 cm overshoot, 2 cm off at 3 s, z within
    1.2 mm (docs/design/crazyflie.md); the bounds leave room for other compilers' rounding."""
    from quadmpc.plant import P, make_state, rk4_step
    h, _ = app
    veh = get_vehicle("crazyflie")
    D_inv = np.linalg.inv(veh.mixer)
    assert h.h_init() == 1
    x = make_state(p=(0.0, 0.0, 1.0), vehicle=veh)
    sp = _hover_setpoint(p=(0.5, 0.0, 1.0))
    period = round(h.h_dt() * 1000)
    xs = []
    for tick in range(0, 3000, period):          # the app's output is held between its updates
        _, out = _fly(h, _firmware_state(x), sp, [MODE_ABS] * 3 + [MODE_ABS, MODE_DISABLE], [tick])[0]
        w2 = np.clip(D_inv @ np.array([out[1], out[2], out[3], out[0]]), veh.omega_min ** 2, veh.omega_max ** 2)
        x = rk4_step(tick / 1000, x, np.sqrt(w2), period / 1000, veh)
        xs.append(x[P].copy())
    xs = np.array(xs)
    assert h.cf_qm_errors() == 0
    assert np.max(xs[:, 0]) < 0.5 + 0.1                       # overshoot below 10 cm
    assert np.linalg.norm(xs[-1] - [0.5, 0.0, 1.0]) < 0.05     # within 5 cm at 3 s
    assert np.max(np.abs(xs[:, 2] - 1.0)) < 0.01 and np.max(np.abs(xs[:, 1])) < 1e-3


def _kbuild_objects(top):
    """(C source, ccflags-y of its folder) of every object a Kbuild tree under ``top`` lists:
    ``obj-y += x.o`` builds x.c, ``obj-y += sub/`` descends (the firmware's kbuild rules; a
    folder's ccflags-y apply to its own objects)."""
    text = (top / "Kbuild").read_text().splitlines()
    flags = [w for line in text if line.startswith("ccflags-y") for w in line.split("+=", 1)[1].split()]
    out = []
    for line in text:
        if line.startswith("obj-y"):
            for o in line.split("+=", 1)[1].split():
                out += _kbuild_objects(top / o) if o.endswith("/") else [((top / o).with_suffix(".c"), flags)]
    return out


def test_the_app_as_its_kbuild_lists_it_links_and_hovers_on_a_cortex_m4(tmp_path):
    """The app with today's float32 export, cross-compiled with arm-none-eabi-gcc and the
    firmware's flags exactly as its Kbuild files list the objects (a source missing from the
    lists is an undefined symbol at the link), linked with --gc-sections and run on qemu's
    STM32F405: the self-test passes and at rest at a hover setpoint the output is the weight,
    to float32 rounding (F32_TOL), with no torque beyond float32 round-off of the wrench."""
    from quadmpc.export.build import M4_FLAGS
    from quadmpc.export.generator import _TEMPLATES
    missing = [t for t in ("arm-none-eabi-gcc", "make") if shutil.which(t) is None]
    if missing:
        pytest.skip(f"needs {', '.join(missing)}")
    src = tmp_path / "src"
    shutil.copytree(APP / "src", src)
    quadmpc = f"{sys.executable} -m quadmpc.cli"
    done = subprocess.run(["make", "-s", "-f", str(APP / "export.mk"), f"QUADMPC={quadmpc}", f"EXPORT={src / 'export'}"],
                          capture_output=True, text=True, cwd=APP, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert done.returncode == 0, done.stderr
    inc = [f"-I{p}" for p in (src, src / "export", src / "export" / "daqp" / "include", STUBS)]
    # the firmware's -Werror and warnings (Makefile, tools/kbuild) on the app's own sources
    warn = ["-Wall", "-Wextra", "-Wdouble-promotion", "-Wmissing-braces", "-Werror"]
    objs = []
    listed = _kbuild_objects(src)
    assert {s.name for s, _ in listed} >= {"app_main.c", "quadmpc_controller.c", "qm_mathf.c", "daqp.c"}
    for s, flags in listed + [(STUBS / "cf_harness.c", []), (STUBS / "cf_m4_main.c", []),
                              (_TEMPLATES / "qm_m4_start.c", [])]:
        obj = tmp_path / "obj" / (s.stem + ".o")
        obj.parent.mkdir(exist_ok=True)
        mine = warn if s.parent == src else []
        cmd = ["arm-none-eabi-gcc", *M4_FLAGS, *mine, "-DCF_QM_HOST_TEST", *inc, *flags, "-c", str(s), "-o", str(obj)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        assert done.returncode == 0, f"{s.name}: {done.stderr}"
        objs.append(str(obj))
    elf = tmp_path / "cfapp.elf"
    done = subprocess.run(["arm-none-eabi-gcc", *M4_FLAGS, "--specs=rdimon.specs", "--specs=nano.specs",
                           f"-T{_TEMPLATES / 'qm_m4.ld'}", "-Wl,--gc-sections", "-o", str(elf), *objs, "-lm"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    if shutil.which("qemu-system-arm") is None:
        pytest.skip("linked; qemu-system-arm is not installed to run it")
    from quadmpc.export.build import run_qemu
    line = [x for x in run_qemu(elf, timeout=120).splitlines() if x.startswith("init=")]
    assert len(line) == 1, line
    got = dict(w.split("=") for w in line[0].split())
    assert got["init"] == "1" and got["mode"] == "1" and got["errors"] == "0"
    veh = get_vehicle("crazyflie")
    thrust, torque = (float(np.frombuffer(bytes.fromhex(got[k])[::-1], dtype=np.float32)[0]) for k in ("thrust", "torque"))
    assert thrust == pytest.approx(veh.mass * 9.81, rel=F32_TOL)
    assert torque < F32_TOL * veh.mass * 9.81 * veh.arm
