"""``robust``'s per-step parts in C: the measurement guard, the filters, Eq. (27) with the
tilt/heading error and the disturbance torque, and the thrust law.

:func:`export_robust_filters` writes ``quadmpc_robust_filters.c``/``.h`` (templates, transcribed
from :func:`~quadmpc.control.guard.guard_nb`, :func:`~quadmpc.control.estimation.estimator_update_nb`,
:meth:`~quadmpc.control.estimation.StateEstimator.predict`,
:func:`~quadmpc.control.robust.robust_torque_nb` and :func:`~quadmpc.control.robust.thrust_nb`)
and ``qm_robust_tables.c``/``.h`` (every number, generated from the controller's
:class:`~quadmpc.control.guard.GuardParams`, :class:`~quadmpc.control.estimation.EstimatorParams`,
:class:`~quadmpc.control.attitude.LawParams` and :class:`~quadmpc.control.robust.RobustSettings`),
with ``qm_config.h`` (``real_t``) and, in float32, ``qm_mathf.c``. :class:`RobustFiltersLibrary`
loads a host build with ctypes. docs/design/c-export.md "robust in C: the filters, the guard and
the attitude law" says what of ``robust``'s export this is and what it is not (the plan).
"""
from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..interfaces import KERNEL_OK, LOST_TRACKING_BASE, MOTOR_FAULT_BASE, SENSOR_FAULT_BASE
from .generator import _TEMPLATES, LOG_NEAR_PI_FLOAT32, MATHF, ExportError
from .toolchain import C_FLAGS, find_cc

__all__ = ["export_robust_filters", "build_robust_filters", "RobustFiltersLibrary", "ROBUST_LIBM_DOUBLE",
           "ROBUST_LIBM_FLOAT", "robust_filters_sources", "export_robust_attitude", "build_robust_attitude",
           "RobustAttitudeLibrary", "CRobustAttitude"]

ROBUST_LIBM_DOUBLE = ("sqrt", "sin", "cos", "acos", "tanh", "atan2", "hypot")
ROBUST_LIBM_FLOAT = ("sqrtf",)
"""The libm functions robust's per-step C calls (float32: sine, cosine, arc cosine and tanh are
qm_mathf.c's own, as in proposed's export, atan2 and hypot qm_robust_mathf.c's)."""

_LITERALS = {
    # constants of the numba kernels the C transcribes, named where they are used
    "QM_R_EXP_SMALL": (1e-12, "so3.exp_so3_tuple: below this |p|^2 Rodrigues' coefficients are series"),
    "QM_R_LOG_SMALL": (1e-4, "so3.angle_log_nb: below this angle log(R) uses its series"),
    "QM_R_PI": (math.pi, "pi"),
    "QM_R_MOVED_RTOL": (1e-12, "guard._moved: a prediction moved by more than this relative to 1 + |prev|"),
    "QM_R_TILT_SMALL": (1e-12, "robust.tilt_yaw_error_nb: below this |e3 x R_e e3| the tilt axis is fixed"),
    "QM_R_C_SMALL": (1e-3, "robust.robust_desired_nb: below this |c| (m/s^2) the thrust is flatness's"),
}


def _number(x):
    """A double as C source that reads back exactly; +-inf as C99's INFINITY."""
    x = float(x)
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    if math.isnan(x):
        raise ExportError("export-c: a table entry of robust's filters is NaN")
    r = repr(x)
    return r if ("e" in r or "." in r) else r + ".0"


def _real(name, value, comment):
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return f"const real_t {name}", f"/* {comment} */\nconst real_t {name} = {_number(arr)};\n"
    flat = arr.ravel()
    body = ",\n    ".join(", ".join(_number(v) for v in flat[i:i + 4]) for i in range(0, len(flat), 4))
    return (f"const real_t {name}[{len(flat)}]",
            f"/* {comment} */\nconst real_t {name}[{len(flat)}] = {{\n    {body}\n}};\n")


def _int(name, value, comment):
    return f"const int {name}", f"/* {comment} */\nconst int {name} = {int(value)};\n"


def _same(what, *values):
    first = np.asarray(values[0], dtype=float)
    for v in values[1:]:
        if not np.array_equal(first, np.asarray(v, dtype=float)):
            raise ExportError(f"export-c: robust's guard, filters and attitude law disagree on {what}")
    return first


def _check(ctrl):
    from ..control.robust import RobustController
    if not isinstance(ctrl, RobustController):
        raise ExportError(f"export-c: robust's filters: controller {getattr(ctrl, 'name', ctrl)!r} is not robust")
    if ctrl.continuous_branch:
        raise ExportError("export-c: robust's filters: inverted flight (the thrust law's inverted branch) is not exported")


