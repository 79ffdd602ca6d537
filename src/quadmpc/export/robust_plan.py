"""``robust``'s MPC solve in C: :meth:`~quadmpc.control.mpc.LinearMPC.solve` with robust's settings
(``cost="reference"``, ``terminal="lqr"``, ``box="ball"``, ``snap_box="staged"``, a thrust scale
and an acceleration offset), for the tracking, the shaping and the catch-up MPC of
:class:`~quadmpc.control.robust.RobustController` with one C code (``quadmpc_robust_plan.c``) and
three const table sets generated from the three Python ``LinearMPC`` objects
(``qm_rp_tables.c``). Double precision. docs/design/c-export.md "robust's plan in C" says what of
robust's plan this is and what it is not.
"""
from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np

from .generator import _DAQP, _TEMPLATES, ExportError, _c_number
from .toolchain import C_FLAGS, find_cc

__all__ = ["export_robust_plan", "build_robust_plan", "RobustPlanLibrary", "robust_plan_mpcs", "INFO_FIELDS",
           "export_robust", "build_robust", "CRobust"]

INFO_FIELDS = ("exitflag_x", "exitflag_y", "exitflag_z", "iterations_x", "iterations_y", "iterations_z", "failed_axes",
               "coupled", "coupled_exitflag", "coupled_iterations", "solves", "failures")
"""The fields of :meth:`RobustPlanLibrary.result`'s info, in order (``coupled``: 0 the per-axis
plan met the ball's rows, 1 the coupled QP replaced it, -1 the coupled QP failed)."""

_TABLE_NAMES = ("TRACK", "SHAPE", "CATCH")


def robust_plan_mpcs(controller):
    """The tracking, shaping and catch-up :class:`~quadmpc.control.mpc.LinearMPC` of ``controller``
    (a :class:`~quadmpc.control.robust.RobustController`); the shaper's when there is no catch-up
    stands in for it (the table set exists, the plan never uses it)."""
    from ..control.robust import RobustController
    if not isinstance(controller, RobustController):
        raise ExportError(f"export-c: robust's plan: controller {getattr(controller, 'name', controller)!r} is not robust")
    sh = controller.shaper
    if sh is None:
        raise ExportError("export-c: robust's plan: a robust controller without its reference shaper is not exported")
    return controller.mpc, sh.mpc, sh.catchup_mpc if sh.catchup_mpc is not None else sh.mpc


def _check_mpc(mpc, N):
    st = mpc.settings
    what = []
    if st.cost != "reference":
        what.append(f"cost {st.cost!r}")
    if st.box != "ball":
        what.append(f"box {st.box!r}")
    if st.snap_box != "staged":
        what.append(f"snap_box {st.snap_box!r}")
    if st.rate_limit > 0.0:
        what.append("a jerk box (rate_limit > 0)")
    if st.solver != "daqp":
        what.append(f"solver {st.solver!r}")
    if st.N != N:
        what.append(f"a horizon of {st.N} beside the tracking MPC's {N}")
    if what:
        raise ExportError(f"export-c: robust's plan: an MPC with {', '.join(what)} is not exported")


def _array(name, values):
    flat = np.ascontiguousarray(values, dtype=float).ravel()
    body = ",\n    ".join(", ".join(_c_number(v) for v in flat[i:i + 4]) for i in range(0, len(flat), 4))
    return f"static const double {name}[{len(flat)}] = {{\n    {body}\n}};\n"


def _table_set(tag, mpc):
    """C source of one MPC's const tables and its qm_lmpc_tables_t."""
    from ..vehicle import G
    st, v, N = mpc.settings, mpc.vehicle, mpc.settings.N
    p = f"rp_{tag.lower()}_"
    mats = {"K_ref": mpc._K_ref, "K_x": mpc._K_x, "K_u": mpc._K_u, "q_ref": mpc._q_ref, "q_x": mpc._q_x,
            "q_u": mpc._q_u, "Pa": mpc._Pa, "Ma": mpc._Ma, "Pj": mpc._Pj, "Mj": mpc._Mj, "A": mpc.A,
            "B": mpc._B_flat, "H": mpc.hessian, "C": mpc.constraint_matrix}
    if mpc.constraint_matrix.shape != (2 * N, N):
        raise ExportError("export-c: robust's plan: an MPC constraint matrix other than [Pa; I] is not exported")
    text = "".join(_array(p + k, m) for k, m in mats.items())
    tilted = st.max_tilt < 90.0 and not st.inverted
    tan_tilt = float(np.tan(np.radians(st.max_tilt))) if tilted else 0.0
    num = _c_number
    fields = [f"{p}{k}" for k in mats]
    fields += ["{" + ", ".join(num(x) for x in mpc._accel_lo[0]) + "}",
               "{" + ", ".join(num(x) for x in mpc._accel_hi[0]) + "}"]
    fields += [num(x) for x in (st.Ts, G, v.k_f, v.mass, v.k_m, v.omega_min, v.omega_max,
                                st.rotation_share * mpc._alpha_max, st.thrust_fraction, v.thrust_max,
                                st.thrust_rate_share, tan_tilt)]
    fields += [str(int(tilted)), str(int(bool(st.shortcut))), str(int(st.max_iter))]
    text += (f"/* {tag}: {st.cost} cost, {st.terminal} terminal, box {st.box}, snap_box {st.snap_box}, "
             f"g1 {st.g1:g}, w_snap {st.w_snap:g} */\n"
             f"const qm_lmpc_tables_t QM_RP_{tag} = {{\n    " + ",\n    ".join(fields) + "\n};\n")
    return text


