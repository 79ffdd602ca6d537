"""The C export of a controller: templates plus ``const`` tables generated from the Python objects.

:func:`export_c` writes a self-contained C99 library of ``proposed``'s whole step (the MPC's
plan, flatness, Eq. (27), Eq. (43), the motor lead) for one vehicle into a folder: the
header ``quadmpc_proposed.h`` (the API), ``quadmpc_proposed.c`` (the law, transcribed from
the numba kernels), ``qm_tables.c``/``qm_tables.h`` (every number: the vehicle, the MPC's
matrices, the gains, generated here from the controller object, and DAQP's factors of the
axis QP from its own setup run on the host), ``qm_config.h`` (``real_t``), in float32
``qm_mathf.c`` (the law's sine, cosine, arc cosine and tanh in IEEE single arithmetic) and
DAQP's C sources (vendored, docs/design/c-export.md "C export"). Nothing in
the templates is a number of the vehicle or the controller.
"""
from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..control.mpc.constraints import ADAPTIVE_MAX_SHARE
from ..control.mpc.fallback import relaxed_stages
from ..control.mpc.model import cached_model
from ..vehicle import G
from .toolchain import C_FLAGS, find_cc

__all__ = ["export_c", "ExportError", "DAQP_VERSION", "EXPORTABLE", "LIBM_DOUBLE", "LIBM_FLOAT", "c_sources"]

DAQP_VERSION = "0.11.0"
"""The vendored DAQP (vendor/daqp/VENDORED.md); the same version as the Python package's."""

EXPORTABLE = ("proposed", "robust")
"""Controllers :func:`export_c` can export."""

LIBM_DOUBLE = ("sqrt", "sin", "cos", "acos", "tanh", "floor", "fabs", "fmax")
LIBM_FLOAT = ("sqrtf", "floorf", "fabsf", "fmaxf", "fmax")
"""The libm functions the exported library calls (DAQP: sqrt, fabs, fmax, and in float32 also
fmax on doubles; the law: the rest). All of them are exact or correctly rounded (IEEE).
In float32 the sine, cosine, arc cosine and hyperbolic tangent are the export's own
(qm_mathf.c: IEEE single arithmetic only), since glibc's and newlib's differ in the last bit."""
MATHF = ("qm_sinf", "qm_cosf", "qm_acosf", "qm_tanhf")

_HERE = Path(__file__).resolve().parent
_TEMPLATES = _HERE / "templates"
_DAQP = _HERE / "vendor" / "daqp"

_LAW_LITERALS = {
    # constants of the numba kernels the C transcribes, named where they are used
    "QM_SAMPLE_EPS": (1e-9, "plan.plan_core: a time within round-off of a sample starts its interval"),
    "QM_NORM_FLOOR": (1e-9, "_kernel.thrust_aligned_limits: floor of |c| when dividing by it"),
    "QM_LOG_SMALL": (1e-4, "so3.angle_log_nb: below this angle log(R) uses its series"),
    "QM_LOG_NEAR_PI": (1e-3, "so3.angle_log_nb: within this of pi the axis comes from sym(R)"),
    "QM_PI": (math.pi, "pi"),
    "QM_TRANSPORT_FLOOR": (1e-9, "flatness.flat_transported_nb: |y_prev - (y_prev . z_b) z_b| below which "
                           "y_b = z_b x e_x"),
}


LOG_NEAR_PI_FLOAT32 = math.pi / 2
LOG_NEAR_PI_FLOAT32_WHY = (
    "float32 only: log(R) takes its axis from sym(R) for every angle above pi/2, not only within "
    "so3.angle_log_nb's 1e-3 of pi. theta/sin(theta) sin(theta) n loses sin(theta) near pi: theta = "
    "acos(ct) carries dct/sin(theta) of the trace's round-off dct (about 24 u), so |xi| is off by "
    "about pi dct/sin^2(theta), 2 rad at 1.5e-3 from pi in float32 (1e-9 in double); the sym(R) "
    "branch is Rodrigues' n n' = (sym(R) - cos I)/(1 - cos), exact at any angle and conditioned by "
    "1/(1 - cos) <= 1 above pi/2 (docs/design/c-export.md)")
