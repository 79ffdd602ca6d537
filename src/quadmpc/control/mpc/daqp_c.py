"""DAQP's C library called from compiled code: the persistent axis QPs of Eq. (21) without Python.

The ``daqp`` wheel's extension module is DAQP's C library with a Cython front
(``daqp.Model``). Its C entry points (``setup_daqp_main``, ``daqp_update_ldp``,
``daqp_solve``, ...) are exported, so compiled code can call them directly: their addresses
are looked up once through :mod:`ctypes` and handed to the kernels as integers
(:class:`DAQPFunctions`), and :func:`_call` casts an address to the function's C type at the
call (an intrinsic: nothing is baked into the cached machine code, so the kernels stay cached
on disk). The structs the functions take are byte buffers laid out as in DAQP 0.11.0's
``types.h`` and ``api.h`` (the vendored headers of :mod:`quadmpc.export`, the same version as
the wheel): :class:`DAQPProblem`, :class:`DAQPResult`, :class:`DAQPSettings` and
:class:`DAQPWorkspace` mirror them field by field, for their sizes and offsets.

:func:`new_model_nb`, :func:`solve_nb` repeat, call for call, what
:class:`~quadmpc.control.mpc.backends.DAQPSolver` does through ``daqp.Model``: a fresh
workspace set up with ``f = 0``, ``bupper = 1e30``, ``blower = -1e30`` and the settings'
``iter_limit``; per solve ``daqp_update_ldp`` of ``f``, ``bupper``, ``blower`` (bounds clipped
to +-1e30) and ``daqp_solve`` from the previous working set; a solve that ends neither solved
nor infeasible retried once on a fresh workspace. The same C code on the same numbers in the
same order: the solutions are the Python backend's bit for bit (tests/test_compiled_plan.py).
"""
from __future__ import annotations

import ctypes
import weakref
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from ..._nbvec import NB

__all__ = ["DAQPFunctions", "DAQPModels", "DAQPOneShot", "daqp_functions", "daqp_models", "daqp_one_shot",
           "new_model_nb", "solve_nb", "quadprog_nb", "free_models_nb", "clock_nb", "DAQP_INF", "EXIT_SOLVED",
           "EXIT_INFEASIBLE"]

DAQP_INF = 1e30
"""DAQP's "no bound" (the Python backend clips to it too)."""
EXIT_SOLVED, EXIT_INFEASIBLE = 1, -1
_UPDATE_V, _UPDATE_D = 4, 8       # DAQP_UPDATE_v, DAQP_UPDATE_d (constants.h)

_p, _i, _d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double


class DAQPProblem(ctypes.Structure):
    """types.h ``DAQPProblem``."""
    _fields_ = [("n", _i), ("m", _i), ("ms", _i), ("H", _p), ("f", _p), ("A", _p), ("bupper", _p),
                ("blower", _p), ("sense", _p), ("break_points", _p), ("nh", _i), ("problem_type", _i)]


class DAQPSettings(ctypes.Structure):
    """types.h ``DAQPSettings``."""
    _fields_ = [("primal_tol", _d), ("dual_tol", _d), ("zero_tol", _d), ("pivot_tol", _d), ("progress_tol", _d),
                ("cycle_tol", _i), ("iter_limit", _i), ("fval_bound", _d), ("eps_prox", _d), ("eta_prox", _d),
                ("rho_soft", _d), ("rel_subopt", _d), ("abs_subopt", _d), ("sing_tol", _d), ("refactor_tol", _d),
                ("time_limit", _d), ("w_soft", _d), ("eq_reduction", _i), ("presolve", _i)]


class DAQPResult(ctypes.Structure):
    """api.h ``DAQPResult``."""
    _fields_ = [("x", _p), ("lam", _p), ("fval", _d), ("soft_slack", _d), ("exitflag", _i), ("iter", _i),
                ("nodes", _i), ("solve_time", _d), ("setup_time", _d)]


class DAQPWorkspace(ctypes.Structure):
    """types.h ``DAQPWorkspace`` (every field, for its size and the offset of ``settings``)."""
    _fields_ = [("qp", _p), ("n", _i), ("m", _i), ("ms", _i), ("M", _p), ("dupper", _p), ("dlower", _p),
                ("Rinv", _p), ("v", _p), ("sense", _p), ("scaling", _p), ("RinvD", _p), ("x", _p), ("xold", _p),
                ("lam", _p), ("lam_star", _p), ("u", _p), ("fval", _d), ("L", _p), ("D", _p), ("xldl", _p),
                ("zldl", _p), ("reuse_ind", _i), ("WS", _p), ("n_active", _i), ("iterations", _i),
                ("sing_ind", _i), ("prox_mask", _p), ("n_prox", _i), ("soft_slack", _d), ("settings", _p),
                ("bnb", _p), ("outer_iter", _i), ("hierarchy", _p), ("avi", _p), ("eq", _p), ("timer", _p),
                ("Mu", _p), ("rho_ls", _p), ("rho_us", _p), ("w_ls", _p), ("w_us", _p), ("state", _i)]