def export_robust_plan(controller, out_dir):
    """Write robust's MPC solve (module docstring) into ``out_dir``: the templates, the three table
    sets, DAQP (vendored) and its arena allocator. Returns the files written. Raises
    :class:`~.generator.ExportError` naming what is not exported."""
    mpcs = robust_plan_mpcs(controller)
    N = mpcs[0].settings.N
    for mpc in mpcs:
        _check_mpc(mpc, N)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def put(name, text):
        (out / name).write_text(text)
        written.append(out / name)

    for name in ("quadmpc_robust_plan.h", "quadmpc_robust_plan.c", "qm_daqp_alloc.h", "qm_daqp_alloc.c",
                 "qm_daqp_arena.h"):
        put(name, (_TEMPLATES / name).read_text())
    m, n3 = 2 * N, 3 * N
    m3 = n3 + 6 * N
    axis_words = 2 * m * N + 2 * N * N + 16 * (m + N) + 256           # DAQP's M, R^-1, L and vectors
    coupled_words = 2 * m3 * n3 + 2 * n3 * n3 + 16 * (m3 + n3) + 256
    if not (out / "qm_config.h").exists():   # a whole export writes its own (the same number type)
        put("qm_config.h", "/* qm_config.h -- the exported library's number type. Generated by quadmpc. */\n"
            "#ifndef QM_CONFIG_H\n#define QM_CONFIG_H\n#include <math.h>\ntypedef double real_t;\n#endif\n")
    put("qm_rp_config.h", "/* qm_rp_config.h -- robust's plan: the horizon and DAQP's arenas. Generated by quadmpc; "
        "do not edit. */\n#ifndef QM_RP_CONFIG_H\n#define QM_RP_CONFIG_H\n"
        f"#define QM_RP_N {N}\n#define QM_RP_AXIS_ARENA_WORDS {axis_words}\n"
        f"#define QM_RP_COUPLED_ARENA_WORDS {coupled_words}\n"
        f"#define QM_RP_HAS_CATCHUP {int(controller.shaper.catchup_mpc is not None)}\n"
        f"#define QM_RP_FAR_SHARE {_c_number(controller.shaper.far_share)}\n"
        f"#define QM_RP_JOINED_P {_c_number(controller.shaper.joined[0])}\n"
        f"#define QM_RP_JOINED_V {_c_number(controller.shaper.joined[1])}\n#endif\n")
    put("qm_rp_tables.c", f"/* qm_rp_tables.c -- {controller.name} for {controller.vehicle.name}: the tracking, shaping "
        "and catch-up MPCs' tables, generated by quadmpc from the Python LinearMPC objects; do not edit. */\n"
        "#include \"quadmpc_robust_plan.h\"\n\n" + "\n".join(_table_set(t, mpc) for t, mpc in zip(_TABLE_NAMES, mpcs)))
    daqp = out / "daqp"
    for sub in ("src", "include"):
        (daqp / sub).mkdir(parents=True, exist_ok=True)
        for f in sorted((_DAQP / sub).iterdir()):
            if f.suffix in (".c", ".h"):
                shutil.copyfile(f, daqp / sub / f.name)
                written.append(daqp / sub / f.name)
    return written