def _tables(ctrl, float32):
    """(declarations, definitions) of every number of robust's per-step C."""
    from ..control.flatness import flat_params
    from ..control.robust import ALIGNED_COS, THRUST_MODES, VERTICAL_MIN_COS
    _check(ctrl)
    g, e, law, rs = ctrl.guard.params, ctrl.estimator.params, ctrl.attitude.params, ctrl.robust_settings
    flat = flat_params(ctrl.vehicle.mass)
    mass = _same("the mass", g.mass, e.mass, flat.mass)
    dt = _same("the attitude step", g.dt, e.dt, ctrl.dt)
    grav = _same("g", g.g, e.g, flat.g)
    J = _same("the inertia", g.J, e.J, law.J)
    J_inv = _same("the inverse inertia", g.J_inv, e.J_inv)
    D = _same("the mixer", g.D, e.D)
    rows = [
        _real("QM_R_DT", dt, "the attitude step, s (guard, filters, thrust law)"),
        _real("QM_R_MASS", mass, "mass, kg"),
        _real("QM_R_G", grav, "gravity, m/s^2"),
        _real("QM_R_J", J, "J, kg m^2, row by row"),
        _real("QM_R_J_INV", J_inv, "J^-1, row by row"),
        _real("QM_R_D", D, "the mixer D of Eq. (3), [tau; T] = D omega^2, row by row, N m / RPM^2"),
        # the guard (GuardParams)
        _real("QM_R_GATE", g.gate, "guard: distance allowed from the prediction per channel (m, m/s, m/s^2, rad, rad/s)"),
        _real("QM_R_GATE_RATE", g.gate_rate, "guard: growth of the gate per second of prediction"),
        _real("QM_R_MAX_PREDICT", g.max_predict, "guard: seconds of prediction before a used channel stops"),
        _real("QM_R_USES", g.uses, "guard: 1 where the controller uses the channel"),
        _real("QM_R_REACCEPT_STEPS", g.reaccept_steps, "guard: plausible values in a row to take a channel again"),
        _real("QM_R_MOTOR_GAIN", g.motor_gain, "guard: momentum observer bandwidth, 1/s"),
        _real("QM_R_MOTOR_STOP_SHARE", g.motor_stop_share, "guard: a motor's missing share that stops"),
        _real("QM_R_MOTOR_OFF_SHARE", g.motor_off_share, "guard: a motor's missing share called off"),
        _real("QM_R_MOTOR_FIT", g.motor_fit, "guard: cosine^2 the motor must explain of the residual"),
        _real("QM_R_MOTOR_MIN_U", g.motor_min_u, "guard: squared speed below which a motor is not judged, RPM^2"),
        _real("QM_R_MOTOR_CONFIRM", g.motor_confirm, "guard: seconds a motor fault must last"),
        _real("QM_R_MOTOR_THRUST_ALPHA", g.motor_thrust_alpha, "guard: per-step gain of the thrust residual"),
        _real("QM_R_MOTOR_BASELINE_ALPHA", g.motor_baseline_alpha, "guard: per-step gain of its baseline"),
        _real("QM_R_MOTOR_THRUST_AGREE", g.motor_thrust_agree, "guard: agreement of thrust and torque residuals"),
        _real("QM_R_OMEGA_LO", g.omega_lo, "guard: a motor at or below this speed is saturated, RPM"),
        _real("QM_R_OMEGA_HI", g.omega_hi, "guard: a motor at or above this speed is saturated, RPM"),
        _real("QM_R_SATURATION_LOST", g.saturation_lost, "guard: saturated this long names lost tracking, s"),
        _real("QM_R_SATURATION_GAP", g.saturation_gap, "guard: gaps shorter than this do not end a saturation, s"),
        _int("QM_R_SENSOR_FAULT_BASE", SENSOR_FAULT_BASE, "codes: SENSOR_FAULT_BASE + 4 channel + reason"),
        _int("QM_R_MOTOR_FAULT_BASE", MOTOR_FAULT_BASE, "codes: MOTOR_FAULT_BASE + 2 motor + (off)"),
        _int("QM_R_LOST_TRACKING_BASE", LOST_TRACKING_BASE, "codes: LOST_TRACKING_BASE + channel"),
        # the filters (EstimatorParams)
        _real("QM_R_F", e.F, "filters: F of the chain [x, x', d] over a step"),
        _real("QM_R_Q_T", e.Q_t, "filters: process noise of the translation"),
        _real("QM_R_Q_R", e.Q_r, "filters: process noise of the rotation"),
        _real("QM_R_VAR", e.var, "filters: measurement variances (position ... rate)"),
        _real("QM_R_VAR_D0", e.var_d0, "filters: initial disturbance variance"),
        _int("QM_R_USE_ACCEL", bool(e.use_accel), "filters: use the measured acceleration"),
        _real("QM_R_SPLIT_Q", e.split_q, "thrust scale: process noise of (eta, b) per step"),
        _real("QM_R_SPLIT_R", e.split_r, "thrust scale: variance of d as the split's measurement"),
        _real("QM_R_SPLIT_P0", e.split_p0, "thrust scale: initial variances of (eta, b)"),
        _real("QM_R_SCALE_LIMIT", e.scale_limit, "thrust scale: bound on |eta|"),
        # Eq. (27) (LawParams) and the thrust law (RobustSettings)
        _real("QM_R_K1", law.K1, "Eq. (27): K1, 1/s"),
        _real("QM_R_K2", law.K2, "K2"),
        _real("QM_R_K_R", law.K_R, "K_R, 1/s^2"),
        _real("QM_R_H_MAX", law.h_max, "h_max, rad/s^2"),
        _real("QM_R_SIGN_BOUNDARY", law.sign_boundary, "tanh boundary layer, rad/s"),
        _real("QM_R_W_REG", law.w_reg, "regularisation of 1/|w_e|^2, rad/s"),
        _real("QM_R_YAW_SHARE", ctrl.attitude.yaw_share, "share of the heading error fed back"),
        _int("QM_R_THRUST_MODE", THRUST_MODES.index(rs.thrust), f"thrust law: index of {THRUST_MODES}"),
        _real("QM_R_VERTICAL_WEIGHT", rs.vertical_weight, "thrust law: the weighted thrust's vertical weight"),
        _real("QM_R_VERTICAL_MIN_COS", VERTICAL_MIN_COS, "thrust law: below this (z_b)_z 'vertical' projects"),
        _real("QM_R_ALIGNED_COS_HI", ALIGNED_COS[0], "thrust law: full vertical weight above this cos"),
        _real("QM_R_ALIGNED_COS_LO", ALIGNED_COS[1], "thrust law: weight 1 below this cos"),
        _real("QM_R_LOG_NEAR_PI", LOG_NEAR_PI_FLOAT32 if float32 else 1e-3,
              "log(R): within this of pi the axis comes from sym(R) (float32: above pi/2, generator.LOG_NEAR_PI_FLOAT32)"),
        _real("QM_R_TINY", 1e-37 if float32 else 1e-300, "the smallest positive number log(R) divides by"),
    ]
    rows += [_real(name, val, why) for name, (val, why) in _LITERALS.items()]
    return rows, int(e.accel_lag) + 1


def _config(float32):
    fns = {"SQRT": "sqrtf" if float32 else "sqrt"}
    lines = ["/* qm_config.h -- the exported library's number type. Generated by quadmpc. */",
             "#ifndef QM_CONFIG_H", "#define QM_CONFIG_H", "#include <math.h>"]
    if float32:
        fns.update(zip(("SIN", "COS", "ACOS", "TANH"), MATHF))
        lines += ["#define QM_FLOAT32 1", "typedef float real_t;", "#include \"qm_mathf.h\""]
    else:
        fns.update(zip(("SIN", "COS", "ACOS", "TANH"), ("sin", "cos", "acos", "tanh")))
        lines += ["typedef double real_t;"]
    lines += [f"#define QM_{k} {f}" for k, f in fns.items()]
    return "\n".join(lines + ["#endif", ""])