_WORK_WORDS = (ctypes.sizeof(DAQPWorkspace) + 7) // 8
_SETTINGS_WORD = DAQPWorkspace.settings.offset // 8
_ITER_LIMIT_OFFSET = DAQPSettings.iter_limit.offset
_RES_WORDS = (ctypes.sizeof(DAQPResult) + 7) // 8
_EXIT_INT = DAQPResult.exitflag.offset // 4        # index in the result buffer viewed as int32
_ITER_INT = DAQPResult.iter.offset // 4
_QP_WORDS = (ctypes.sizeof(DAQPProblem) + 7) // 8
assert DAQPWorkspace.settings.offset % 8 == 0 and DAQPResult.fval.offset == 16


class DAQPFunctions(NamedTuple):
    """Addresses of DAQP's C functions (and of ``clock_gettime``, 0 where there is none)."""

    setup_main: int
    update_ldp: int
    solve: int
    allocate_settings: int
    free_workspace: int
    free_ldp: int
    clock: int
    quadprog: int
    default_settings: int


def _address(f):
    return int(ctypes.cast(f, ctypes.c_void_p).value)


_FUNCTIONS = None


def daqp_library():
    """The C library the ``daqp`` package loads (its extension module), through ctypes."""
    import daqp

    return ctypes.CDLL(daqp.__file__)


def daqp_functions():
    """The :class:`DAQPFunctions` of the installed ``daqp`` (looked up once)."""
    global _FUNCTIONS
    if _FUNCTIONS is None:
        lib = daqp_library()
        try:
            clock = _address(ctypes.CDLL(None).clock_gettime)
        except (AttributeError, OSError, TypeError):   # no clock_gettime: solve times are NaN
            clock = 0
        _FUNCTIONS = DAQPFunctions(_address(lib.setup_daqp_main), _address(lib.daqp_update_ldp),
                                   _address(lib.daqp_solve), _address(lib.allocate_daqp_settings),
                                   _address(lib.free_daqp_workspace), _address(lib.free_daqp_ldp), clock,
                                   _address(lib.daqp_quadprog), _address(lib.daqp_default_settings))
    return _FUNCTIONS


class DAQPModels(NamedTuple):
    """Three persistent DAQP workspaces (one per axis) on one Hessian and constraint matrix.

    Attributes
    ----------
    work : (3, W) int64
        The ``DAQPWorkspace`` structs (zeroed before each setup, as ``calloc`` gives them).
    qp : (3, P) int64
        The ``DAQPProblem`` structs, pointing at ``H``, ``A`` and the axis's rows of ``f``,
        ``bupper``, ``blower``, ``sense``.
    qp32 : int32 view of ``qp`` (its int fields)
    H : (n, n), A : (m, n)
        The QP's matrices, row major (not written).
    f : (3, n); bupper, blower : (3, m); sense : (3, m) int32
        The vectors DAQP reads.
    res : (3, R) int64, res32 its int32 view
        The ``DAQPResult`` structs, pointing at ``x`` and ``lam``.
    x : (3, n); lam : (3, m)
        DAQP's solution and multipliers.
    setup_time : (3,)
    has_model : (3,) int64
        1 where the workspace holds a set-up problem (its C memory is to be freed).
    iter_limit : int
    """

    work: np.ndarray
    qp: np.ndarray
    qp32: np.ndarray
    H: np.ndarray
    A: np.ndarray
    f: np.ndarray
    bupper: np.ndarray
    blower: np.ndarray
    sense: np.ndarray
    res: np.ndarray
    res32: np.ndarray
    x: np.ndarray
    lam: np.ndarray
    setup_time: np.ndarray
    has_model: np.ndarray
    iter_limit: int

    def __deepcopy__(self, memo):
        """A copy has workspaces of its own, not set up (a copied byte image of a workspace
        would point at the original's C memory)."""
        return daqp_models(self.H, self.A, self.iter_limit)

    def __reduce__(self):
        return daqp_models, (self.H, self.A, self.iter_limit)