def build_robust_plan(src_dir, lib_path=None, cc=None):
    """Compile :func:`export_robust_plan`'s export into a shared library (``C_FLAGS``); returns its path."""
    cc = cc or find_cc()
    if cc is None:
        raise RuntimeError("export-c: no C compiler found (set CC or install cc/gcc/clang)")
    src_dir = Path(src_dir)
    lib_path = Path(lib_path) if lib_path else src_dir / "libquadmpc_robust_plan.so"
    ours = [src_dir / n for n in ("quadmpc_robust_plan.c", "qm_rp_tables.c", "qm_daqp_alloc.c")]
    daqp = sorted((src_dir / "daqp" / "src").glob("*.c"))
    inc = [f"-I{src_dir}", f"-I{src_dir / 'daqp' / 'include'}"]
    build = src_dir / "build-plan"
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


class RobustPlanLibrary:
    """:func:`build_robust_plan`'s library loaded with ctypes (its state is static: one per path)."""

    def __init__(self, lib_path, N):
        self.N = int(N)
        lib = self.lib = ctypes.CDLL(str(lib_path))
        dp = ctypes.POINTER(ctypes.c_double)
        lib.qm_rp_init.restype = ctypes.c_int
        lib.qm_rp_solve.argtypes = [ctypes.c_int, dp, dp, dp, ctypes.c_double]
        lib.qm_rp_reset.argtypes = [ctypes.c_int, dp]
        lib.qm_rp_result.argtypes = [ctypes.c_int, dp, ctypes.POINTER(ctypes.c_int)]
        lib.qm_rp_set_memory.argtypes = [ctypes.c_int, ctypes.c_int, dp, dp, dp, dp]
        lib.qm_daqp_alloc_failures.restype = ctypes.c_ulong
        flag = lib.qm_rp_init()
        if flag < 0:
            raise RuntimeError(f"robust's plan: qm_rp_init failed ({flag})")

    @staticmethod
    def _p(a):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def reset(self, which, u_prev=None):
        u = None if u_prev is None else np.ascontiguousarray(u_prev, dtype=float)
        if self.lib.qm_rp_reset(which, None if u is None else self._p(u)) < 0:
            raise RuntimeError("robust's plan: qm_rp_reset failed")

    def solve(self, which, x, D, off, scale):
        """LinearMPC.solve of MPC ``which`` (0 track, 1 shape, 2 catch-up) from x (3, 4) [p, v, a, j],
        D (5, N+1, 3), the offset (3,) and the thrust scale; returns (snaps (N, 3), info dict)."""
        xs, Ds, o = (np.ascontiguousarray(a, dtype=float) for a in (x, D, off))
        rc = self.lib.qm_rp_solve(which, self._p(xs), self._p(Ds), self._p(o), float(scale))
        if rc != 0:
            raise RuntimeError(f"robust's plan: qm_rp_solve returned {rc}")
        snaps = np.empty((self.N, 3))
        info = (ctypes.c_int * len(INFO_FIELDS))()
        self.lib.qm_rp_result(which, self._p(snaps), info)
        return snaps, dict(zip(INFO_FIELDS, list(info)))

    def set_memory(self, which, mpc):
        """Write the memory of the Python LinearMPC ``mpc`` (previous snaps and states, u(k-1),
        u_ref(k-1)) into MPC ``which``."""
        N = self.N
        have_prev = mpc._prev_snaps is not None
        snaps = np.ascontiguousarray(mpc._prev_snaps if have_prev else np.zeros((N, 3)), dtype=float)
        states = np.ascontiguousarray(mpc._prev_states if have_prev else np.zeros((N + 1, 3, 4)), dtype=float)
        u_prev = np.ascontiguousarray(mpc._u_prev, dtype=float)
        have_uref = mpc._u_ref_prev is not None
        u_ref = np.ascontiguousarray(mpc._u_ref_prev if have_uref else np.zeros(3), dtype=float)
        self.lib.qm_rp_set_memory(which, int(have_prev) | 2 * int(have_uref), self._p(snaps), self._p(states),
                                  self._p(u_prev), self._p(u_ref))

    def alloc_failures(self):
        return int(self.lib.qm_daqp_alloc_failures())


