"""Linear MPC of the position loop: Sec. 3.1 (Eqs. 8-21) and Table 2.

Each world axis (x, y, z) has its own quadruple integrator, state ``[p, v, a, j]``
(m, m/s, m/s^2, m/s^3) and input snap (m/s^4), sampled every ``Ts`` (Eqs. 8-10).

* :mod:`.settings`: :class:`MPCSettings` (Table 2 defaults).
* :mod:`.model`: the prediction model, Eqs. (8)-(14).
* :mod:`.constraints`: the acceleration box (Eqs. 16-17) and snap box (Eqs. 18-20).
* :mod:`.backends`: the QP solvers of Eq. (21) (DAQP, OSQP).
* :mod:`.plan`: :class:`Plan`, one solution, evaluated exactly between samples.
* :mod:`.fallback`: what a failed axis solve does (relaxation, shifted previous plan).
* :mod:`.linear_mpc`: :class:`LinearMPC`, the condensed QPs built once.
* :mod:`.plan_only`: the plan-only floor, the vehicle following the MPC's own model.
* :mod:`.shaping`: :class:`ReferenceShaper`, a reference shaped to the vehicle's limits by a
  plan-only MPC of its own.
* :mod:`._kernel`: the compiled hot path (numba).
* :mod:`.compiled_solve`: :meth:`LinearMPC.solve` as one compiled function (the compiled plan).
* :mod:`.daqp_c`: DAQP's C library called from compiled code.
"""
from .backends import SOLVERS, DAQPSolver, OSQPFreshSolver, OSQPSolver, QPSolver
from .constraints import (ADAPTIVE_MAX_SHARE, accel_box, adaptive_accel_box, motor_inputs_for_thrust,
                          snap_bound)
from .linear_mpc import LinearMPC, NonFiniteInput
from .model import AXES, discretize, increment_matrices, prediction_matrices
from .plan import Plan
from .plan_only import PlanOnlyResult, simulate_plan_only
from .settings import MPCSettings
from .shaping import ReferenceShaper

__all__ = [
    "MPCSettings", "LinearMPC", "Plan", "PlanOnlyResult", "simulate_plan_only", "ReferenceShaper",
    "discretize", "prediction_matrices", "increment_matrices", "accel_box", "adaptive_accel_box",
    "snap_bound",
    "motor_inputs_for_thrust", "QPSolver", "OSQPSolver", "OSQPFreshSolver", "DAQPSolver", "SOLVERS",
    "AXES", "NonFiniteInput", "ADAPTIVE_MAX_SHARE",
]