"""The float32 build's switch to the near-pi branch of log(R) (the double build keeps Python's)."""


class ExportError(ValueError):
    """A controller, vehicle or setting that the C export does not cover (the message names it)."""


def _check_exportable(ctrl):
    """The settings of ``ctrl`` that the C transcribes; anything else is refused by name."""
    from ..control.controllers import MPCController
    if type(ctrl) is not MPCController:
        raise ExportError(f"export-c: controller {getattr(ctrl, 'name', ctrl)!r} is not exportable "
                          f"(exportable: {', '.join(EXPORTABLE)})")
    st = ctrl.mpc.settings
    if st.box not in ("fixed", "adaptive"):
        raise ExportError(f"export-c: MPC setting box={st.box!r} is not exported (only 'fixed' or 'adaptive')")
    need = {"snap_box": "thrust-aligned", "cost": "increment", "solver": "daqp"}
    for name, want in need.items():
        if getattr(st, name) != want:
            raise ExportError(f"export-c: MPC setting {name}={getattr(st, name)!r} is not exported (only {want!r})")
    checks = [("lead", ctrl.lead_time == 0.0, "a lead time (lead=True)"),
              ("accel_source", ctrl.accel_source == "plan", "accel_source='measured'"),
              ("reachable_allocation", not ctrl.motors.reachable_allocation, "reachable_allocation"),
              ("continuous_branch", ctrl.continuous_branch == st.inverted,
               "flatness's continuous branch without inverted=True (or inverted=True without it)")]
    for name, ok, what in checks:
        if not ok:
            raise ExportError(f"export-c: {what} is not exported")


def _c_number(x):
    """A double as C source that reads back to the same double (17 significant digits)."""
    x = float(x)
    if not math.isfinite(x):
        raise ExportError(f"export-c: a table entry is not finite ({x})")
    return repr(x) if ("e" in repr(x) or "." in repr(x)) else repr(x) + ".0"


def _array(name, values, comment):
    flat = np.ascontiguousarray(values, dtype=float).ravel()
    body = ",\n    ".join(", ".join(_c_number(v) for v in flat[i:i + 4]) for i in range(0, len(flat), 4))
    decl = f"const real_t {name}[{len(flat)}]"
    return decl, f"/* {comment} */\n{decl} = {{\n    {body}\n}};\n"


def _scalar(name, value, comment, kind="real_t"):
    decl = f"const {kind} {name}"
    val = str(int(value)) if kind == "int" else _c_number(value)
    return decl, f"/* {comment} */\n{decl} = {val};\n"


def _ws_shift(plan_period, Ts, N):
    """The stages one plan period moves the horizon by (the warm start's shift); a period that is
    not a whole number of samples is refused."""
    k = round(plan_period / Ts)
    if k < 1 or abs(k * Ts - plan_period) > 1e-9 * plan_period or k >= N:
        raise ExportError(f"export-c: the plan period {plan_period} s is not a whole number of MPC samples "
                          f"({Ts} s) below the horizon")
    return k