def export_robust_filters(controller, out_dir, float32=False, config=True):
    """Write robust's per-step C (module docstring) for ``controller`` (a
    :class:`~quadmpc.control.robust.RobustController`) into ``out_dir``; with ``config``, also
    ``qm_config.h`` (and, in float32, ``qm_mathf.c``/``.h``). Returns the files written.
    Raises :class:`~.generator.ExportError` naming what is not exported."""
    from .. import __version__
    rows, hist = _tables(controller, float32)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def put(name, text):
        (out / name).write_text(text)
        written.append(out / name)

    libm = ROBUST_LIBM_FLOAT if float32 else ROBUST_LIBM_DOUBLE
    subst = {"@VEHICLE@": controller.vehicle.name, "@QUADMPC_VERSION@": __version__, "@LIBM@": ", ".join(libm)}
    for name in ("quadmpc_robust_filters.h", "quadmpc_robust_filters.c"):
        text = (_TEMPLATES / name).read_text()
        for k, v in subst.items():
            text = text.replace(k, v)
        put(name, text)
    own = ("qm_robust_mathf.c", "qm_robust_mathf.h") + (("qm_mathf.c", "qm_mathf.h") if config else ())
    if config:
        put("qm_config.h", _config(float32))
    for name in own:
        if float32:
            put(name, (_TEMPLATES / name).read_text())
        else:
            (out / name).unlink(missing_ok=True)
    decls = "\n".join(f"extern {d};" for d, _ in rows)
    f32 = float32
    put("qm_robust_tables.h",
        "/* qm_robust_tables.h -- robust's guard, filters and attitude law, generated by quadmpc from the Python "
        "objects; do not edit. */\n#ifndef QM_ROBUST_TABLES_H\n#define QM_ROBUST_TABLES_H\n#include \"qm_config.h\"\n"
        f"/* rows of the filters' ring of predicted thrust accelerations: the acceleration's lag + 1 */\n"
        f"#define QM_R_HIST {hist}\n#define QM_R_KERNEL_OK {KERNEL_OK}\n"
        f"#define QM_ATAN2 {'qm_atan2f' if f32 else 'atan2'}\n#define QM_HYPOT {'qm_hypotf' if f32 else 'hypot'}\n"
        + ("#include \"qm_robust_mathf.h\"\n" if f32 else "")
        + decls + "\n#endif\n")
    put("qm_robust_tables.c", f"/* qm_robust_tables.c -- {controller.name} for {controller.vehicle.name}: the guard, "
        "the filters and the attitude law, generated by quadmpc from the Python objects; do not edit. */\n"
        "#include \"qm_robust_tables.h\"\n\n" + "\n".join(d for _, d in rows))
    return written


def robust_filters_sources(out_dir):
    """The C sources of an export of :func:`export_robust_filters`."""
    out = Path(out_dir)
    srcs = [out / "quadmpc_robust_filters.c", out / "qm_robust_tables.c"]
    for name in ("qm_mathf.c", "qm_robust_mathf.c"):
        if (out / name).exists():
            srcs.append(out / name)
    return srcs


