"""The registered controllers' names, one-line summaries and origins, without their code.

:mod:`quadmpc.control.registry` builds its table from this one, and the CLI reads it to
list the choices in ``--help``; it imports nothing, so ``quadmpc --help`` stays light
(no numpy, no numba).
"""
from __future__ import annotations

__all__ = ["CONTROLLERS", "CONTROLLER_NAMES", "SUMMARIES", "ORIGINS"]

CONTROLLERS = (
    ("proposed", "paper",
     "the paper's controller as printed: Table 2 weights; Eq. (27) with a gain K_R on log(R_e)"),
    ("proposed-tuned", "paper",
     "the same with tuned MPC weights and allocation within the motor speeds reachable by the next step"),
    ("paper-literal", "paper", "the same with Eq. (27) exactly as printed (K_R = 1)"),
    ("mpc-pid", "baseline", "the paper's baseline: the same MPC with a cascaded PID attitude controller"),
    ("pid-ff", "baseline",
     "the paper's baseline: flatness-based cascaded PID with velocity and acceleration feed-forward"),
    ("proposed-dob", "ours", "proposed plus a disturbance observer (force and torque estimates)"),
    ("robust", "ours",
     "for your own airframe: offset-free MPC (disturbance-augmented Kalman filters), reference "
     "feed-forward, the reference shaped to the vehicle's limits, settings from the vehicle"),
    ("indi", "peer",
     "a peer: flatness with jerk and snap feed-forward and incremental nonlinear dynamic inversion "
     "of the filtered accelerometer and gyro (Tal and Karaman 2021)"),
    ("nmpc", "peer",
     "the field's NMPC (Sun et al. 2022): full model with rotor speeds, rotor commands, N = 20 over 1 s, "
     "Gauss-Newton SQP-RTI with HPIPM (the nmpc extra)"),
    ("nmpc-offset", "peer",
     "nmpc planning with robust's disturbance estimate (force, thrust scale, torque) in its model "
     "(the nmpc extra)"),
)
"""(name, origin, summary) of every controller, in the order the CLI lists them; origin is
"paper" (Sec. 3), "baseline" (Sec. 4.2), "ours" (beyond the paper) or "peer" (the state of
the art the paper does not measure against)."""

CONTROLLER_NAMES = tuple(name for name, _, _ in CONTROLLERS)
SUMMARIES = {name: summary for name, _, summary in CONTROLLERS}
ORIGINS = {name: origin for name, origin, _ in CONTROLLERS}