def _tables(ctrl):
    """(declarations, definitions) of every table of the exported controller."""
    v, mpc, st = ctrl.vehicle, ctrl.mpc, ctrl.mpc.settings
    law, al, lead, flat = ctrl.attitude.params, ctrl.allocator.arrays, ctrl.motors.params, None
    from ..control.flatness import flat_params
    flat = flat_params(v.mass)
    A_model, B_model = cached_model(st.Ts)
    N = st.N
    jerk = st.rate_limit > 0.0
    if np.any(np.tril(A_model, -1) != 0):
        raise ExportError("export-c: the model's A (Eq. 10) is not upper triangular, as the C's recursions take it")
    lo, hi = mpc._accel_lo, mpc._accel_hi
    if st.box == "fixed" and not (np.all(lo == lo[0]) and np.all(hi == hi[0])):
        raise ExportError("export-c: the acceleration box is not the same at every stage")
    rows = [
        _array("QM_HESSIAN", mpc.hessian, "H of Eq. (21) in 0.5 U' H U + q' U, (N, N) row by row (read by "
               "DAQP's setup on the host at export, not by the target)"),
        _array("QM_PA", np.vstack([mpc._Pa, mpc._Pj]) if jerk else mpc._Pa,
               "the general rows of the axis QP: a(k+1..k+N) = Pa U + a_free, Eq. (12)"
               + ("; then the jerk box's rows j(k+1..k+N) = Pj U + j_free, (2N, N)" if jerk else "")),
        _array("QM_G1", mpc._g1, "Table 2's position weights g1 per stage, Eq. (15)"),
        _array("QM_Q_U", mpc._q_u, "q = -2 Pp' G1 (Gamma - Mp x(k)) + q_u u(k-1), Eq. (21)"),
        _array("QM_MODEL_A", A_model, "A of Eq. (10)"),
        _array("QM_MODEL_B", B_model, "B of Eq. (10)"),
        _array("QM_ACCEL_LO", lo[0], "the acceleration box (Eqs. 16-17 as docs/design/mpc.md \"MPC constraints\" reads them), m/s^2"),
        _array("QM_ACCEL_HI", hi[0], "m/s^2"),
        _scalar("QM_ADAPTIVE_TM", st.thrust_fraction * v.thrust_max / v.mass,
                "adaptive box: Tm = thrust_fraction thrust_max / m, m/s^2"),
        _scalar("QM_ADAPTIVE_MAX_SHARE", ADAPTIVE_MAX_SHARE, "adaptive box: largest share of Tm along the predicted c"),
        _scalar("QM_ADAPTIVE_CZ_MIN", v.thrust_min / v.mass, "adaptive box: the floor of c_z upright, m/s^2"),
        _scalar("QM_TS", st.Ts, "the MPC's sample time, s"),
        _scalar("QM_PLAN_PERIOD", ctrl.plan_period, "period of qm_plan, s"),
        _scalar("QM_DT", ctrl.dt, "period of qm_update, s"),
        _scalar("QM_G", G, "gravity, m/s^2"),
        _scalar("QM_K_F", v.k_f, "thrust coefficient, N/RPM^2"),
        _scalar("QM_MASS", v.mass, "mass, kg"),
        _scalar("QM_K_M", v.k_m, "motor rate constant, 1/s"),
        _scalar("QM_OMEGA_MIN", v.omega_min, "motor speed limits, RPM"),
        _scalar("QM_OMEGA_MAX", v.omega_max, "RPM"),
        _scalar("QM_ROTATION_LIMIT", st.rotation_share * mpc._alpha_max,
                "rotation_share times the largest roll/pitch angular acceleration, rad/s^2"),
        _scalar("QM_SHORTCUT", st.shortcut, "try the unconstrained minimiser first", "int"),
        _scalar("QM_QP_MAX_ITER", st.max_iter, "DAQP iteration limit", "int"),
        _scalar("QM_WS_SHIFT", _ws_shift(ctrl.plan_period, st.Ts, N),
                "the plan period in MPC samples: the stages the warm start moves the working set by", "int"),
        _array("QM_RELAXED_STAGES_R", relaxed_stages(N), "unused"),  # replaced below by ints
        _scalar("QM_FLAT_MASS", flat.mass, "flatness: mass, kg"),
        _scalar("QM_FLAT_G", flat.g, "flatness: g, m/s^2"),
        _scalar("QM_EPS_AXIS", flat.eps_axis, "flatness: |z_b x x_c| below which y_b is projected"),
        _scalar("QM_EPS_COS", flat.eps_cos, "flatness: regularisation of 1/cos(theta)"),
        _scalar("QM_C_MIN", flat.c_min, "flatness: floor of |c| and of c_z upright, m/s^2"),
        _array("QM_INERTIA", law.J, "J, kg m^2, row by row"),
        _scalar("QM_K1", law.K1, "Eq. (27) gains: K1, 1/s"),
        _scalar("QM_K2", law.K2, "K2"),
        _scalar("QM_K_R", law.K_R, "K_R, 1/s^2"),
        _scalar("QM_H_MAX", law.h_max, "h_max, rad/s^2"),
        _scalar("QM_SIGN_BOUNDARY", law.sign_boundary, "tanh boundary layer, rad/s"),
        _scalar("QM_W_REG", law.w_reg, "regularisation of 1/|w_e|^2, rad/s"),
        _array("QM_D_INV", al.D_inv, "Eq. (43): D^-1, [N m, N m, N m, N] -> RPM^2"),
        _array("QM_ALLOC_A", al.A, "sqrt(Q) D omega_max^2"),
        _array("QM_ALLOC_A_INV", al.A_inv, "its inverse"),
        _array("QM_W_SQRT", al.w_sqrt, "sqrt of diag(Q)"),
        _array("QM_FACES", al.faces, "per free-variable mask: x_F = M [c, x], (16, 4, 8)"),
        _scalar("QM_U_LO", al.u_lo, "omega_min^2, RPM^2"),
        _scalar("QM_U_HI", al.u_hi, "omega_max^2, RPM^2"),
        _scalar("QM_ALLOC_SCALE", al.scale, "u = scale x"),
        _scalar("QM_NORM_A", al.norm_A, "spectral norm of A"),
        _scalar("QM_MULT_RTOL", al.mult_rtol, "relative tolerance on a negative multiplier"),
        _scalar("QM_ALLOC_MAX_ITER", al.max_iter, "active-set iteration cap", "int"),
        _scalar("QM_LEAD_DECAY", lead.decay, "motor lead: exp(-k_m dt)"),
        _scalar("QM_LEAD_ENABLED", lead.enabled, "motor lead on", "int"),
        _scalar("QM_LEAD_OMEGA_MIN", lead.omega_min, "RPM"),
        _scalar("QM_LEAD_OMEGA_MAX", lead.omega_max, "RPM"),
        _scalar("QM_LEAD_DT", lead.dt, "s"),
        _array("QM_HOVER_RPM", np.full(4, v.hover_rpm), "the motor model's speeds after qm_reset, RPM"),
    ]
    if jerk:
        rows += [_scalar("QM_RATE_LIMIT", st.rate_limit, "jerk box: half-width rate_limit |c| per stage, 1/s"),
                 _scalar("QM_JERK_FLOOR", v.thrust_min / v.mass, "jerk box: the floor of |c| in it, m/s^2")]
    rows = [r for r in rows if not r[0].startswith("const real_t QM_RELAXED_STAGES_R")]
    stages = relaxed_stages(N)
    rows.append((f"const int QM_RELAXED_STAGES[{len(stages)}]",
                 "/* fallback.relaxed_stages: leading stages without the acceleration box, per retry */\n"
                 f"const int QM_RELAXED_STAGES[{len(stages)}] = {{{', '.join(str(int(s)) for s in stages)}}};\n"))
    rows.append(_scalar("QM_N_RELAXED", len(stages), "retries", "int"))
    for name, (val, why) in _LAW_LITERALS.items():
        rows.append(_scalar(name, val, why))
    return rows, N