def build_robust_filters(src_dir, lib_path=None, cc=None, extra_flags=()):
    """Compile an export of :func:`export_robust_filters` into a shared library (``C_FLAGS``);
    returns its path. Raises RuntimeError with the compiler's message."""
    cc = cc or find_cc()
    if cc is None:
        raise RuntimeError("export-c: no C compiler found (set CC or install cc/gcc/clang)")
    src_dir = Path(src_dir)
    lib_path = Path(lib_path) if lib_path else src_dir / "libquadmpc_robust_filters.so"
    done = subprocess.run([cc, *C_FLAGS, *extra_flags, "-fPIC", "-shared", f"-I{src_dir}", "-o", str(lib_path),
                           *map(str, robust_filters_sources(src_dir)), "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: compiling robust's filters failed:\n{done.stderr}")
    return lib_path


class RobustFiltersLibrary:
    """A host build of robust's per-step C, loaded with ctypes; its state structs mirrored
    field by field (their sizes checked against the C's at load)."""

    MEAS = ("p_W", "v_W", "a_W", "R_WB", "w_B", "valid")
    GUARD = ("since", "reason", "good", "t_ok", "tau_prev", "a_model", "residual", "L0", "integral", "drive",
             "thrust_residual", "motor_since", "t_last", "code", "saturation", "saturated_before")
    EST = ("p", "v", "d", "P_t", "R", "w", "alpha_d", "P_r", "u_prev", "tau_prev", "eta", "b", "P_s", "u_hist",
           "u_head", "t_last", "initialised")

    def __init__(self, lib_path, hist, float32=False):
        real = ctypes.c_float if float32 else ctypes.c_double
        self.real, self.dtype = real, (np.float32 if float32 else np.float64)
        sizes = {"p_W": 3, "v_W": 3, "a_W": 3, "R_WB": 9, "w_B": 3, "valid": 5}

        class Meas(ctypes.Structure):
            _fields_ = [(n, real * sizes[n]) for n in self.MEAS]

        gsz = {"since": 5, "reason": 5, "good": 5, "t_ok": 5, "tau_prev": 3, "a_model": 3, "residual": 3, "L0": 3,
               "integral": 3, "drive": 3, "thrust_residual": 2, "motor_since": 4, "t_last": 1, "code": 2,
               "saturation": 2, "saturated_before": 5}

        class Guard(ctypes.Structure):
            _fields_ = [("meas", Meas), ("prev", Meas), ("raw_prev", Meas)] + [
                (n, real if gsz[n] == 1 else real * gsz[n]) for n in self.GUARD]

        esz = {"p": 3, "v": 3, "d": 3, "P_t": 9, "R": 9, "w": 3, "alpha_d": 3, "P_r": 9, "u_prev": 3, "tau_prev": 3,
               "eta": 1, "b": 3, "P_s": 16, "u_hist": 3 * hist, "u_head": 1, "t_last": 1, "initialised": 1}

        class Est(ctypes.Structure):
            _fields_ = [(n, real if esz[n] == 1 else real * esz[n]) for n in self.EST]

        self.Meas, self.Guard, self.Est = Meas, Guard, Est
        self.hist = int(hist)
        lib = self.lib = ctypes.CDLL(str(lib_path))
        got = (ctypes.c_int * 3)()
        lib.qm_robust_filters_sizes(got)
        want = [ctypes.sizeof(Meas), ctypes.sizeof(Guard), ctypes.sizeof(Est)]
        if list(got) != want:
            raise RuntimeError(f"robust filters: C struct sizes {list(got)} differ from the mirror's {want}")
        lib.qm_guard_state.restype = ctypes.POINTER(Guard)
        lib.qm_estimator_state.restype = ctypes.POINTER(Est)
        P = ctypes.POINTER
        lib.qm_guard_step.argtypes = [real, P(Meas), P(real), P(real)]
        lib.qm_guard_step.restype = ctypes.c_int
        lib.qm_estimator_update.argtypes = [real, P(Meas), P(real)]
        lib.qm_estimator_predict.argtypes = [real, P(real), P(real)]
        lib.qm_robust_torque.argtypes = [P(real)] * 7
        lib.qm_robust_thrust.argtypes = [P(real)] * 3
        lib.qm_robust_thrust.restype = real
        lib.qm_robust_filters_step.argtypes = [real, P(Meas), *[P(real)] * 5, real, P(real), P(real), P(real)]
        lib.qm_robust_filters_step.restype = ctypes.c_int
        self.guard = lib.qm_guard_state().contents
        self.est = lib.qm_estimator_state().contents
        self.reset()

    def reset(self):
        self.lib.qm_guard_reset()
        self.lib.qm_estimator_reset()

    def _vec(self, x, n=None):
        a = np.ascontiguousarray(np.asarray(x, dtype=float).ravel(), dtype=self.dtype)
        return (self.real * a.size)(*a.tolist())

    def meas(self, p_W, v_W, a_W, R_WB, w_B, valid):
        """A qm_rf_meas_t of these arrays."""
        m = self.Meas()
        for name, x in zip(self.MEAS, (p_W, v_W, a_W, R_WB, w_B, valid)):
            getattr(m, name)[:] = [float(v) for v in np.asarray(x, dtype=float).ravel()]
        return m

    def guard_step(self, t, meas, rpm_pred):
        """qm_guard_step: (code, fault_since)."""
        fs = self.real(float("nan"))
        code = self.lib.qm_guard_step(t, ctypes.byref(meas), self._vec(rpm_pred), ctypes.byref(fs))
        return int(code), float(fs.value)

    def estimator_update(self, t, meas, rpm_pred):
        self.lib.qm_estimator_update(t, ctypes.byref(meas), self._vec(rpm_pred))

    def estimator_predict(self, t):
        p, v = (self.real * 3)(), (self.real * 3)()
        self.lib.qm_estimator_predict(t, p, v)
        return np.array(p[:], dtype=float), np.array(v[:], dtype=float)

    def torque(self, R, w, R_des, w_des, dw_des, alpha_d):
        tq = (self.real * 3)()
        self.lib.qm_robust_torque(*(self._vec(x) for x in (R, w, R_des, w_des, dw_des, alpha_d)), tq)
        return np.array(tq[:], dtype=float)

    def thrust(self, c, R, w):
        return float(self.lib.qm_robust_thrust(self._vec(c), self._vec(R), self._vec(w)))

    def step(self, t, meas, rpm_pred, R_des, w_des, dw_des, a_plan, T_flat):
        """qm_robust_filters_step: (code, torque (3,), thrust)."""
        tq, T, fs = (self.real * 3)(), self.real(float("nan")), self.real(float("nan"))
        code = self.lib.qm_robust_filters_step(t, ctypes.byref(meas), self._vec(rpm_pred), self._vec(R_des),
                                               self._vec(w_des), self._vec(dw_des), self._vec(a_plan), T_flat, tq,
                                               ctypes.byref(T), ctypes.byref(fs))
        return int(code), np.array(tq[:], dtype=float), float(T.value)

    # the state as dicts of float arrays, and written from the Python objects' state
    def estimator_state(self):
        return {n: np.array(np.ctypeslib.as_array(getattr(self.est, n)) if n not in ("eta", "u_head", "t_last",
                                                                                      "initialised")
                            else [getattr(self.est, n)], dtype=float) for n in self.EST}

    def set_estimator_state(self, state):
        """Write an :class:`~quadmpc.control.estimation.EstimatorState`'s values into the C's."""
        for n in self.EST:
            v = np.asarray(getattr(state, n), dtype=float).ravel()
            if n in ("eta", "u_head", "t_last", "initialised"):
                setattr(self.est, n, float(v[0]))
            else:
                getattr(self.est, n)[:] = [float(x) for x in v]

    def guard_state(self):
        out = {n: np.array(np.ctypeslib.as_array(getattr(self.guard, n)) if n != "t_last" else [self.guard.t_last],
                           dtype=float) for n in self.GUARD}
        for mb in ("meas", "prev", "raw_prev"):
            m = getattr(self.guard, mb)
            out[mb] = {n: np.array(np.ctypeslib.as_array(getattr(m, n)), dtype=float) for n in self.MEAS}
        return out

    def set_guard_state(self, state):
        """Write a :class:`~quadmpc.control.guard.GuardState`'s values into the C's."""
        for n in self.GUARD:
            v = np.asarray(getattr(state, n), dtype=float).ravel()
            if n == "t_last":
                self.guard.t_last = float(v[0])
            else:
                getattr(self.guard, n)[:] = [float(x) for x in v]
        for mb in ("meas", "prev", "raw_prev"):
            src, dst = getattr(state, mb), getattr(self.guard, mb)
            for n in self.MEAS:
                getattr(dst, n)[:] = [float(x) for x in np.asarray(getattr(src, n), dtype=float).ravel()]


# ---------------------------------------------------------------------------------------
# On a Cortex-M4F: sizes and instructions per step (the approach of :mod:`.mcu`)
# ---------------------------------------------------------------------------------------
M4_TEMPLATES = ("qm_m4_start.c", "qm_m4.ld", "qm_robust_size_main.c", "qm_robust_replay.c")


class StepRecorder:
    """A :class:`~quadmpc.interfaces.Controller` that flies ``inner`` (a ``robust``) and records,
    per attitude step, the row :func:`write_robust_replay` replays: t, the raw measurement, the
    motor model's predicted speeds, and the desired attitude, rates, angular acceleration, plan
    acceleration and thrust of the command."""

    def __init__(self, inner):
        self.inner, self.name, self.dt, self.plan_period = inner, inner.name, inner.dt, inner.plan_period
        self.rows = []

    def reset(self):
        self.inner.reset()
        self.rows.clear()

    def plan(self, t, meas, reference):
        self.inner.plan(t, meas, reference)

    def update(self, t, meas, reference):
        rpm = np.array(self.inner.motors.rpm, dtype=float)
        cmd = self.inner.update(t, meas, reference)
        self.rows.append(np.concatenate([[t], meas.p_W, meas.v_W, meas.a_W, np.ravel(meas.R_WB), meas.w_B,
                                         np.asarray(meas.valid, dtype=float), rpm, np.ravel(cmd.R_WB_des), cmd.w_B_des,
                                         cmd.dw_B_des, cmd.a_W_des, [cmd.thrust]]))
        return cmd


def write_robust_replay(rows, out_dir):
    """``qm_robust_replay_data.c`` (the rows as one table; NaN and inf as C99's macros) and the
    driver ``qm_robust_replay.c`` into an export's folder; returns their paths."""
    out = Path(out_dir)
    flat = np.asarray(rows, dtype=float).ravel()

    def num(v):
        return "NAN" if math.isnan(v) else _number(v)

    body = ",\n    ".join(", ".join(num(v) for v in flat[i:i + 5]) for i in range(0, len(flat), 5))
    (out / "qm_robust_replay_data.c").write_text(
        "/* qm_robust_replay_data.c -- recorded inputs of a quadmpc flight of robust, generated by quadmpc. */\n"
        "#include \"qm_config.h\"\n"
        f"const int QM_RR_N = {len(rows)};\nconst real_t QM_RR_IN[{max(len(flat), 1)}] = {{\n    {body or '0'}\n}};\n")
    shutil.copyfile(_TEMPLATES / "qm_robust_replay.c", out / "qm_robust_replay.c")
    return [out / "qm_robust_replay_data.c", out / "qm_robust_replay.c"]


def build_robust_m4(src_dir, replay=False, cc="arm-none-eabi-gcc"):
    """Cross-build robust's per-step C for a Cortex-M4F (:data:`~.build.M4_FLAGS`): with
    ``replay`` the semihosting replay image for qemu's netduinoplus2, without it the size image
    (every function once). Returns the ELF's path."""
    from .build import M4_FLAGS
    src_dir = Path(src_dir)
    if shutil.which(cc) is None:
        raise RuntimeError(f"export-c: {cc} not found (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    for name in M4_TEMPLATES:
        shutil.copyfile(_TEMPLATES / name, src_dir / name)
    main = [src_dir / "qm_robust_replay.c", src_dir / "qm_robust_replay_data.c"] if replay else [
        src_dir / "qm_robust_size_main.c"]
    build = src_dir / "build-robust-m4"
    build.mkdir(exist_ok=True)
    objs = []
    defines = ["-DQM_REPLAY_SYSTICK"] if replay else []
    for src in [*robust_filters_sources(src_dir), src_dir / "qm_m4_start.c", *main]:
        obj = build / (src.stem + ".o")
        done = subprocess.run([cc, *M4_FLAGS, *defines, f"-I{src_dir}", "-c", str(src), "-o", str(obj)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"export-c: cross-compiling {src.name} failed:\n{done.stderr}")
        objs.append(str(obj))
    elf = src_dir / f"quadmpc_robust_filters_m4_{'replay' if replay else 'size'}.elf"
    specs = "--specs=rdimon.specs" if replay else "--specs=nosys.specs"
    done = subprocess.run([cc, *M4_FLAGS, specs, "--specs=nano.specs", f"-T{src_dir / 'qm_m4.ld'}", "-Wl,--gc-sections",
                           "-o", str(elf), *objs, "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: cross-linking failed:\n{done.stderr}")
    return elf


def build_robust_host_replay(src_dir, cc=None):
    """The replay driver built for the host (``C_FLAGS``); returns the executable."""
    cc = cc or find_cc()
    src_dir = Path(src_dir)
    exe = src_dir / "qm_robust_replay_host"
    done = subprocess.run([cc, *C_FLAGS, f"-I{src_dir}", "-o", str(exe), *map(str, robust_filters_sources(src_dir)),
                           str(src_dir / "qm_robust_replay.c"), str(src_dir / "qm_robust_replay_data.c"), "-lm"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: building the replay failed:\n{done.stderr}")
    return exe


def measure_robust_filters_mcu(scenario="aggressive-disturbed", seconds=20.0, faults=("position:garbage@0.3-0.33",),
                               vehicle=None, seed=3, out=None):
    """Flash, static RAM and instructions per ``qm_robust_filters_step`` of robust's float32
    per-step C on the Cortex-M4F (qemu), over the recorded steps of ``scenario`` flown by the
    Python ``robust`` with ``faults``; and how many steps print the same bits as the host
    float32 build. Returns a dict (``flash``, ``ram``, ``step`` {calls, median, max},
    ``identical``, ``calls``, ``codes``)."""
    import tempfile
    from ..control.registry import make_controller
    from ..scenarios import SCENARIOS, _initial_state
    from ..sim import SimConfig, simulate
    from ..vehicle import PAPER
    from .build import m4_size, run_qemu
    from .mcu import SYSCLK_HZ, MCUToolchainMissing, _stats, have_mcu_toolchain
    from .replay import parse_replay_output, replay_ticks
    missing = have_mcu_toolchain()
    if missing:
        raise MCUToolchainMissing(f"needs {', '.join(missing)}")
    vehicle = vehicle or PAPER
    out = Path(out or tempfile.mkdtemp(prefix="quadmpc-robust-mcu-"))
    export_robust_filters(make_controller("robust", vehicle), out, float32=True)
    flash, ram = m4_size(build_robust_m4(out))
    sc = SCENARIOS[scenario]
    ref = sc.make_reference()
    rec = StepRecorder(make_controller("robust", vehicle))
    res = simulate(vehicle, rec, ref, _initial_state(sc, vehicle, ref), SimConfig(t_final=seconds, fast_loop=False),
                   noise=sc.noise, seed=seed, faults=list(faults))
    write_robust_replay(rec.rows, out)
    text = run_qemu(build_robust_m4(out, replay=True), timeout=max(600.0, 60.0 * seconds))
    ticks = replay_ticks(text)
    if len(ticks) != len(rec.rows):
        raise RuntimeError(f"qemu replay printed {len(ticks)} of {len(rec.rows)} steps")
    insn = np.array([t for _, t in ticks]) * 1e9 / SYSCLK_HZ
    on_m4 = parse_replay_output(text)
    on_host = parse_replay_output(subprocess.run([str(build_robust_host_replay(out))], capture_output=True, text=True,
                                                 check=True).stdout)
    identical = sum(x == y for x, y in zip(on_m4, on_host)) if len(on_m4) == len(on_host) else 0
    codes = sorted({line[-1] for line in on_m4})
    return {"scenario": scenario, "seconds": float(seconds), "faults": list(faults), "status": res.status,
            "flash": flash, "ram": ram, "step": _stats(insn), "identical": identical, "calls": len(rec.rows),
            "codes": codes, "out": str(out)}


# ---------------------------------------------------------------------------------------
# The whole attitude step, given a plan: proposed's flatness, allocation and lead C compiled in
# ---------------------------------------------------------------------------------------
def export_robust_attitude(controller, out_dir, float32=False):
    """Write robust's attitude step (``quadmpc_robust_update.c``/``.h``: :func:`~quadmpc.control.robust.robust_step`
    given a plan) into ``out_dir``: ``proposed``'s export of the same controller object (its
    flatness, Eq. (43) with ``robust``'s weights, the motor lead; its plan functions are there but
    are not robust's and are not used), the per-step parts of :func:`export_robust_filters` and the
    step. Returns the files written. Raises :class:`~.generator.ExportError` naming what is not
    exported."""
    from .. import __version__
    from .generator import export_c
    _check(controller)
    if abs(controller.feedforward_lead - controller.dt) > 1e-12 * controller.dt:
        raise ExportError("export-c: robust's attitude step: a feed-forward lead other than one attitude step is "
                          "not exported")
    if not controller.motors.reachable_allocation:
        raise ExportError("export-c: robust's attitude step: allocation within the fixed speed limits is not exported")
    written = export_c(controller, out_dir, float32=float32, check=False)
    if float32:
        _scale_mult_rtol(Path(out_dir), controller.allocator.arrays.mult_rtol)
    written += export_robust_filters(controller, out_dir, float32=float32, config=False)
    out = Path(out_dir)
    subst = {"@VEHICLE@": controller.vehicle.name, "@QUADMPC_VERSION@": __version__}
    for name in ("quadmpc_robust_update.h", "quadmpc_robust_update.c"):
        text = (_TEMPLATES / name).read_text()
        for k, v in subst.items():
            text = text.replace(k, v)
        (out / name).write_text(text)
        written.append(out / name)
    return written


MULT_RTOL_FLOAT32 = 16 * 2.0 ** -24
"""The float32 build's relative tolerance on a negative multiplier of Eq. (43)'s active set
(allocation._MULT_RTOL is 1e-12 in double). A multiplier is two 4-term sums, so its rounding is
at most about gamma(8) |A| (|A| |x| + |c|), 8 u relative to the tolerance's scale: 16 u stops
rounding from cycling with a margin of 2, as 1e-12 (1,000 gamma(8) in double) does in double.
Measured 2026-12-20 on 3 s of aggressive-disturbed in the closed loop (benchmarks/export_c_robust_sil.py's
flight): 1e-12 and 1e-9 cycle (100 iterations, at t = 0.02 s, the reachable speeds' narrow box
in the start's saturation); 9000 u (double's multiple, 5.4e-4) ends on wrong active sets and
the vehicle is lost at 2.4 s; 1e-6 flies."""


def _scale_mult_rtol(out, mult_rtol):
    """Rewrite QM_MULT_RTOL in proposed's float32 tables as :data:`MULT_RTOL_FLOAT32` (proposed's
    own export keeps its value)."""
    path = out / "qm_tables.c"
    text = path.read_text()
    old = f"const real_t QM_MULT_RTOL = {_number(mult_rtol)};"
    if old not in text:
        raise ExportError("export-c: robust's attitude step: QM_MULT_RTOL not found in qm_tables.c")
    path.write_text(text.replace(old, f"const real_t QM_MULT_RTOL = {_number(MULT_RTOL_FLOAT32)};"
                                      "   /* float32: 16 u (robust_filters.MULT_RTOL_FLOAT32) */"))


def robust_attitude_sources(out_dir):
    """(our sources, DAQP's sources, include folders) of :func:`export_robust_attitude`'s export."""
    from .generator import c_sources
    ours, daqp, incs = c_sources(out_dir)
    out = Path(out_dir)
    ours = [out / "quadmpc_robust_update.c" if p.name == "quadmpc_proposed.c" else p for p in ours]
    return ours + robust_filters_sources(out)[:2] + [p for p in robust_filters_sources(out)[2:] if p not in ours], \
        daqp, incs


def build_robust_attitude(src_dir, lib_path=None, cc=None):
    """Compile :func:`export_robust_attitude`'s export into a shared library (``C_FLAGS``)."""
    cc = cc or find_cc()
    if cc is None:
        raise RuntimeError("export-c: no C compiler found (set CC or install cc/gcc/clang)")
    src_dir = Path(src_dir)
    lib_path = Path(lib_path) if lib_path else src_dir / "libquadmpc_robust_update.so"
    ours, daqp, incs = robust_attitude_sources(src_dir)
    inc = [f"-I{p}" for p in incs]
    build = src_dir / "build-robust"
    build.mkdir(exist_ok=True)
    objs = []
    for src in ours + daqp:
        obj = build / (src.stem + ".o")
        forced = ["-include", "qm_daqp_alloc.h"] if src in daqp else []
        done = subprocess.run([cc, *C_FLAGS, "-fPIC", *inc, *forced, "-c", str(src), "-o", str(obj)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"export-c: compiling {src.name} failed:\n{done.stderr}")
        objs.append(str(obj))
    done = subprocess.run([cc, "-shared", "-Wl,-Bsymbolic", "-o", str(lib_path), *objs, "-lm"], capture_output=True,
                          text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: linking failed:\n{done.stderr}")
    return lib_path


class RobustAttitudeLibrary(RobustFiltersLibrary):
    """:func:`build_robust_attitude`'s library: the per-step parts and ``qm_robust_update``."""

    def __init__(self, lib_path, hist, N, float32=False):
        from .build import CLibrary
        super().__init__(lib_path, hist, float32)
        c = CLibrary.__new__(CLibrary)   # proposed's ctypes mirror of qm_yaw_t and qm_command_t
        real = self.real
        self.N = int(N)

        class Yaw(ctypes.Structure):
            _fields_ = [("yaw", real), ("yaw_rate", real), ("yaw_acc", real)]

        class Cmd(ctypes.Structure):
            _fields_ = [("rpm", real * 4), ("thrust", real), ("torque_B", real * 3), ("R_WB_des", real * 9),
                        ("w_B_des", real * 3), ("dw_B_des", real * 3), ("p_W_des", real * 3),
                        ("v_W_des", real * 3), ("a_W_des", real * 3), ("saturated", ctypes.c_int),
                        ("solver_ok", ctypes.c_int), ("mpc_failures", ctypes.c_int)]

        del c
        self.Yaw, self.Cmd = Yaw, Cmd
        lib = self.lib
        lib.qm_init.restype = ctypes.c_int
        lib.qm_robust_set_plan.restype = ctypes.c_int
        lib.qm_robust_set_plan.argtypes = [real, real, ctypes.c_void_p, ctypes.c_void_p]
        lib.qm_robust_update.restype = ctypes.c_int
        lib.qm_robust_update.argtypes = [real, ctypes.POINTER(self.Meas), ctypes.POINTER(Yaw), ctypes.POINTER(Cmd),
                                         ctypes.POINTER(real)]
        code = lib.qm_init()
        if code != 0:
            raise RuntimeError(f"qm_init: code {code}")
        self.reset()

    def reset(self):
        if hasattr(self, "Cmd"):
            self.lib.qm_robust_reset()
        else:
            super().reset()

    def motors(self):
        """(predicted speeds, their rates) of the C's motor model, RPM and RPM/s."""
        a, b = (self.real * 4)(), (self.real * 4)()
        self.lib.qm_robust_motors(a, b)
        return np.array(a[:], dtype=float), np.array(b[:], dtype=float)

    def set_plan(self, t0, Ts, x0, snaps):
        x = np.ascontiguousarray(x0, dtype=self.dtype).reshape(3, 4)
        u = np.ascontiguousarray(snaps, dtype=self.dtype).reshape(self.N, 3)
        return int(self.lib.qm_robust_set_plan(t0, Ts, x.ctypes.data, u.ctypes.data))

    def update(self, t, meas, yaw, yaw_rate, yaw_acc):
        """qm_robust_update: (code, the qm_command_t, fault_since)."""
        y, cmd, fs = self.Yaw(yaw, yaw_rate, yaw_acc), self.Cmd(), self.real(float("nan"))
        code = self.lib.qm_robust_update(t, ctypes.byref(meas), ctypes.byref(y), ctypes.byref(cmd), ctypes.byref(fs))
        return int(code), cmd, float(fs.value)


class CRobustAttitude:
    """``robust`` with its attitude step in C (:func:`export_robust_attitude`) and its plan in
    Python, behind the :class:`~quadmpc.interfaces.Controller` protocol: before each plan the C's
    filter and motor-model state is copied into the Python controller (the plan starts from the
    C's estimate and predicted speeds, as robust's own plan starts from its filters'), the plan
    is computed by :meth:`~quadmpc.control.robust.RobustController.plan` and handed to
    ``qm_robust_set_plan``; each attitude step is ``qm_robust_update``.

    Parameters
    ----------
    controller : RobustController
    build_dir : path
    float32 : bool
    """

    compiled = False

    def __init__(self, controller, build_dir, float32=False):
        build_dir = Path(build_dir)
        export_robust_attitude(controller, build_dir, float32=float32)
        lib = build_robust_attitude(build_dir, build_dir / f"libquadmpc_robust_{'f32' if float32 else 'f64'}.so")
        self.py = controller
        self.name = f"{controller.name} (C attitude step{', float32' if float32 else ''})"
        self.dt, self.plan_period = controller.dt, controller.plan_period
        self.lib = RobustAttitudeLibrary(lib, controller.estimator.params.accel_lag + 1, controller.mpc.settings.N,
                                         float32)

    def reset(self):
        self.py.reset()
        self.lib.reset()

    def plan(self, t, meas, reference):
        from ..interfaces import ControllerError
        est = self.lib.estimator_state()
        if est["initialised"][0] != 0.0:
            es = self.py.estimator.state
            for n in self.lib.EST:
                getattr(es, n)[...] = est[n].reshape(np.shape(getattr(es, n)))
            self.py.motors.rpm[:], self.py.motors.rate[:] = self.lib.motors()
        self.py.plan(t, meas, reference)
        p = self.py.plan_
        code = self.lib.set_plan(p.t0, p.Ts, p.states()[0], p.snaps)
        if code != 0:
            raise ControllerError(f"qm_robust_set_plan code {code}")

    def update(self, t, meas, reference):
        from ..interfaces import Command, ControllerError, ControllerStop, kernel_status
        y = reference.sample(t)
        m = self.lib.meas(meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B, np.asarray(meas.valid, dtype=float))
        code, c, since = self.lib.update(t, m, y.yaw, y.yaw_rate, y.yaw_acc)
        if code >= SENSOR_FAULT_BASE:
            raise ControllerStop(kernel_status(code, t, since))
        if code != 0:
            raise ControllerError(f"qm_robust_update code {code}")
        a = lambda x, shape=None: np.array(x[:], dtype=float) if shape is None else np.array(x[:], dtype=float).reshape(shape)
        return Command(rpm=a(c.rpm), thrust=float(c.thrust), torque_B=a(c.torque_B), R_WB_des=a(c.R_WB_des, (3, 3)),
                       w_B_des=a(c.w_B_des), dw_B_des=a(c.dw_B_des), p_W_des=a(c.p_W_des), v_W_des=a(c.v_W_des),
                       a_W_des=a(c.a_W_des), solver_ok=bool(c.solver_ok), solve_ms=float("nan"),
                       saturated=bool(c.saturated), mpc_failures=int(c.mpc_failures))


class PlanStepRecorder:
    """A :class:`~quadmpc.interfaces.Controller` that flies ``inner`` (a ``robust``) and records
    what :func:`write_robust_update_replay` replays: per plan (t0, Ts, x0 (3, 4), snaps (N, 3)),
    per attitude step (t, the raw measurement's 26 numbers, yaw, yaw rate, yaw acceleration)."""

    def __init__(self, inner):
        self.inner, self.name, self.dt, self.plan_period = inner, inner.name, inner.dt, inner.plan_period
        self.events = []

    def reset(self):
        self.inner.reset()
        self.events.clear()

    def plan(self, t, meas, reference):
        self.inner.plan(t, meas, reference)
        p = self.inner.plan_
        self.events.append((0, np.concatenate([[p.t0, p.Ts], np.ravel(p.states()[0]), np.ravel(p.snaps)])))

    def update(self, t, meas, reference):
        cmd = self.inner.update(t, meas, reference)
        y = reference.sample(t)
        self.events.append((1, np.concatenate([[t], meas.p_W, meas.v_W, meas.a_W, np.ravel(meas.R_WB), meas.w_B,
                                               np.asarray(meas.valid, dtype=float), [y.yaw, y.yaw_rate, y.yaw_acc]])))
        return cmd


def write_robust_update_replay(events, out_dir):
    """``qm_robust_update_data.c`` (generated) and the driver ``qm_robust_update_replay.c``."""
    out = Path(out_dir)

    def table(name, rows, kind="real_t"):
        flat = np.concatenate([np.ravel(r) for r in rows]) if rows else np.zeros(1)
        fmt = (lambda v: str(int(v))) if kind == "int" else (lambda v: "NAN" if math.isnan(v) else _number(v))
        body = ",\n    ".join(", ".join(fmt(v) for v in flat[i:i + 5]) for i in range(0, len(flat), 5))
        return f"const {kind} {name}[{len(flat)}] = {{\n    {body}\n}};\n"

    (out / "qm_robust_update_data.c").write_text(
        "/* qm_robust_update_data.c -- a recorded flight of robust, generated by quadmpc. */\n#include \"qm_config.h\"\n"
        f"const int QM_RU_N = {len(events)};\n" + table("QM_RU_KIND", [np.array([k]) for k, _ in events], "int")
        + table("QM_RU_PLANS", [r for k, r in events if k == 0]) + table("QM_RU_STEPS", [r for k, r in events if k == 1]))
    shutil.copyfile(_TEMPLATES / "qm_robust_update_replay.c", out / "qm_robust_update_replay.c")


def _m4_build(src_dir, sources, daqp, incs, main, elf_name, replay, cc="arm-none-eabi-gcc"):
    from .build import M4_FLAGS
    src_dir = Path(src_dir)
    for name in ("qm_m4_start.c", "qm_m4.ld"):
        shutil.copyfile(_TEMPLATES / name, src_dir / name)
    build = src_dir / f"build-{elf_name}"
    build.mkdir(exist_ok=True)
    objs = []
    for src in [*sources, *daqp, src_dir / "qm_m4_start.c", *main]:
        obj = build / (src.stem + ".o")
        forced = ["-include", "qm_daqp_alloc.h"] if src in daqp else []
        done = subprocess.run([cc, *M4_FLAGS, *(["-DQM_REPLAY_SYSTICK"] if replay else []), *[f"-I{p}" for p in incs],
                               *forced, "-c", str(src), "-o", str(obj)], capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"export-c: cross-compiling {src.name} failed:\n{done.stderr}")
        objs.append(str(obj))
    elf = src_dir / f"{elf_name}.elf"
    done = subprocess.run([cc, *M4_FLAGS, "--specs=rdimon.specs" if replay else "--specs=nosys.specs",
                           "--specs=nano.specs", f"-T{src_dir / 'qm_m4.ld'}", "-Wl,--gc-sections", "-o", str(elf), *objs,
                           "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: cross-linking failed:\n{done.stderr}")
    return elf


def measure_robust_attitude_mcu(scenario="aggressive-disturbed", seconds=20.0, faults=("position:garbage@0.3-0.33",),
                                vehicle=None, seed=3, out=None):
    """Flash, static RAM and instructions per ``qm_robust_update`` (robust's whole attitude step,
    float32) on the Cortex-M4F (qemu), over a recorded flight of the Python ``robust`` (its plans
    and raw measurements), and how many steps print the host float32 build's bits. Returns a dict
    as :func:`measure_robust_filters_mcu`."""
    import tempfile
    from ..control.registry import make_controller
    from ..scenarios import SCENARIOS, _initial_state
    from ..sim import SimConfig, simulate
    from ..vehicle import PAPER
    from .build import m4_size, run_qemu
    from .mcu import SYSCLK_HZ, MCUToolchainMissing, _stats, have_mcu_toolchain
    from .replay import parse_replay_output, replay_ticks
    missing = have_mcu_toolchain()
    if missing:
        raise MCUToolchainMissing(f"needs {', '.join(missing)}")
    vehicle = vehicle or PAPER
    out = Path(out or tempfile.mkdtemp(prefix="quadmpc-robust-att-mcu-"))
    export_robust_attitude(make_controller("robust", vehicle), out, float32=True)
    ours, daqp, incs = robust_attitude_sources(out)
    shutil.copyfile(_TEMPLATES / "qm_robust_update_size_main.c", out / "qm_robust_update_size_main.c")
    flash, ram = m4_size(_m4_build(out, ours, daqp, incs, [out / "qm_robust_update_size_main.c"],
                                   "quadmpc_robust_update_m4_size", False))
    sc = SCENARIOS[scenario]
    ref = sc.make_reference()
    rec = PlanStepRecorder(make_controller("robust", vehicle))
    res = simulate(vehicle, rec, ref, _initial_state(sc, vehicle, ref), SimConfig(t_final=seconds, fast_loop=False),
                   noise=sc.noise, seed=seed, faults=list(faults))
    write_robust_update_replay(rec.events, out)
    main = [out / "qm_robust_update_replay.c", out / "qm_robust_update_data.c"]
    text = run_qemu(_m4_build(out, ours, daqp, incs, main, "quadmpc_robust_update_m4_replay", True),
                    timeout=max(600.0, 60.0 * seconds))
    n_steps = sum(k == 1 for k, _ in rec.events)
    ticks = replay_ticks(text)
    if len(ticks) != n_steps:
        raise RuntimeError(f"qemu replay printed {len(ticks)} of {n_steps} steps")
    insn = np.array([t for _, t in ticks]) * 1e9 / SYSCLK_HZ
    cc = find_cc()
    exe = out / "qm_robust_update_replay_host"
    objs = [*ours, *main]
    done = subprocess.run([cc, *C_FLAGS, *[f"-I{p}" for p in incs], "-o", str(exe), *map(str, objs),
                           *[x for src in daqp for x in ("-include", "qm_daqp_alloc.h", str(src))], "-lm"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: building the host replay failed:\n{done.stderr}")
    on_host = parse_replay_output(subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout)
    on_m4 = parse_replay_output(text)
    identical = sum(x == y for x, y in zip(on_m4, on_host)) if len(on_m4) == len(on_host) else 0
    return {"scenario": scenario, "seconds": float(seconds), "faults": list(faults), "status": res.status,
            "flash": flash, "ram": ram, "step": _stats(insn), "identical": identical, "calls": n_steps,
            "codes": sorted({line[-1] for line in on_m4}), "out": str(out)}