def export_robust(controller, out_dir, float32=False):
    """Write robust's whole step (``quadmpc_robust.c``/``.h``: the attitude step of
    :func:`~.robust_filters.export_robust_attitude` and ``qm_robust_plan``, RobustController.plan,
    on :func:`export_robust_plan`'s MPC solve) into ``out_dir``. Returns the files written.
    Raises :class:`~.generator.ExportError` naming what is not exported (float32: the plan's
    solve is double only)."""
    from .. import __version__
    from .robust_filters import export_robust_attitude
    if float32:
        raise ExportError("export-c: robust's plan in float32 is not exported (its MPC solve is double only)")
    if getattr(controller, "accel_source", "plan") != "plan":
        raise ExportError("export-c: robust's plan: accel_source other than 'plan' is not exported")
    written = export_robust_attitude(controller, out_dir, float32=False)
    written += export_robust_plan(controller, out_dir)
    out = Path(out_dir)
    subst = {"@VEHICLE@": controller.vehicle.name, "@QUADMPC_VERSION@": __version__}
    for name in ("quadmpc_robust.h", "quadmpc_robust.c"):
        text = (_TEMPLATES / name).read_text()
        for k, v in subst.items():
            text = text.replace(k, v)
        (out / name).write_text(text)
        written.append(out / name)
    return list(dict.fromkeys(written))


def robust_sources(out_dir):
    """(our sources, DAQP's sources, include folders) of :func:`export_robust`'s export."""
    from .robust_filters import robust_attitude_sources
    ours, daqp, incs = robust_attitude_sources(out_dir)
    out = Path(out_dir)
    ours = [out / "quadmpc_robust.c" if p.name == "quadmpc_robust_update.c" else p for p in ours]
    return ours + [out / "quadmpc_robust_plan.c", out / "qm_rp_tables.c"], daqp, incs


def build_robust(src_dir, lib_path=None, cc=None):
    """Compile :func:`export_robust`'s export into a shared library (``C_FLAGS``); returns its path."""
    cc = cc or find_cc()
    if cc is None:
        raise RuntimeError("export-c: no C compiler found (set CC or install cc/gcc/clang)")
    src_dir = Path(src_dir)
    lib_path = Path(lib_path) if lib_path else src_dir / "libquadmpc_robust.so"
    ours, daqp, incs = robust_sources(src_dir)
    inc = [f"-I{p}" for p in incs]
    build = src_dir / "build-robust-whole"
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


class CRobust:
    """``robust`` with its whole step in C (:func:`export_robust`) behind the
    :class:`~quadmpc.interfaces.Controller` protocol: each plan is ``qm_robust_plan`` with the
    reference's position ... snap at t + k Ts, each attitude step ``qm_robust_update``.

    Parameters
    ----------
    controller : RobustController
    build_dir : path
    """

    compiled = False

    def __init__(self, controller, build_dir):
        from .robust_filters import RobustAttitudeLibrary
        build_dir = Path(build_dir)
        export_robust(controller, build_dir)
        path = build_robust(build_dir)
        self.name = f"{controller.name} (C)"
        self.dt, self.plan_period = controller.dt, controller.plan_period
        st = controller.mpc.settings
        self._offsets = st.Ts * np.arange(st.N + 1)
        self.lib = RobustAttitudeLibrary(path, controller.estimator.params.accel_lag + 1, st.N)
        lib = self.lib.lib
        lib.qm_robust_plan.restype = ctypes.c_int
        lib.qm_robust_plan.argtypes = [ctypes.c_double, ctypes.POINTER(self.lib.Meas), ctypes.c_void_p,
                                       ctypes.POINTER(ctypes.c_double)]
        if lib.qm_robust_plan_init() != 0:
            raise RuntimeError("qm_robust_plan_init failed")
        self._attitude = _attitude_step(self.lib)
        self.reset()

    def reset(self):
        self.lib.reset()
        self.lib.lib.qm_robust_plan_reset()

    def plan(self, t, meas, reference):
        from ..control.robust import _derivatives
        from ..interfaces import ControllerError, ControllerStop, kernel_status
        from ..interfaces import SENSOR_FAULT_BASE
        D = np.ascontiguousarray(_derivatives(reference, t + self._offsets), dtype=float)
        m = self.lib.meas(meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B, np.asarray(meas.valid, dtype=float))
        fs = ctypes.c_double(float("nan"))
        code = int(self.lib.lib.qm_robust_plan(float(t), ctypes.byref(m), D.ctypes.data, ctypes.byref(fs)))
        if code >= SENSOR_FAULT_BASE:
            raise ControllerStop(kernel_status(code, t, fs.value))
        if code != 0:
            raise ControllerError(f"qm_robust_plan code {code}")

    def update(self, t, meas, reference):
        return self._attitude(t, meas, reference)


def _attitude_step(lib):
    """CRobustAttitude.update on ``lib`` (the same conversion of qm_robust_update's command)."""
    from .robust_filters import CRobustAttitude
    shell = CRobustAttitude.__new__(CRobustAttitude)
    shell.lib = lib
    return shell.update