def export_c(controller, out_dir, float32=False, check=True):
    """Write the C library of ``controller`` (an :class:`~quadmpc.control.controllers.MPCController`
    built as ``proposed``) into ``out_dir`` (created); returns the list of files written.

    Raises :class:`ExportError` naming what the export does not cover. ``check=False`` skips
    that refusal, for a caller that uses only the attitude step's functions and checks its own
    settings (``quadmpc.export.robust_filters.export_robust_attitude``).
    """
    if check:
        _check_exportable(controller)
    rows, N = _tables(controller)
    if float32:
        rows = [_scalar("QM_LOG_NEAR_PI", LOG_NEAR_PI_FLOAT32, LOG_NEAR_PI_FLOAT32_WHY)
                if d.startswith("const real_t QM_LOG_NEAR_PI") else (d, t) for d, t in rows]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from .. import __version__
    libm = LIBM_FLOAT if float32 else LIBM_DOUBLE
    subst = {"@CONTROLLER@": controller.name, "@VEHICLE@": controller.vehicle.name, "@N@": str(N),
             "@QUADMPC_VERSION@": __version__, "@DAQP_VERSION@": DAQP_VERSION, "@LIBM@": ", ".join(libm)}
    written = []

    def put(name, text):
        (out / name).write_text(text)
        written.append(out / name)

    for name in ("quadmpc_proposed.h", "quadmpc_proposed.c", "qm_daqp_alloc.h", "qm_daqp_alloc.c", "qm_daqp_arena.h"):
        text = (_TEMPLATES / name).read_text()
        for k, val in subst.items():
            text = text.replace(k, val)
        put(name, text)
    fns = {"SQRT": "sqrtf" if float32 else "sqrt", "FLOOR": "floorf" if float32 else "floor"}
    if float32:
        fns.update(zip(("SIN", "COS", "ACOS", "TANH"), MATHF))
        for name in ("qm_mathf.c", "qm_mathf.h"):
            put(name, (_TEMPLATES / name).read_text())
    else:
        fns.update(zip(("SIN", "COS", "ACOS", "TANH"), LIBM_DOUBLE[1:5]))
        for name in ("qm_mathf.c", "qm_mathf.h"):
            (out / name).unlink(missing_ok=True)
    config = ["/* qm_config.h -- the exported library's number type. Generated by `quadmpc export-c`. */",
              "#ifndef QM_CONFIG_H", "#define QM_CONFIG_H", "#include <math.h>"]
    if float32:
        config += ["#define QM_FLOAT32 1", "#ifndef DAQP_SINGLE_PRECISION", "#define DAQP_SINGLE_PRECISION",
                   "#endif", "typedef float real_t;", "#include \"qm_mathf.h\""]
    else:
        config += ["typedef double real_t;"]
    config += [f"#define QM_{k} {f}" for k, f in fns.items()]
    config += ["/* the acceleration box: 0 fixed (QM_ACCEL_LO, QM_ACCEL_HI), 1 adaptive (per plan and stage) */",
               f"#define QM_BOX_ADAPTIVE {int(controller.mpc.settings.box == 'adaptive')}"]
    config += ["/* inverted flight (MPCSettings.inverted): flatness's continuous branch with the heading "
               "transported, the box's c_z without the thrust floor */",
               f"#define QM_INVERTED {int(controller.mpc.settings.inverted)}",
               "/* the jerk box (MPCSettings.rate_limit > 0): N more rows per axis QP */",
               f"#define QM_JERK_BOX {int(controller.mpc.settings.rate_limit > 0.0)}"]
    config += ["/* the smallest positive number the near-pi branch of log(R) divides by (so3.angle_log_nb) */",
               f"#define QM_TINY ((real_t){'1e-37' if float32 else '1e-300'})", "#endif", ""]
    put("qm_config.h", "\n".join(config))

    def put_tables(rows):
        decls = "\n".join(f"extern {d};" for d, _ in rows)
        put("qm_tables.h", "/* qm_tables.h -- generated by `quadmpc export-c` from the Python objects; do not edit. */\n"
            "#ifndef QM_TABLES_H\n#define QM_TABLES_H\n#include \"qm_config.h\"\n" + decls + "\n#endif\n")
        put("qm_tables.c", f"/* qm_tables.c -- {controller.name} for {controller.vehicle.name}, generated by "
            "`quadmpc export-c` from the Python objects; do not edit. */\n#include \"qm_tables.h\"\n\n"
            + "\n".join(d for _, d in rows))

    daqp = out / "daqp"
    for sub in ("src", "include"):
        (daqp / sub).mkdir(parents=True, exist_ok=True)
        for f in sorted((_DAQP / sub).iterdir()):
            if f.suffix in (".c", ".h"):
                shutil.copyfile(f, daqp / sub / f.name)
                written.append(daqp / sub / f.name)
    for f in ("LICENSE", "VENDORED.md"):
        shutil.copyfile(_DAQP / f, daqp / f)
        written.append(daqp / f)
    put_tables(rows)
    rows += _daqp_tables(out, N, 3 * N if controller.mpc.settings.rate_limit > 0.0 else 2 * N)
    written = list(dict.fromkeys(written))
    put_tables(rows)
    return written