def daqp_models(H, A, iter_limit):
    """Fresh :class:`DAQPModels` for ``min 0.5 U' H U + f' U, blower <= A U <= bupper`` (no model
    set up yet: :func:`new_model_nb`). Their C memory is freed when the returned tuple is
    collected."""
    H = np.array(H, dtype=np.float64, order="C")
    A = np.array(A, dtype=np.float64, order="C")
    m, n = A.shape
    memory = np.zeros((3, _WORK_WORDS), np.int64)    # the workspaces' bytes; the tuple holds a view of it
    md = DAQPModels(memory[:], np.zeros((3, _QP_WORDS), np.int64), None, H, A,
                    np.zeros((3, n)), np.full((3, m), DAQP_INF), np.full((3, m), -DAQP_INF),
                    np.zeros((3, m), np.int32), np.zeros((3, _RES_WORDS), np.int64), None, np.zeros((3, n)),
                    np.zeros((3, m)), np.zeros(3), np.zeros(3, np.int64), int(iter_limit))
    md = md._replace(qp32=md.qp.view(np.int32), res32=md.res.view(np.int32))
    for i in range(3):
        qp = DAQPProblem.from_buffer(md.qp[i])
        qp.n, qp.m, qp.ms = n, m, 0
        qp.H, qp.f, qp.A = H.ctypes.data, md.f[i].ctypes.data, A.ctypes.data
        qp.bupper, qp.blower, qp.sense = md.bupper[i].ctypes.data, md.blower[i].ctypes.data, md.sense[i].ctypes.data
        qp.break_points, qp.nh, qp.problem_type = None, 0, 0
    # when the last view of the bytes goes, free the C memory their structs point at (numpy calls
    # the finaliser before it frees the bytes; the finaliser holds only their addresses)
    weakref.finalize(memory, _free, tuple(int(memory[i].ctypes.data) for i in range(3)), md.has_model)
    return md


def _free(addresses, has_model):
    fns = daqp_functions()
    for i, w in enumerate(addresses):
        if has_model[i]:
            ctypes.CFUNCTYPE(None, ctypes.c_void_p)(fns.free_workspace)(w)
            ctypes.CFUNCTYPE(None, ctypes.c_void_p)(fns.free_ldp)(w)
            has_model[i] = 0


# ---------------------------------------------------------------------------------------
# Calls through an address (numba intrinsics: the address is a run-time integer)
# ---------------------------------------------------------------------------------------
def _llvm(kind):
    return ir.IntType(32) if kind == "i" else ir.IntType(8).as_pointer()


def _caller(kinds, returns):
    """An intrinsic ``f(address, *args)`` calling the C function at ``address`` whose arguments
    are ``kinds`` ("p" a pointer, passed as an integer; "i" a C int) and which returns a C int
    (``returns``, as int64) or nothing."""

    def typer(address, args):
        if len(args) != len(kinds) or not all(isinstance(a, types.Integer) for a in (address,) + tuple(args)):
            return None
        sig = (types.int64 if returns else types.void)(address, *args)

        def codegen(context, builder, signature, llargs):
            fnty = ir.FunctionType(ir.IntType(32) if returns else ir.VoidType(), [_llvm(k) for k in kinds])
            fn = builder.inttoptr(llargs[0], fnty.as_pointer())
            vals = []
            for k, v in zip(kinds, llargs[1:]):
                if k == "p":
                    vals.append(builder.inttoptr(v, _llvm("p")))
                else:
                    vals.append(builder.trunc(v, ir.IntType(32)) if v.type.width > 32 else v)
            out = builder.call(fn, vals)
            return builder.sext(out, ir.IntType(64)) if returns else context.get_dummy_value()

        return sig, codegen

    n = len(kinds)
    if n == 1:
        def call(typingctx, address, a):
            return typer(address, (a,))
    elif n == 2:
        def call(typingctx, address, a, b):
            return typer(address, (a, b))
    elif n == 3:
        def call(typingctx, address, a, b, c):
            return typer(address, (a, b, c))
    else:
        def call(typingctx, address, a, b, c, d):
            return typer(address, (a, b, c, d))
    return intrinsic(call)


_call_p = _caller("p", False)             # void f(void*)
_call_pp = _caller("pp", False)           # void f(void*, void*)
_call_ipp = _caller("ipp", True)          # int f(int, void*, void*)
_call_pppi = _caller("pppi", True)        # int f(void*, void*, void*, int)
_call_ip = _caller("ip", True)            # int f(int, void*)
_call_ppp = _caller("ppp", False)         # void f(void*, void*, void*)


