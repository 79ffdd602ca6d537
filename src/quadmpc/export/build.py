"""Build an exported C library with the host's C compiler and fly it as a quadmpc controller.

:func:`build_shared` compiles the export of :func:`~.generator.export_c` into a shared library
(``-std=c99 -ffp-contract=off``: no fused multiply-adds, so that the sums are the ones the C
source writes); :class:`CLibrary` loads it with ctypes; :class:`CController` implements the
:class:`~quadmpc.interfaces.Controller` protocol on it, so any quadmpc loop flies the C code
(software in the loop).
"""
from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..interfaces import Command, ControllerError
from .generator import c_sources, export_c
from .toolchain import C_FLAGS, find_cc

__all__ = ["find_cc", "build_shared", "CLibrary", "CController", "C_FLAGS", "undefined_symbols", "build_m4", "m4_size",
           "run_qemu", "build_host_replay", "M4_FLAGS"]


_ERRORS = {1: "attitude law produced a non-finite torque or thrust",
           2: "active-set allocation did not terminate; please report this",
           3: "C controller input: a NaN or inf", 4: "C controller: qm_update before the first qm_plan",
           5: "C controller: called before qm_init"}




def build_shared(src_dir, lib_path=None, cc=None, extra_flags=()):
    """Compile the exported library in ``src_dir`` into a shared library; returns its path.

    Raises RuntimeError with the compiler's message if the build fails or no compiler is found.
    """
    cc = cc or find_cc()
    if cc is None:
        raise RuntimeError("export-c: no C compiler found (set CC or install cc/gcc/clang)")
    src_dir = Path(src_dir)
    lib_path = Path(lib_path) if lib_path else src_dir / "libquadmpc_proposed.so"
    ours, daqp, incs = c_sources(src_dir)
    inc = [f"-I{p}" for p in incs]
    objs = []
    for src in ours + daqp:
        obj = src_dir / "build" / (src.stem + ".o")
        obj.parent.mkdir(exist_ok=True)
        forced = ["-include", "qm_daqp_alloc.h"] if src in daqp else []
        cmd = [cc, *C_FLAGS, *extra_flags, "-fPIC", *inc, *forced, "-c", str(src), "-o", str(obj)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"export-c: compiling {src.name} failed:\n{done.stderr}")
        objs.append(str(obj))
    done = subprocess.run([cc, "-shared", "-Wl,-Bsymbolic", *extra_flags, "-o", str(lib_path), *objs, "-lm"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: linking failed:\n{done.stderr}")
    return lib_path


def undefined_symbols(lib_path):
    """The symbols a shared library takes from elsewhere (``nm -D --undefined-only``)."""
    done = subprocess.run(["nm", "-D", "--undefined-only", str(lib_path)], capture_output=True, text=True, check=True)
    return sorted({line.split()[-1].split("@")[0] for line in done.stdout.splitlines() if line.strip()})


class CLibrary:
    """An exported controller's shared library, loaded with ctypes (one per process and path:
    the library's state is static)."""

    def __init__(self, lib_path, N, float32=False):
        self.N = int(N)
        self.float32 = bool(float32)
        self.real = ctypes.c_float if float32 else ctypes.c_double
        self.dtype = np.float32 if float32 else np.float64
        real = self.real

        class Meas(ctypes.Structure):
            _fields_ = [("p_W", real * 3), ("v_W", real * 3), ("a_W", real * 3), ("R_WB", real * 9),
                        ("w_B", real * 3)]

        class Yaw(ctypes.Structure):
            _fields_ = [("yaw", real), ("yaw_rate", real), ("yaw_acc", real)]

        class Cmd(ctypes.Structure):
            _fields_ = [("rpm", real * 4), ("thrust", real), ("torque_B", real * 3), ("R_WB_des", real * 9),
                        ("w_B_des", real * 3), ("dw_B_des", real * 3), ("p_W_des", real * 3),
                        ("v_W_des", real * 3), ("a_W_des", real * 3), ("saturated", ctypes.c_int),
                        ("solver_ok", ctypes.c_int), ("mpc_failures", ctypes.c_int)]

        self.Meas, self.Yaw, self.Cmd = Meas, Yaw, Cmd
        self.lib = ctypes.CDLL(str(lib_path))
        lib = self.lib
        lib.qm_init.restype = ctypes.c_int
        lib.qm_reset.restype = None
        lib.qm_plan.restype = ctypes.c_int
        lib.qm_plan.argtypes = [real, ctypes.POINTER(Meas), ctypes.c_void_p]
        lib.qm_update.restype = ctypes.c_int
        lib.qm_update.argtypes = [real, ctypes.POINTER(Meas), ctypes.POINTER(Yaw), ctypes.POINTER(Cmd)]
        lib.qm_plan_info.argtypes = [ctypes.c_int * 3] * 3
        lib.qm_daqp_alloc_failures.restype = ctypes.c_ulong
        lib.qm_plan_snaps.restype = real
        lib.qm_plan_snaps.argtypes = [ctypes.c_void_p]
        self._meas, self._yaw, self._cmd = Meas(), Yaw(), Cmd()
        self._ref = np.zeros((self.N, 3), dtype=self.dtype)
        code = lib.qm_init()
        if code != 0:
            raise RuntimeError(f"qm_init: {_ERRORS.get(code, code)}")

    def _set_meas(self, meas):
        m = self._meas
        m.p_W[:], m.v_W[:], m.a_W[:] = (list(map(float, meas.p_W)), list(map(float, meas.v_W)),
                                        list(map(float, meas.a_W)))
        m.R_WB[:] = list(map(float, np.asarray(meas.R_WB).ravel()))
        m.w_B[:] = list(map(float, meas.w_B))

    def reset(self):
        self.lib.qm_reset()

    def plan(self, t, meas, ref_positions):
        """qm_plan; returns its code."""
        self._set_meas(meas)
        self._ref[:] = ref_positions
        return self.lib.qm_plan(t, ctypes.byref(self._meas), self._ref.ctypes.data)

    def update(self, t, meas, yaw, yaw_rate, yaw_acc):
        """qm_update; returns (code, the qm_command_t)."""
        self._set_meas(meas)
        y = self._yaw
        y.yaw, y.yaw_rate, y.yaw_acc = yaw, yaw_rate, yaw_acc
        code = self.lib.qm_update(t, ctypes.byref(self._meas), ctypes.byref(y), ctypes.byref(self._cmd))
        return code, self._cmd

    def plan_snaps(self):
        """(t0, snaps (N, 3)) of the last qm_plan."""
        out = np.zeros((self.N, 3), dtype=self.dtype)
        t0 = self.lib.qm_plan_snaps(out.ctypes.data)
        return float(t0), out.astype(float)

    def alloc_failures(self):
        """Requests DAQP made beyond an open arena (0: every workspace fitted, none after qm_init)."""
        return int(self.lib.qm_daqp_alloc_failures())

    def plan_box(self):
        """The acceleration box (lo, hi), (N, 3) each, m/s^2, of the last plan's stages."""
        lo, hi = np.zeros((self.N, 3), dtype=self.dtype), np.zeros((self.N, 3), dtype=self.dtype)
        self.lib.qm_plan_box(ctypes.c_void_p(lo.ctypes.data), ctypes.c_void_p(hi.ctypes.data))
        return lo.astype(float), hi.astype(float)

    def plan_info(self):
        """Per axis: settled by the shortcut, DAQP exit flag, iterations (of the last qm_plan)."""
        a, b, c = (ctypes.c_int * 3)(), (ctypes.c_int * 3)(), (ctypes.c_int * 3)()
        self.lib.qm_plan_info(a, b, c)
        return list(a), list(b), list(c)


class CController:
    """The exported C controller behind the :class:`~quadmpc.interfaces.Controller` protocol.

    Parameters
    ----------
    controller : MPCController
        The Python controller to export (``proposed``); its name, rates and horizon are kept.
    build_dir : path
        Where the export and its build go.
    float32 : bool
        ``real_t`` float instead of double.
    """

    compiled = False

    def __init__(self, controller, build_dir, float32=False):
        build_dir = Path(build_dir)
        export_c(controller, build_dir, float32=float32)
        lib = build_shared(build_dir, build_dir / f"libquadmpc_proposed_{'f32' if float32 else 'f64'}.so")
        self.name = f"{controller.name} (C{', float32' if float32 else ''})"
        self.dt = controller.dt
        self.plan_period = controller.plan_period
        st = controller.mpc.settings
        self._offsets = st.Ts * np.arange(1, st.N + 1)
        self.lib = CLibrary(lib, st.N, float32)
        self.library_path = lib

    def reset(self):
        self.lib.reset()

    def plan(self, t, meas, reference):
        code = self.lib.plan(t, meas, reference.positions(t + self._offsets))
        if code != 0:
            raise ControllerError(_ERRORS.get(code, f"qm_plan code {code}"))

    def update(self, t, meas, reference):
        ref = reference.sample(t)
        code, c = self.lib.update(t, meas, ref.yaw, ref.yaw_rate, ref.yaw_acc)
        if code != 0:
            raise ControllerError(_ERRORS.get(code, f"qm_update code {code}"))
        a = lambda x, shape=None: np.array(x[:], dtype=float) if shape is None else np.array(x[:], dtype=float).reshape(shape)
        return Command(rpm=a(c.rpm), thrust=float(c.thrust), torque_B=a(c.torque_B), R_WB_des=a(c.R_WB_des, (3, 3)),
                       w_B_des=a(c.w_B_des), dw_B_des=a(c.dw_B_des), p_W_des=a(c.p_W_des), v_W_des=a(c.v_W_des),
                       a_W_des=a(c.a_W_des), solver_ok=bool(c.solver_ok), solve_ms=float("nan"),
                       saturated=bool(c.saturated), mpc_failures=int(c.mpc_failures))


M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os", "-ffp-contract=off",
            "-std=c99", "-fno-math-errno", "-ffunction-sections", "-fdata-sections")
"""Flags of the Cortex-M4F cross-build (single-precision FPU, hard-float calling convention)."""

M4_TEMPLATES = ("qm_m4_start.c", "qm_m4.ld", "qm_size_main.c")


def _m4_objects(src_dir, cc, extra=(), defines=()):
    src_dir = Path(src_dir)
    ours, daqp, incs = c_sources(src_dir)
    inc = [f"-I{p}" for p in incs]
    objs = []
    build = src_dir / "build-m4"
    build.mkdir(exist_ok=True)
    for src in ours + daqp + [Path(s) for s in extra]:
        obj = build / (src.stem + ".o")
        forced = ["-include", "qm_daqp_alloc.h"] if src in daqp else []
        done = subprocess.run([cc, *M4_FLAGS, *defines, *inc, *forced, "-c", str(src), "-o", str(obj)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"export-c: cross-compiling {src.name} failed:\n{done.stderr}")
        objs.append(str(obj))
    return objs


def build_m4(src_dir, replay=False, cc="arm-none-eabi-gcc"):
    """Cross-build for a Cortex-M4F: with ``replay``, the semihosting replay image for qemu's
    netduinoplus2 (qm_replay.c, :mod:`.replay`); without, the size image (qm_size_main.c: every
    API function once). Returns the ELF's path."""
    from .generator import _TEMPLATES
    src_dir = Path(src_dir)
    if shutil.which(cc) is None:
        raise RuntimeError(f"export-c: {cc} not found (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    for name in M4_TEMPLATES:
        shutil.copyfile(_TEMPLATES / name, src_dir / name)
    if replay:
        extra, specs, elf = [src_dir / "qm_replay.c", src_dir / "qm_replay_data.c"], "--specs=rdimon.specs", "replay"
    else:
        extra, specs, elf = [src_dir / "qm_size_main.c"], "--specs=nosys.specs", "size"
    objs = _m4_objects(src_dir, cc, [src_dir / "qm_m4_start.c", *extra], ["-DQM_REPLAY_SYSTICK"] if replay else [])
    out = src_dir / f"quadmpc_proposed_m4_{elf}.elf"
    done = subprocess.run([cc, *M4_FLAGS, specs, "--specs=nano.specs", f"-T{src_dir / 'qm_m4.ld'}",
                           "-Wl,--gc-sections", "-o", str(out), *objs, "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: cross-linking failed:\n{done.stderr}")
    return out


def m4_size(elf, tool="arm-none-eabi-size"):
    """(flash, static RAM) bytes of an ELF: text + data, data + bss (``arm-none-eabi-size``)."""
    done = subprocess.run([tool, str(elf)], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in done.stdout.splitlines()[1].split()[:3])
    return text + data, data + bss


def run_qemu(elf, timeout=600):
    """Run a replay image on qemu's netduinoplus2 with semihosting; returns its output. With
    ``-icount shift=0`` the emulated clock advances 1 ns per instruction, so the SysTick (the
    STM32F405's 168 MHz core clock) counts 0.168 ticks per instruction executed."""
    done = subprocess.run(["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none",
                           "-icount", "shift=0",
                           "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)],
                          capture_output=True, text=True, timeout=timeout)
    return done.stdout


def build_host_replay(src_dir, cc=None):
    """The replay driver built for the host (the same C, ``C_FLAGS``); returns the executable."""
    cc = cc or find_cc()
    src_dir = Path(src_dir)
    ours, daqp, incs = c_sources(src_dir)
    inc = [f"-I{p}" for p in incs]
    objs = []
    build = src_dir / "build-replay"
    build.mkdir(exist_ok=True)
    for src in ours + daqp + [src_dir / "qm_replay.c", src_dir / "qm_replay_data.c"]:
        obj = build / (src.stem + ".o")
        forced = ["-include", "qm_daqp_alloc.h"] if src in daqp else []
        done = subprocess.run([cc, *C_FLAGS, *inc, *forced, "-c", str(src), "-o", str(obj)], capture_output=True,
                              text=True)
        if done.returncode != 0:
            raise RuntimeError(f"export-c: compiling {src.name} failed:\n{done.stderr}")
        objs.append(str(obj))
    exe = src_dir / "qm_replay_host"
    done = subprocess.run([cc, "-o", str(exe), *objs, "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"export-c: linking the replay failed:\n{done.stderr}")
    return exe