def _daqp_tables(out, N, m):
    """DAQP's setup of the axis QP (``m`` rows: the N simple bounds, then the general rows)
    run on the host in the export's number type (qm_daqp_snapshot.c): the const rows of its LDP
    (M, R^-1, the scaling), the constraint states and the workspace state after setup, as table
    rows."""
    cc = find_cc()
    if cc is None:
        raise ExportError("export-c: no host C compiler found to run DAQP's setup at export (set CC or install gcc)")
    build = out / "build-snapshot"
    build.mkdir(exist_ok=True)
    shutil.copyfile(_TEMPLATES / "qm_daqp_snapshot.c", build / "qm_daqp_snapshot.c")
    srcs = [build / "qm_daqp_snapshot.c", out / "qm_tables.c", *sorted((out / "daqp" / "src").glob("*.c"))]
    exe = build / "qm_daqp_snapshot"
    done = subprocess.run([cc, *C_FLAGS, "-include", "qm_config.h", f"-I{out}", f"-I{out / 'daqp' / 'include'}",
                           *map(str, srcs), "-o", str(exe), "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise ExportError(f"export-c: building DAQP's setup on the host failed: {done.stderr.strip()}")
    text = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    got = {line.split()[0]: line.split()[1:] for line in text.splitlines() if line.strip()}
    if (int(got["FLAG"][0]) != 1 or int(got["N_PROX"][0]) != 0 or int(got["N_ACTIVE"][0]) != 0
            or got["NULLS"] != ["1"] * 6):
        raise ExportError(f"export-c: DAQP's setup of the axis QP is not the plain LDP the export keeps: {text[:200]}")

    def values(key, n):
        v = got[key]
        if int(v[0]) != n:
            raise ExportError(f"export-c: DAQP's setup wrote {v[0]} entries of {key}, expected {n}")
        return np.array([float.fromhex(x) for x in v[1:]])

    sense = [int(x) for x in got["SENSE"][1:]]
    return [
        _array("QM_DAQP_M", values("M", (m - N) * N), "DAQP's M = A R^-1 of the general rows, normalised, "
               f"({m - N}, N)"),
        _array("QM_DAQP_RINV", values("RINV", N * (N + 1) // 2),
               "DAQP's R^-1 (packed upper triangle, simple-bound rows normalised)"),
        _array("QM_DAQP_SCALING", values("SCALING", m), f"DAQP's row scaling: N simple bounds, {m - N} general rows"),
        (f"const int QM_DAQP_SENSE0[{m}]", "/* DAQP's constraint states after setup */\n"
         f"const int QM_DAQP_SENSE0[{m}] = {{{', '.join(map(str, sense))}}};\n"),
        _scalar("QM_DAQP_STATE", int(got["STATE"][0]), "DAQP's workspace state after setup", "int"),
    ]


def c_sources(out_dir):
    """(our sources, DAQP's sources, include folders) of an exported library, for a build."""
    out = Path(out_dir)
    ours = [out / "quadmpc_proposed.c", out / "qm_tables.c", out / "qm_daqp_alloc.c"]
    if (out / "qm_mathf.c").exists():
        ours.append(out / "qm_mathf.c")
    daqp = sorted((out / "daqp" / "src").glob("*.c"))
    return ours, daqp, [out, out / "daqp" / "include"]