@intrinsic
def _store_i32(typingctx, address, value):
    """``*(int *) address = value``."""
    if not (isinstance(address, types.Integer) and isinstance(value, types.Integer)):
        return None

    def codegen(context, builder, signature, llargs):
        ptr = builder.inttoptr(llargs[0], ir.IntType(32).as_pointer())
        v = llargs[1]
        builder.store(builder.trunc(v, ir.IntType(32)) if v.type.width > 32 else v, ptr)
        return context.get_dummy_value()

    return types.void(address, value), codegen


@njit(**NB)
def clock_nb(fns, ts):
    """Monotonic time, s (``clock_gettime(CLOCK_MONOTONIC)``; NaN without it); ``ts`` (2,) int64."""
    if fns.clock == 0:
        return np.nan
    _call_ip(fns.clock, np.int64(1), ts.ctypes.data)   # CLOCK_MONOTONIC = 1 on Linux
    return ts[0] + 1e-9 * ts[1]


@njit(**NB)
def new_model_nb(fns, md, i):
    """A fresh workspace for axis ``i``, as ``daqp.Model()`` then ``setup(H, 0, A, 1e30, -1e30)``
    and ``settings = {"iter_limit": ...}`` (DAQPSolver._new_model). Returns setup's exit flag."""
    w = md.work[i].ctypes.data
    if md.has_model[i] != 0:
        _call_p(fns.free_workspace, w)
        _call_p(fns.free_ldp, w)
        md.has_model[i] = 0
    md.work[i, :] = 0
    md.f[i, :] = 0.0
    md.bupper[i, :] = DAQP_INF
    md.blower[i, :] = -DAQP_INF
    md.sense[i, :] = 0
    _call_p(fns.allocate_settings, w)
    flag = _call_pppi(fns.setup_main, md.qp[i].ctypes.data, w, md.setup_time[i:].ctypes.data, np.int64(0))
    if flag < 0:
        md.work[i, :] = 0    # setup freed what it had allocated
        return flag
    md.has_model[i] = 1
    _store_i32(md.work[i, _SETTINGS_WORD] + _ITER_LIMIT_OFFSET, np.int64(md.iter_limit))
    return flag


@njit(**NB)
def _update_solve(fns, md, i, q, l, u):
    """``Model.update(f=q, bupper=u, blower=l)`` then ``Model.solve()``: (update flag, exit flag,
    iterations); the solution in ``md.x[i]``."""
    for r in range(q.shape[0]):
        md.f[i, r] = q[r]
    for r in range(l.shape[0]):
        lo, hi = l[r], u[r]
        md.blower[i, r] = lo if lo > -DAQP_INF else -DAQP_INF     # np.maximum(l, -1e30)
        md.bupper[i, r] = hi if hi < DAQP_INF else DAQP_INF       # np.minimum(u, 1e30)
    w = md.work[i].ctypes.data
    flag = _call_ipp(fns.update_ldp, np.int64(_UPDATE_V | _UPDATE_D), w, md.qp[i].ctypes.data)
    if flag < 0:
        return flag, 0, 0
    md.res[i, :] = 0
    md.res[i, 0] = md.x[i].ctypes.data
    md.res[i, 1] = md.lam[i].ctypes.data
    _call_pp(fns.solve, md.res[i].ctypes.data, w)
    return flag, md.res32[i, _EXIT_INT], md.res32[i, _ITER_INT]


@njit(**NB)
def solve_nb(fns, md, i, q, l, u, U):
    """DAQPSolver.solve for axis ``i``: writes the solution into ``U``; returns (ok, exit flag,
    iterations, update flag). A solve that is neither solved nor infeasible is retried once on
    a fresh workspace."""
    flag, exitflag, iters = _update_solve(fns, md, i, q, l, u)
    if flag < 0:
        U[:] = np.nan
        return False, 0, 0, flag
    if exitflag != EXIT_SOLVED and exitflag != EXIT_INFEASIBLE:
        new_model_nb(fns, md, i)
        flag, exitflag, iters = _update_solve(fns, md, i, q, l, u)
    for r in range(U.shape[0]):
        U[r] = md.x[i, r]
    return exitflag == EXIT_SOLVED, exitflag, iters, flag


