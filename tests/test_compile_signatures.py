"""Helpers called with constant indices compile once, not once per constant.

numba types a constant argument of a call inside a kernel as a literal (``Literal[int](2)``) and
compiles the callee once per literal value; a first run pays each compilation. The callers pass
int64 indices, so each helper below has signatures without literal types, whatever the index.
Each caller is compiled afresh here (``njit(f.py_func)``, not cached), so that typing it asks for
its helpers' signatures even when numba's cache holds the caller.
"""
import numpy as np
from numba import njit, types

from quadmpc._nbvec import set4
from quadmpc.control.allocation import Allocator, active_set_nb
from quadmpc.control.mpc.plan import plan_axis_nb, plan_core
from quadmpc.so3 import _rodrigues, exp_so3_tuple
from quadmpc.vehicle import PAPER


def literal_signatures(dispatcher):
    """The compiled signatures of ``dispatcher`` with a literal argument type (also inside a tuple)."""
    def literal(t):
        return isinstance(t, types.Literal) or any(literal(x) for x in getattr(t, "types", ()))
    return [sig for sig in dispatcher.signatures if any(literal(t) for t in sig)]


def test_exp_so3_compiles_its_rodrigues_entries_for_int64_indices():
    njit(exp_so3_tuple.py_func)(0.1, -0.2, 0.3)
    assert _rodrigues.signatures and literal_signatures(_rodrigues) == []


def test_plan_core_compiles_its_axis_helper_for_an_int64_axis():
    njit(plan_core.py_func)(0.01, 0.0, 0.05, np.zeros((5, 3, 4)), np.zeros((4, 3)))
    assert plan_axis_nb.signatures and literal_signatures(plan_axis_nb) == []


def test_box_allocation_sets_its_bound_flags_as_int64():
    al = Allocator(PAPER).arrays
    x, state, done = njit(active_set_nb.py_func)((1.0, 0.0, 0.0, 0.5), al.A, al.A_inv, al.faces, (0.0,) * 4,
                                                  (1.0,) * 4, al.norm_A, al.mult_rtol, al.max_iter)
    assert done and all(s in (-1, 0, 1) for s in state)
    int_tuples = [sig for sig in set4.signatures if isinstance(sig[0], types.BaseTuple)
                  and not isinstance(sig[0].types[0], types.Float)]
    assert int_tuples and literal_signatures(set4) == []