@njit(**NB)
def free_models_nb(fns, md):
    """Free the C memory of every set-up workspace."""
    for i in range(3):
        if md.has_model[i] != 0:
            w = md.work[i].ctypes.data
            _call_p(fns.free_workspace, w)
            _call_p(fns.free_ldp, w)
            md.has_model[i] = 0
            md.work[i, :] = 0


# ---------------------------------------------------------------------------------------
# One-shot solves: ``daqp.solve`` (``daqp_quadprog``) on caller-owned buffers
# ---------------------------------------------------------------------------------------
class DAQPOneShot(NamedTuple):
    """The buffers of ``daqp.solve(H, f, A, bupper, blower, iter_limit=...)`` for problems of at
    most ``n`` variables and ``m`` bounds (the first ``ms`` of them simple bounds on the
    variables, the others rows of ``A``), set up once: ``daqp_quadprog`` builds its workspace
    inside each call, as ``daqp.solve`` does.

    Attributes
    ----------
    qp : int64 words, qp32 its int32 view
        The ``DAQPProblem`` struct, pointing at ``H``, ``f``, ``A``, ``bupper``, ``blower``,
        ``sense``; :func:`quadprog_nb` sets its ``m`` per call.
    settings : int64 words
        ``daqp_default_settings`` with ``eps_prox = 0`` and the ``iter_limit`` (the
        settings ``daqp.solve`` passes by default).
    res : int64 words, res32 its int32 view
        The ``DAQPResult`` struct, pointing at ``x`` and ``lam``.
    H : (n, n); f, x : (n,); A : (m - ms, n); bupper, blower, lam : (m,); sense : (m,) int32
    """

    qp: np.ndarray
    qp32: np.ndarray
    settings: np.ndarray
    res: np.ndarray
    res32: np.ndarray
    H: np.ndarray
    f: np.ndarray
    A: np.ndarray
    bupper: np.ndarray
    blower: np.ndarray
    sense: np.ndarray
    x: np.ndarray
    lam: np.ndarray

    def _sizes(self):
        return (self.H.shape[0], self.bupper.shape[0], int(self.qp32[_MS_INT]),
                int(self.settings.view(np.int32)[_ITER_LIMIT_OFFSET // 4]))

    def __deepcopy__(self, memo):
        """A copy has buffers of its own (a copied byte image of the structs would point at the
        original's arrays)."""
        return daqp_one_shot(*self._sizes())

    def __reduce__(self):
        return daqp_one_shot, self._sizes()


_M_INT = DAQPProblem.m.offset // 4
_MS_INT = DAQPProblem.ms.offset // 4


def daqp_one_shot(n, m, ms, iter_limit):
    """Fresh :class:`DAQPOneShot` buffers (see there)."""
    fns = daqp_functions()
    qp = np.zeros(_QP_WORDS, np.int64)
    settings = np.zeros((ctypes.sizeof(DAQPSettings) + 7) // 8, np.int64)
    res = np.zeros(_RES_WORDS, np.int64)
    b = DAQPOneShot(qp, qp.view(np.int32), settings, res, res.view(np.int32), np.zeros((n, n)), np.zeros(n),
                    np.zeros((max(m - ms, 1), n)), np.zeros(m), np.zeros(m), np.zeros(m, np.int32), np.zeros(n),
                    np.zeros(m))
    ctypes.CFUNCTYPE(None, ctypes.c_void_p)(fns.default_settings)(settings.ctypes.data)
    st = DAQPSettings.from_buffer(settings)
    st.eps_prox, st.iter_limit = 0.0, int(iter_limit)
    p = DAQPProblem.from_buffer(qp)
    p.n, p.m, p.ms = n, m, ms
    p.H, p.f, p.A = b.H.ctypes.data, b.f.ctypes.data, b.A.ctypes.data
    p.bupper, p.blower, p.sense = b.bupper.ctypes.data, b.blower.ctypes.data, b.sense.ctypes.data
    p.break_points, p.nh, p.problem_type = None, 0, 0
    r = DAQPResult.from_buffer(res)
    r.x, r.lam = b.x.ctypes.data, b.lam.ctypes.data
    return b


@njit(**NB)
def quadprog_nb(fns, b, m):
    """``daqp.solve`` on the first ``m`` bounds of ``b`` (H, f, A, bupper, blower as written by
    the caller; ``sense`` zeroed here): the exit flag; the solution in ``b.x``."""
    b.qp32[_M_INT] = m
    for r in range(m):
        b.sense[r] = 0
    _call_ppp(fns.quadprog, b.res.ctypes.data, b.qp.ctypes.data, b.settings.ctypes.data)
    return b.res32[_EXIT_INT]
