"""The compiled kernels of the laws (beside each law's Python form) against that Python form.

Each kernel is compared with its Python reference (Plan.evaluate, flat_to_attitude,
AttitudeLaw.torque, Allocator.solve, MotorLead.command) on many random inputs and on
the singular places each reference treats specially: the upright clamp, inverted flight
with y_prev, thrust near zero and exactly zero, z_b along x_c, cos(theta) near zero,
theta_e near 0 and pi, w_e -> 0, saturated and degenerate allocations. The compiled step
of MPCController (``mpc_step``) is then run against the Python chain of MPCController.update
on a real LinearMPC plan near the Eq. (45) reference, state (motor lead, y_prev) carried
along. Finally: the hot path allocates nothing on the numba heap.

Agreement is judged against round-off bounds (tests/roundoff.py has the error model): RTOL
of each quantity's natural scale (named below) where every factor of the chain is O(1),
plus, near a singular branch, the round-off the branch amplifies, derived beside each test
from the inputs' conditioning. Either chain may meet any BLAS kernel (numpy's products) and
any CPU target (numba's); the long-double oracles check that the bounds hold for each
evaluation on its own, whatever its summation order.
"""
import math

import numpy as np
import pytest
from numba import njit
from numba.core.runtime import _nrt_python as nrt
from roundoff import (HAS_EXTENDED, U, allocation_tie, fsum_matvec, gamma, matvec_error,
                      sqrt_error)

from quadmpc.control.allocation import AllocationError, Allocator, allocate_nb, mat4_vec
from quadmpc.control.attitude import PAPER_LITERAL_GAINS, AttitudeGains, AttitudeLaw, attitude_torque_nb
from quadmpc.control.controllers import MotorLead, MPCController, lead_core, mpc_step
from quadmpc.control.guard import GuardSettings
from quadmpc.control.flatness import flat_params, flat_to_attitude, flat_to_attitude_nb
from quadmpc.control.mpc import MPCSettings, Plan
from quadmpc.control.mpc.plan import plan_eval
from quadmpc.interfaces import (KERNEL_NONFINITE, KERNEL_OK, SATURATED, THRUST, Measurement, command_buffers,
                                measurement_buffers, reference_row)
from quadmpc.references import AggressiveReference
from quadmpc.so3 import exp_so3, rotation_angle
from quadmpc.vehicle import EGO_PLANNER, G, PAPER, Vehicle, x_layout

RTOL = 1e-9
"""Agreement with the Python reference, relative to the scale of each quantity, where no
factor of the chain is large: the chains then agree to about 1e2 U = 1e-14 (measured worst
4.6e-6 of this tolerance, on every OpenBLAS kernel), so RTOL has five orders of margin and
still catches a change of 1e-8 in a constant (g, eps_cos) of the compiled chain."""
RATE_FLOOR = 1.0
"""Floor of the scale of rates and their derivatives (rad/s, rad/s^2, N/s, N/s^2, m/s^k):
differences of values much below it are round-off of larger intermediate terms."""
N_RANDOM = 400
SEED = 5

M = PAPER.mass
FP = flat_params(M)


def rel_err(fast, ref, floor):
    """max |fast - ref| over max(max |ref|, floor)."""
    fast, ref = np.asarray(fast, float), np.asarray(ref, float)
    return float(np.max(np.abs(fast - ref)) / max(float(np.max(np.abs(ref))), floor))


def unit(v):
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------------------------------
# 1. Plan evaluation
# ---------------------------------------------------------------------------------------
def random_plan(rng):
    N = int(rng.integers(2, 60))
    return Plan(t0=float(rng.uniform(-5, 20)), Ts=float(rng.choice([0.05, 0.02, rng.uniform(0.01, 0.2)])),
                x0=rng.normal(size=(3, 4)) * [3.0, 2.0, 5.0, 20.0], snaps=rng.normal(size=(N, 3)) * 50.0,
                status="solved", n_failed_axes=0, axis_status=("solved",) * 3, iterations=(0, 0, 0),
                solve_time=0.0, accel_lo=np.zeros(3), accel_hi=np.zeros(3), snap_bound=0.0)


def test_plan_eval_matches_plan_evaluate_inside_before_and_beyond_the_horizon():
    rng = np.random.default_rng(SEED)
    out = [np.empty(3) for _ in range(5)]
    worst = 0.0
    for _ in range(60):
        plan = random_plan(rng)
        pa = (plan.t0, plan.Ts, plan.states(), np.ascontiguousarray(plan.snaps))
        ks = np.arange(plan.N + 2)
        samples = plan.t0 + ks * plan.Ts            # samples, and round-off either side of them
        ts = np.concatenate([rng.uniform(plan.t0 - plan.Ts, plan.t0 + (plan.N + 2) * plan.Ts, 30),
                             samples, samples * (1 + 1e-15), samples - 1e-12])
        for t in ts:
            plan_eval(t, *pa, *out)
            for fast, ref in zip(out, plan.evaluate(t)):
                worst = max(worst, rel_err(fast, ref, RATE_FLOOR))
    assert worst <= RTOL, worst


# ---------------------------------------------------------------------------------------
# 2. Flatness
# ---------------------------------------------------------------------------------------
def flat_nb(a, j, s, yaw, yaw_rate, yaw_acc, y_prev):
    R, w, dw, eu = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3)
    yp = np.zeros(3) if y_prev is None else np.asarray(y_prev, float)
    T, Td, Tdd = flat_to_attitude_nb(np.asarray(a, float), np.asarray(j, float), np.asarray(s, float),
                                       yaw, yaw_rate, yaw_acc, FP.mass, yp, y_prev is not None,
                                       R, w, dw, eu, FP.g, FP.eps_axis, FP.eps_cos, FP.c_min)
    return T, Td, Tdd, R, w, dw, eu


def flat_errors(a, j, s, yaw, yaw_rate, yaw_acc, y_prev):
    """Worst ratio of |compiled - Python| to the tolerance, over every output of flatness."""
    ref = flat_to_attitude(a, j, s, yaw, yaw_rate, yaw_acc, M, y_prev=y_prev)
    got = flat_nb(a, j, s, yaw, yaw_rate, yaw_acc, y_prev)
    tol = flat_tolerance(a, j, s, yaw, yaw_rate, yaw_acc, y_prev, ref, n_evaluations=2)
    return flat_worst(got, ref, tol), ref


def flat_outputs(ref):
    return (ref.thrust, ref.thrust_rate, ref.thrust_acc, ref.R, ref.w, ref.dw, ref.euler)


def flat_worst(got, ref, tol):
    """max over outputs and components of |got - ref| / tol."""
    return max(float(np.max(np.abs(np.asarray(g, float) - np.asarray(r, float)) / t))
               for g, r, t in zip(got, flat_outputs(ref), tol))


# Round-off of the flatness chain (see tests/roundoff.py for the error model).
#
# Away from its singular branches every factor of the chain is O(1) and two evaluations
# agree to RTOL of each output's scale (M c_min for the thrust, RATE_FLOOR for rates).
# Three places amplify round-off; each bound is derived here and added to the tolerance:
#
# 1. Eqs. (38) and (42) divide by c = x_c . x_b = cos(theta), regularised as
#    reg_div(n, c) = n c / (c^2 + eps^2), eps = eps_cos. Its derivatives are
#    d/dc = n (eps^2 - c^2) / (c^2 + eps^2)^2, at most |n| / eps^2 = 1e8 |n| (at c = 0),
#    and d/dn = c / (c^2 + eps^2), at most 1 / (2 eps) = 5e3 (at c = eps).
#    Near z_b || x_c (pitch 90 degrees), c is a cancellation: each evaluation has it within
#    DELTA_C / 2 of exact: gamma_3 for the dot itself, 3.5 U per component of z_b (the dot
#    of |c|, sqrt and division), 2 U for x_b = y_b x z_b, 4 U for x_c from cos and sin of the
#    yaw (numpy's SIMD ufuncs are within 4 ulp). A rounding of y_b's direction moves c only
#    at second order: on Eq. (35)'s branch y_b is normal to x_c, and on the projection branch
#    x_c lies within eps_axis of z_b, about which y_b turns. That is about 20 U per
#    evaluation; DELTA_C = 64 U for two.
#    The numerators n1 (Eq. 38) and n2 (Eq. 42) are sums of products with y_b, x_b, z_b;
#    they carry those vectors' direction error E_Y: 16 U, and on the projection branch
#    (y_b = y_un / |y_un|, y_un = y_prev - (y_prev . z_b) z_b) 12 U / |y_un| more.
#    So, first order, with a_c = |eps^2 - c^2| / (c^2 + eps^2)^2 and a_n = |c| / (c^2 + eps^2):
#      err(w_z)  <= |n1| a_c DELTA_C + a_n E_Y |n1|_terms
#      err(dw_z) <= |n2| a_c DELTA_C + a_n (E_Y |n2|_terms + |dn2/dw_z| err(w_z) + |h| err(w_z))
#      err(dw_x), err(dw_y) <= |h| err(w_z)
#    with dn2/dw_z = -2 psi' (y_c . x_b) - 2 w_z (x_c . y_b) + w_y (x_c . z_b) (Eq. 42: through
#    dy_b = R (w x e_y) and R (w x (w x e_y))), and |h| err(w_z) the error w_z carries into
#    zeta (Eq. 39's -w_W x h, so into dw_x, dw_y and n2's dw_x term).
# 2. Eqs. (36) and (39) divide by T >= m c_min (thrust near zero). Every quantity they give
#    scales with 1/T itself, so relative agreement is kept, except where the sums cancel:
#    zeta = (m s - T'' z_b - 2 T' h - T w_W x h) / T and T'' = h . m j + z_b . m s round to
#    at most ROUND_SUM (sum of the terms' magnitudes), added to dw and T''.
# 3. The upright clamp and the thrust floor are exact operations (no amplification).
DELTA_C = 64 * U
"""Bound on the difference of two evaluations of c = x_c . x_b (derivation above)."""
E_Y = 16 * U
"""Direction error of y_b, x_b, z_b of one evaluation off the projection branch."""
ROUND_SUM = 32 * U
"""Relative rounding of a sum of a few rounded products, per unit of its terms' magnitudes."""


def flat_tolerance(a, j, s, yaw, yaw_rate, yaw_acc, y_prev, ref, n_evaluations=2, fp=None):
    """Per-output absolute tolerance of an evaluation of flat_to_attitude at these inputs:
    RTOL of each output's scale plus the amplified round-off of the singular branches, for
    the difference of ``n_evaluations`` = 2 evaluations (1: one against the exact value)."""
    fp = fp or FP
    share = n_evaluations / 2.0
    eps = fp.eps_cos
    a, j, s = (np.asarray(v, float) for v in (a, j, s))
    R, w, dw = ref.R, ref.w, ref.dw
    x_b, y_b, z_b = R[:, 0], R[:, 1], R[:, 2]
    T, T_dot, T_ddot = ref.thrust, ref.thrust_rate, ref.thrust_acc
    cy, sy = np.cos(yaw), np.sin(yaw)
    x_c, y_c = np.array([cy, sy, 0.0]), np.array([-sy, cy, 0.0])
    h = (M / T) * (j - (z_b @ j) * z_b)
    h_norm = float(np.linalg.norm(h))
    e_y = E_Y
    if y_prev is not None and np.linalg.norm(np.cross(z_b, x_c)) <= fp.eps_axis:
        y_un = float(np.linalg.norm(y_prev - (y_prev @ z_b) * z_b))
        e_y += 12 * U / y_un
    c = float(x_c @ x_b)
    den = c * c + eps * eps
    a_c, a_n = abs(eps * eps - c * c) / den ** 2, abs(c) / den
    n1_terms = abs(yaw_rate) + abs(w[0])
    n1 = yaw_rate * (y_c @ y_b) + w[0] * (x_c @ z_b)
    err_wz = abs(n1) * a_c * DELTA_C + a_n * e_y * n1_terms
    w_x_ey = np.array([-w[2], 0.0, w[0]])
    ddx_c = yaw_acc * y_c - yaw_rate ** 2 * x_c
    n2_parts = (ddx_c @ y_b, 2.0 * yaw_rate * (y_c @ (R @ w_x_ey)),
                x_c @ (R @ np.cross(w, w_x_ey)), dw[0] * (x_c @ z_b))
    n2 = sum(n2_parts)
    n2_terms = (np.linalg.norm(ddx_c) + 2 * abs(yaw_rate) * np.linalg.norm(w_x_ey)
                + np.linalg.norm(w) * np.linalg.norm(w_x_ey) + abs(dw[0]))
    dn2_dwz = abs(2 * yaw_rate * (y_c @ x_b)) + abs(2 * w[2] * (x_c @ y_b)) + abs(w[1] * (x_c @ z_b))
    err_dwz = abs(n2) * a_c * DELTA_C + a_n * (e_y * n2_terms + (dn2_dwz + h_norm) * err_wz)
    w_W = R @ w
    zeta_terms = (M * np.linalg.norm(s) + abs(T_ddot) + 2 * abs(T_dot) * h_norm
                  + T * np.linalg.norm(w_W) * h_norm) / T
    err_zeta = ROUND_SUM * zeta_terms
    err_Tdd = ROUND_SUM * (h_norm * M * np.linalg.norm(j) + M * np.linalg.norm(s))
    scale = lambda v, floor: RTOL * max(float(np.max(np.abs(v))), floor)  # noqa: E731
    return (np.full(1, scale(T, M * fp.c_min)),
            np.full(1, scale(T_dot, RATE_FLOOR)),
            np.full(1, scale(T_ddot, RATE_FLOOR) + share * err_Tdd),
            np.full((3, 3), scale(R, 1.0)),
            scale(w, RATE_FLOOR) + share * np.array([0.0, 0.0, err_wz]),
            scale(dw, RATE_FLOOR) + share * (np.array([h_norm * err_wz, h_norm * err_wz, err_dwz]) + err_zeta),
            np.full(3, scale(ref.euler, 1.0)))


def _flat_case(case, rng):
    """(a, j, s, yaw, yaw_rate, yaw_acc, y_prev) of one random input of ``case``."""
    j, s = rng.normal(size=3) * 20.0, rng.normal(size=3) * 200.0
    yaw, yaw_rate, yaw_acc = rng.uniform(-np.pi, np.pi), rng.normal() * 2.0, rng.normal() * 5.0
    x_c = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    y_rand = unit(rng.normal(size=3))
    if case == "upright":
        a = rng.normal(size=3) * [8.0, 8.0, 5.0]
        a[2] = max(a[2], -G + 0.5)
        return a, j, s, yaw, yaw_rate, yaw_acc, None
    if case == "upright clamp":           # c_z below c_min: floored (thrust near zero too)
        a = rng.normal(size=3) * rng.choice([1e-4, 1e-2, 3.0])
        a[2] = -G - abs(rng.normal()) * rng.choice([1e-5, 1e-3, 1.0, 10.0])
        return a, j, s, yaw, yaw_rate, yaw_acc, None
    if case == "inverted with y_prev":    # c_z < 0; y_prev random or from a nearby flight
        a = rng.normal(size=3) * 8.0
        a[2] = -G - abs(rng.normal()) * 10.0
        if rng.random() < 0.5:
            y_prev = y_rand
        else:
            y_prev = flat_to_attitude(a + rng.normal(size=3) * 0.1, j, s, yaw, yaw_rate, yaw_acc, M,
                                      y_prev=y_rand).R[:, 1]
        return a, j, s, yaw, yaw_rate, yaw_acc, y_prev
    if case == "thrust near zero with y_prev":
        a = np.array([0.0, 0.0, -G]) + unit(rng.normal(size=3)) * rng.choice([1e-2, 1e-3, 1e-4, 1e-6])
        return a, j, s, yaw, yaw_rate, yaw_acc, y_rand
    if case == "z_b along x_c with y_prev":  # |z_b x x_c| <= eps_axis: y_prev projected
        side = rng.choice([-1.0, 1.0])
        a = side * rng.uniform(2.0, 30.0) * x_c + np.array([0.0, 0.0, -G]) + rng.normal(size=3) * 1e-9
        return a, j, s, yaw, yaw_rate, yaw_acc, y_rand
    if case == "cos(theta) near zero":    # x_c . x_b ~ eps_cos: the regularised division
        ang = rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-5.5, -2.0)
        perp = unit(np.cross(x_c, rng.normal(size=3)))
        z = np.cos(ang) * x_c + np.sin(ang) * perp
        a = rng.uniform(2.0, 30.0) * z - np.array([0.0, 0.0, G])
        return a, j, s, yaw, yaw_rate, yaw_acc, y_rand
    raise ValueError(case)


FLAT_CASES = ("upright", "upright clamp", "inverted with y_prev", "thrust near zero with y_prev",
              "z_b along x_c with y_prev", "cos(theta) near zero")


@pytest.mark.parametrize("case", FLAT_CASES)
def test_flatness_kernel_matches_flat_to_attitude(case):
    rng = np.random.default_rng([SEED, FLAT_CASES.index(case)])
    worst = 0.0
    for _ in range(N_RANDOM):
        err, _ = flat_errors(*_flat_case(case, rng))
        worst = max(worst, err)
    assert worst <= 1.0, (case, worst)


def flat_to_attitude_ld(a, j, s, yaw, yaw_rate, yaw_acc, mass, y_prev, fp):
    """flat_to_attitude (Eqs. 35-42) evaluated in long double: an oracle free of any BLAS.

    It starts from c = a + g e3 rounded to double, as both float64 chains compute it (an
    elementwise add, the same in every implementation); everything after is extended."""
    L = np.longdouble
    dot = lambda u, v: np.sum(u * v)  # noqa: E731
    e3 = np.array([0.0, 0.0, 1.0], dtype=L)
    c = (np.asarray(a, float) + np.array([0.0, 0.0, fp.g])).astype(L)
    j, s = np.asarray(j, float).astype(L), np.asarray(s, float).astype(L)
    m, c_min = L(mass), L(fp.c_min)
    if y_prev is None and c[2] < c_min:
        c[2] = c_min
    c_norm = np.sqrt(dot(c, c))
    T = m * max(c_norm, c_min)
    yp = None if y_prev is None else np.asarray(y_prev, float).astype(L)
    if c_norm > 0:
        z_b = c / c_norm
    else:
        z_b = e3.copy() if yp is None else np.cross(np.cross(yp, e3), yp)
    cy, sy = np.cos(L(yaw)), np.sin(L(yaw))
    x_c, y_c = np.array([cy, sy, 0], dtype=L), np.array([-sy, cy, 0], dtype=L)
    n = np.cross(z_b, x_c)
    n_norm = np.sqrt(dot(n, n))
    if n_norm > fp.eps_axis:
        y_b = n / n_norm
        if yp is not None and dot(y_b, yp) < 0:
            y_b = -y_b
    else:
        ref = yp if yp is not None else y_c
        y_b = ref - dot(ref, z_b) * z_b
        y_b = y_b / np.sqrt(dot(y_b, y_b))
    x_b = np.cross(y_b, z_b)
    R = np.stack([x_b, y_b, z_b], axis=1)
    eps = L(fp.eps_cos)
    reg = lambda num, cc: num * cc / (cc * cc + eps * eps)  # noqa: E731
    xc_xb, xc_zb, yc_yb = dot(x_c, x_b), dot(x_c, z_b), dot(y_c, y_b)
    T_dot = m * dot(z_b, j)
    h = (m / T) * (j - dot(z_b, j) * z_b)
    w_x, w_y = -dot(h, y_b), dot(h, x_b)
    w_z = reg(L(yaw_rate) * yc_yb + w_x * xc_zb, xc_xb)
    w = np.array([w_x, w_y, w_z], dtype=L)
    w_W = R @ w
    T_ddot = dot(h, m * j) + dot(z_b, m * s)
    zeta = (m * s - T_ddot * z_b - 2 * T_dot * h - T * np.cross(w_W, h)) / T
    dw_x, dw_y = -dot(zeta, y_b), dot(zeta, x_b)
    w_x_ey = np.array([-w_z, 0, w_x], dtype=L)
    ddx_c = L(yaw_acc) * y_c - L(yaw_rate) ** 2 * x_c
    num = (dot(ddx_c, y_b) + 2 * L(yaw_rate) * dot(y_c, R @ w_x_ey)
           + dot(x_c, R @ np.cross(w, w_x_ey)) + dw_x * xc_zb)
    dw = np.array([dw_x, dw_y, reg(num, xc_xb)], dtype=L)
    euler = np.array([np.arcsin(min(L(1), max(L(-1), R[2, 1]))), np.arctan2(-R[2, 0], R[2, 2]),
                      np.arctan2(-R[0, 1], R[1, 1])], dtype=L)
    return T, T_dot, T_ddot, R, w, dw, euler


@pytest.mark.skipif(not HAS_EXTENDED, reason="long double is plain double on this platform")
@pytest.mark.parametrize("case", FLAT_CASES)
def test_flatness_round_off_bound_holds_against_extended_precision(case):
    """Each float64 evaluation, numpy's (whatever BLAS it meets) and the compiled one, is
    within one evaluation's share of the derived tolerance of the long-double oracle: the
    bound follows the inputs' conditioning, not one BLAS's summation order. At the
    singular branches the bound is not vacuous either: the errors reach a measurable part
    of it."""
    rng = np.random.default_rng([SEED, 40 + FLAT_CASES.index(case)])
    worst = 0.0
    for _ in range(N_RANDOM // 4):
        a, j, s, yaw, yr, ya, y_prev = _flat_case(case, rng)
        ref = flat_to_attitude(a, j, s, yaw, yr, ya, M, y_prev=y_prev)
        oracle = flat_to_attitude_ld(a, j, s, yaw, yr, ya, M, y_prev, FP)
        tol = flat_tolerance(a, j, s, yaw, yr, ya, y_prev, ref, n_evaluations=1)
        for got in (flat_outputs(ref), flat_nb(a, j, s, yaw, yr, ya, y_prev)):
            for g, o, t in zip(got, oracle, tol):
                diff = np.abs(np.asarray(g, float).astype(np.longdouble) - o).astype(float)
                worst = max(worst, float(np.max(diff / t)))
    assert worst <= 1.0, (case, worst)
    if case in ("z_b along x_c with y_prev", "cos(theta) near zero"):
        assert worst >= 1e-3, (case, worst)   # measured: 2-3 % of the bound


def test_flatness_kernel_covers_the_special_branches():
    """The cases above really reach the clamp, the flip to the continuous branch and
    the projection of y_prev (checked on the Python reference's own outputs)."""
    rng = np.random.default_rng(SEED)
    a, j, s, yaw, yr, ya, _ = _flat_case("upright clamp", rng)
    ref = flat_to_attitude(a, j, s, yaw, yr, ya, M)
    assert ref.R[2, 2] > 0.0 and abs(ref.thrust * ref.R[2, 2] - M * FP.c_min) < 1e-12
    flips = 0
    for _ in range(50):
        a, j, s, yaw, yr, ya, y_prev = _flat_case("inverted with y_prev", rng)
        ref = flat_to_attitude(a, j, s, yaw, yr, ya, M, y_prev=y_prev)
        z = ref.R[:, 2]
        n = np.cross(z, [np.cos(yaw), np.sin(yaw), 0.0])
        flips += ref.R[:, 1] @ n < 0.0
    assert 5 < flips < 45
    a, j, s, yaw, yr, ya, y_prev = _flat_case("z_b along x_c with y_prev", rng)
    ref = flat_to_attitude(a, j, s, yaw, yr, ya, M, y_prev=y_prev)
    np.testing.assert_allclose(ref.R[:, 1], unit(y_prev - (y_prev @ ref.R[:, 2]) * ref.R[:, 2]), atol=1e-12)


def test_flatness_kernel_at_exactly_zero_thrust():
    """c = a + g e3 = 0: z_b from y_prev (Python's unnormalised double cross, see the
    _fast module docstring) or e3 with the clamp; both implementations agree."""
    rng = np.random.default_rng(SEED)
    a = np.array([0.0, 0.0, -G])
    for y_prev in (None, unit(rng.normal(size=3)), unit(rng.normal(size=3)), np.array([0.6, 0.0, 0.8])):
        err, _ = flat_errors(a, rng.normal(size=3), rng.normal(size=3), 0.3, 0.2, -0.1, y_prev)
        assert err <= 1.0, (y_prev, err)


def test_flatness_kernel_along_a_continuous_inverted_sequence():
    """y_prev fed back as MPCController does, through a loop-like turn of the thrust."""
    rng = np.random.default_rng(SEED)
    y_py = None
    y_nb = np.zeros(3)
    have = False
    worst = 0.0
    for th in np.linspace(0.0, 2 * np.pi, 400):
        a = 15.0 * np.array([np.sin(th), 0.0, np.cos(th)]) - [0.0, 0.0, G] + rng.normal(size=3) * 1e-3
        j, s = rng.normal(size=3), rng.normal(size=3) * 10
        ref = flat_to_attitude(a, j, s, 0.0, 0.0, 0.0, M, y_prev=y_py)
        got = flat_nb(a, j, s, 0.0, 0.0, 0.0, y_nb if have else None)
        tol = flat_tolerance(a, j, s, 0.0, 0.0, 0.0, y_py, ref)
        worst = max(worst, flat_worst(got, ref, tol))
        y_py, y_nb, have = ref.R[:, 1], got[3][:, 1].copy(), True
    assert worst <= 1.0, worst


# ---------------------------------------------------------------------------------------
# 3. Attitude law
# ---------------------------------------------------------------------------------------
def law_scale(law, R, w, R_d, w_d, dw_d):
    """Sum of the magnitudes of the terms of Eq. (27) (N m): the round-off scale of the torque."""
    g = law.gains
    th = rotation_angle(R.T @ R_d)
    w_e = w_d - w
    robust = (th * np.linalg.norm(w_d) + g.K2 * th * th) / (w_e @ w_e + g.w_reg ** 2)
    J = np.linalg.norm(law.J, 2)
    terms = (np.linalg.norm(dw_d) + g.h_max + (g.K1 + abs(robust)) * np.linalg.norm(w_e)
             + g.K_R * max(th, 1e-3))
    return J * terms + np.linalg.norm(np.cross(w, law.J @ w))


# Round-off of Eq. (27) (see tests/roundoff.py). The torque is J (sum of the terms) + w x J w;
# all but one of its factors are O(1), so two evaluations agree to RTOL of law_scale. The
# exception is theta_e = arccos(ct), ct = (tr(R^T R^d) - 1) / 2 (Eq. 25), whose slope
# 1 / sqrt(1 - ct^2) is unbounded at theta_e = 0 and pi:
#   ct: three dot products of unit columns (gamma_3 each, their |terms| summing to <= 1),
#       their sum, -1 and the halving: about 12 U per evaluation; DELTA_CT = 32 U for two;
#   theta_e: err <= min(DELTA_CT / sqrt(1 - ct^2), 1.1 sqrt(2 DELTA_CT)) (arccos's slope,
#       and its square-root behaviour at the ends).
# theta_e enters the torque through the log map (Eq. 28) and the robust term:
#   log map, near pi (symmetric-part branch): theta_e n, so err(theta_e) (n itself is well
#       conditioned there: (R_e + R_e^T)/2 - cos I over 1 - cos ~ 2);
#   log map, between (theta_e / sin(theta_e)) sw: |d/dtheta| = |sin - theta cos| / sin (with
#       |sw| = sin theta_e), up to pi / sin(1e-3) = 3e3 just inside the switch, and the
#       antisymmetric part sw rounds to gamma_3 per entry, times theta / sin;
#   log map, series branch: (1 + theta^2 / 6) sw, slope theta^2 / 3: negligible;
#   robust term (theta |w^d| + K2 theta^2) w_e / (|w_e|^2 + w_reg^2): slope at most
#       (|w^d| + 2 K2 theta) / (2 w_reg).
# The tolerance is RTOL law_scale + |J| (K_R err(log) + slope_robust err(theta_e)).
DELTA_CT = 32 * U
"""Bound on the difference of two evaluations of (tr(R_e) - 1) / 2 (derivation above)."""


def law_singular_tolerance(law, R, w, R_d, w_d, dw_d, n_evaluations=2):
    """The part of the torque's tolerance (N m) that arccos's slope adds near theta_e = 0 and pi."""
    g = law.gains
    share = n_evaluations / 2.0
    R_e = R.T @ R_d
    ct = min(1.0, max(-1.0, 0.5 * (np.trace(R_e) - 1.0)))
    th = float(np.arccos(ct))
    d_th = min(DELTA_CT / max(math.sqrt(1.0 - ct * ct), 1e-300), 1.1 * math.sqrt(2.0 * DELTA_CT))
    if th < 1e-4:
        d_log = th * th / 3.0 * d_th
    elif np.pi - th > 1e-3:
        sn = math.sin(th)
        d_log = abs(sn - th * math.cos(th)) / sn * d_th + th / sn * 2 * 3 * U
    else:
        d_log = d_th
    slope_robust = (np.linalg.norm(w_d) + 2.0 * g.K2 * th) / (2.0 * g.w_reg)
    J = np.linalg.norm(law.J, 2)
    return share * J * (g.K_R * d_log + slope_robust * d_th)


def law_tolerance(law, R, w, R_d, w_d, dw_d, n_evaluations=2):
    """Absolute tolerance (N m) on the torque of Eq. (27) at these inputs, for the difference of
    ``n_evaluations`` = 2 evaluations (1: one against the exact value)."""
    return (RTOL * law_scale(law, R, w, R_d, w_d, dw_d)
            + law_singular_tolerance(law, R, w, R_d, w_d, dw_d, n_evaluations))


def law_err(law, R, w, R_d, w_d, dw_d):
    """|compiled - Python| of the torque over its tolerance."""
    ref = law.torque(R, w, R_d, w_d, dw_d)
    out = np.empty(3)
    attitude_torque_nb(R, w, R_d, w_d, dw_d, law.params, out)
    return float(np.max(np.abs(out - ref))) / law_tolerance(law, R, w, R_d, w_d, dw_d)


def torque_ld(law, R, w, R_d, w_d, dw_d):
    """Eq. (27) with Eqs. (24)-(28) (AttitudeLaw.torque, so3.rotation_angle and log_so3)
    evaluated in long double: an oracle free of any BLAS."""
    L = np.longdouble
    g = law.gains
    R, R_d, J = (np.asarray(x, float).astype(L) for x in (R, R_d, law.J))
    w, w_d, dw_d = (np.asarray(x, float).astype(L) for x in (w, w_d, dw_d))
    R_e = R.T @ R_d
    c = min(L(1), max(L(-1), (R_e[0, 0] + R_e[1, 1] + R_e[2, 2] - 1) / 2))
    th = np.arccos(c)
    sw = np.array([R_e[2, 1] - R_e[1, 2], R_e[0, 2] - R_e[2, 0], R_e[1, 0] - R_e[0, 1]], dtype=L) / 2
    if th < 1e-4:
        log = (1 + th * th / 6) * sw
    elif np.pi - th > 1e-3:
        log = th / np.sin(th) * sw
    else:
        B = ((R_e + R_e.T) / 2 - c * np.eye(3, dtype=L)) / (1 - c)
        k = int(np.argmax(np.diag(B).astype(float)))
        n = B[:, k] / np.sqrt(max(B[k, k], L(1e-300)))
        n = n / np.sqrt(np.sum(n * n))
        log = th * (-n if np.sum(n * sw) < 0 else n)
    w_e = w_d - w
    robust = (th * np.sqrt(np.sum(w_d * w_d)) + L(g.K2) * th * th) / (np.sum(w_e * w_e) + L(g.w_reg) ** 2)
    dw_cmd = (dw_d + L(g.h_max) * np.tanh(w_e / L(g.sign_boundary)) + L(g.K1) * w_e + robust * w_e
              + L(g.K_R) * log)
    return J @ dw_cmd + np.cross(w, J @ w)


def _law_case(case, rng):
    R = exp_so3(rng.normal(size=3) * 2.0)
    w, w_d, dw_d = rng.normal(size=3) * 3.0, rng.normal(size=3) * 3.0, rng.normal(size=3) * 20.0
    axis = unit(rng.normal(size=3))
    if case == "random":
        return R, w, exp_so3(rng.normal(size=3) * 2.0), w_d, dw_d
    if case == "theta_e near pi":          # the symmetric-part branch of the log map
        return R, w, R @ exp_so3(axis * (np.pi - 10 ** rng.uniform(-6, -2.5))), w_d, dw_d
    if case == "theta_e near 0":           # the series branch
        return R, w, R @ exp_so3(axis * 10 ** rng.uniform(-8, -3.5)), w_d, dw_d
    if case == "w_e to 0":                 # the regularised 1/|w_e|^2 term
        w = w_d + rng.normal(size=3) * 10 ** rng.uniform(-14, -3)
        return R, w, exp_so3(rng.normal(size=3) * 2.0), w_d, dw_d
    if case == "w_e = 0, theta_e = 0":
        return R, w_d.copy(), R.copy(), w_d, dw_d
    raise ValueError(case)


LAW_CASES = ("random", "theta_e near pi", "theta_e near 0", "w_e to 0", "w_e = 0, theta_e = 0")


@pytest.mark.parametrize("case", LAW_CASES)
def test_attitude_kernel_matches_attitude_law(case):
    rng = np.random.default_rng([SEED, 10 + LAW_CASES.index(case)])
    laws = [AttitudeLaw(PAPER.inertia), AttitudeLaw(PAPER.inertia, PAPER_LITERAL_GAINS)]
    worst = 0.0
    for i in range(N_RANDOM):
        if i % 4 == 3:  # random gains and a full inertia tensor
            gains = AttitudeGains(*rng.uniform([0, 0, 0, 0, 0.01, 0.05], [30, 30, 200, 5, 1, 2]))
            Q = exp_so3(rng.normal(size=3))
            law = AttitudeLaw(Q @ np.diag(rng.uniform(1e-3, 1e-2, 3)) @ Q.T, gains)
        else:
            law = laws[i % 2]
        worst = max(worst, law_err(law, *_law_case(case, rng)))
    assert worst <= 1.0, (case, worst)


@pytest.mark.skipif(not HAS_EXTENDED, reason="long double is plain double on this platform")
@pytest.mark.parametrize("case", LAW_CASES)
def test_attitude_round_off_bound_holds_against_extended_precision(case):
    """numpy's and the compiled evaluation of Eq. (27) are each within one evaluation's share
    of the derived tolerance of the long-double oracle, also where arccos amplifies
    round-off (theta_e near 0 and pi)."""
    rng = np.random.default_rng([SEED, 50 + LAW_CASES.index(case)])
    law = AttitudeLaw(PAPER.inertia)
    worst = 0.0
    for _ in range(N_RANDOM // 4):
        args = _law_case(case, rng)
        oracle = torque_ld(law, *args)
        tol = law_tolerance(law, *args, n_evaluations=1)
        out = np.empty(3)
        attitude_torque_nb(*args, law.params, out)
        for got in (law.torque(*args), out):
            diff = np.abs(np.asarray(got, float).astype(np.longdouble) - oracle).astype(float)
            worst = max(worst, float(np.max(diff)) / tol)
    assert worst <= 1.0, (case, worst)


def test_attitude_kernel_at_exactly_pi_about_axes():
    """R_e a half turn about a coordinate axis or a diagonal: the argmax ties of the log map."""
    law = AttitudeLaw(PAPER.inertia)
    rng = np.random.default_rng(SEED)
    for axis in (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2]):
        R_d = 2.0 * np.outer(axis, axis) - np.eye(3)   # exact half turn
        assert law_err(law, np.eye(3), rng.normal(size=3), R_d, rng.normal(size=3),
                       rng.normal(size=3)) <= 1.0
    axis = unit(np.array([1.0, 1.0, 0.0]))
    R_d = exp_so3(axis * (np.pi - 1e-5))
    assert law_err(law, np.eye(3), rng.normal(size=3), R_d, rng.normal(size=3), rng.normal(size=3)) <= 1.0


# ---------------------------------------------------------------------------------------
# 4. Allocation
# ---------------------------------------------------------------------------------------
ALLOCATORS = {
    "paper": lambda: Allocator(PAPER),
    "ego-planner, Q": lambda: Allocator(EGO_PLANNER, (1.0, 2.0, 0.5, 20.0)),
    "x layout, omega_min 0": lambda: Allocator(Vehicle(rotor_positions=x_layout(0.26)[0], omega_min=0.0)),
}


def _demands(alloc, rng, n):
    """Random demands [tau (3), T], most of them saturating, some degenerate."""
    D = alloc.mixer
    lo, hi = alloc.omega_sq_bounds
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 0:      # within the box
            u = rng.uniform(lo, hi, 4)
        elif kind == 1:    # outside the box (a few motors beyond the limits)
            u = rng.uniform(lo - 0.5 * hi, 1.5 * hi, 4)
        elif kind == 2:    # large torques
            b = np.concatenate([rng.normal(size=3) * [1.0, 1.0, 0.1], [rng.uniform(-5, 80)]])
            out.append(b)
            continue
        elif kind == 3:    # exactly on bounds (ties, degenerate faces)
            u = rng.choice([lo, hi, 0.5 * (lo + hi)], 4)
        else:              # thrust at the limits with some torque
            u = np.full(4, rng.choice([lo, hi])) + rng.normal(size=4) * 1e-3 * hi
        out.append(D @ u)
    return np.array(out)


# Round-off of Eq. (43)'s allocation (tests/roundoff.py). Two evaluations of u = D^-1 b differ
# by at most 2 gamma_4 |D^-1| |b| per motor, so where the demand lies that close to a motor
# limit the strict inside-test may go either way: either saturated flag is accepted there
# (roundoff.allocation_tie) and the speeds are checked all the same. The speeds are the
# minimiser of a strictly convex QP, a Lipschitz function of its data, so both evaluations
# end within the last face solve's round-off: x_F = M_F [c, x_B] sums 8 products (gamma_8
# |M_F| |[c, x_B]| per evaluation, |x_B| <= 1 on the scaled box), times scale = omega_max^2.
# omega = sqrt(u) then adds sqrt's slope, unbounded at u = 0 (omega_min = 0), where the bound
# is sqrt(du) (roundoff.sqrt_error). Elsewhere this is far below RTOL omega_max.
def allocation_speed_tolerance(alloc, arrays, b, omega_ref):
    """Absolute tolerance (RPM) on each allocated speed for two evaluations of Eq. (43)."""
    v = np.concatenate([np.abs(arrays.w_sqrt * b), np.ones(4)])
    face = max(float(np.max(np.abs(arrays.faces[mask]) @ v)) for mask in range(1, 16))
    du = np.maximum(arrays.scale * 2.0 * gamma(8) * face, 2.0 * matvec_error(alloc.mixer_inv, b))
    return RTOL * arrays.u_hi ** 0.5 + sqrt_error(np.asarray(omega_ref) ** 2, du)


@pytest.mark.parametrize("name", list(ALLOCATORS))
def test_allocation_kernel_matches_allocator(name):
    alloc = ALLOCATORS[name]()
    arrays = alloc.arrays
    rng = np.random.default_rng([SEED, 20 + list(ALLOCATORS).index(name)])
    omega = np.empty(4)
    worst, n_sat, n_not_clip = 0.0, 0, 0
    lo, hi = alloc.omega_sq_bounds
    w_max = math.sqrt(hi)
    for b in _demands(alloc, rng, 5 * N_RANDOM):
        ref = alloc.solve(b[:3], b[3])
        sat = allocate_nb(b[:3], b[3], arrays, omega)
        if sat != ref.saturated:
            assert allocation_tie(alloc.mixer_inv, b, lo, hi), b
        tol = allocation_speed_tolerance(alloc, arrays, b, ref.omega)
        worst = max(worst, float(np.max(np.abs(omega - ref.omega) / tol)))
        n_sat += sat
        clipped = np.sqrt(np.clip(alloc.mixer_inv @ b, *alloc.omega_sq_bounds))
        n_not_clip += sat and np.max(np.abs(clipped - ref.omega)) > 1e-6 * w_max
    assert worst <= 1.0, worst
    assert n_sat > N_RANDOM and n_not_clip > N_RANDOM // 2   # the active set really worked


def test_allocation_tie_bound_holds_against_correctly_rounded_sums():
    """The tie bound of the saturated flag holds for any summation order: numpy's D^-1 b (its
    BLAS) and the compiled one are each within half of it of D^-1 b summed by math.fsum,
    on demands placed exactly on the motor limits. And it is not vacuous: a demand moved
    by a thousand times the bound off the limit is no tie."""
    alloc = Allocator(PAPER)
    arrays = alloc.arrays
    lo, hi = alloc.omega_sq_bounds
    rng = np.random.default_rng(SEED)
    D_inv = alloc.mixer_inv
    for _ in range(N_RANDOM):
        b = alloc.mixer @ rng.choice([lo, hi, 0.5 * (lo + hi)], 4)
        exact = fsum_matvec(D_inv, b)
        half = matvec_error(D_inv, b)
        assert np.all(np.abs(D_inv @ b - exact) <= half)
        compiled = mat4_vec(arrays.D_inv, (b[0], b[1], b[2], b[3]))
        assert np.all(np.abs(np.array(compiled) - exact) <= half)
        assert allocation_tie(D_inv, b, lo, hi)
    for i in range(4):   # one motor near its limit, the others mid-range
        u = np.full(4, 0.5 * (lo + hi))
        u[i] = lo
        half = matvec_error(D_inv, alloc.mixer @ u)[i]
        u[i] = lo + 0.5 * half
        assert allocation_tie(D_inv, alloc.mixer @ u, lo, hi)
        u[i] = lo + 1000.0 * half
        assert not allocation_tie(D_inv, alloc.mixer @ u, lo, hi)


def test_allocation_kernel_raises_as_the_allocator_does():
    alloc = Allocator(PAPER)
    arrays = alloc.arrays._replace(max_iter=0)
    omega = np.empty(4)
    assert not allocate_nb(np.zeros(3), PAPER.mass * G, arrays, omega)   # no iteration needed
    with pytest.raises(AllocationError):
        allocate_nb(np.array([5.0, 0.0, 0.0]), 10.0, arrays, omega)
    with pytest.raises(ValueError, match="finite"):
        allocate_nb(np.array([np.nan, 0.0, 0.0]), 10.0, alloc.arrays, omega)


# ---------------------------------------------------------------------------------------
# 5. Motor lead
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("enabled", [True, False])
def test_motor_lead_kernel_matches_motor_lead(enabled):
    rng = np.random.default_rng(SEED)
    lead = MotorLead(PAPER, 5e-3, enabled=enabled)
    lead.reset(rng.uniform(PAPER.omega_min, PAPER.omega_max, 4))
    rpm, rate = lead.rpm.copy(), lead.rate.copy()
    lp = lead.params
    worst = 0.0
    for _ in range(N_RANDOM):
        des = rng.uniform(0.0, 1.2 * PAPER.omega_max, 4)
        ref = lead.command(des)
        cmd = np.array(lead_core(des, rpm, rate, lp))
        worst = max(worst, rel_err(cmd, ref, PAPER.omega_max), rel_err(rpm, lead.rpm, PAPER.omega_max),
                    rel_err(rate, lead.rate, PAPER.omega_max / lead.dt))
    assert worst <= RTOL, worst


# ---------------------------------------------------------------------------------------
# 6. The fused step against MPCController.update on a real plan
# ---------------------------------------------------------------------------------------
def _copy_state(state):
    """A deep copy of a (nested) named tuple of arrays."""
    if isinstance(state, tuple) and hasattr(state, "_fields"):
        return type(state)(*(_copy_state(v) for v in state))
    return np.array(state, copy=True)


class FusedRunner:
    """Calls the controller's compiled step with a state of its own (a copy), as a compiled
    loop would; the Python controller keeps its own, so the two chains run side by side."""

    PLAN_FIELDS = ("plan_t", "plan_states", "plan_snaps", "info")

    def __init__(self, ctrl):
        step = ctrl.compiled_step()
        self.ctrl, self.kernel, self.k = ctrl, step.kernel, step.consts
        self.state = _copy_state(step.state)
        self.mb, self.buf = measurement_buffers(), command_buffers()

    @property
    def rpm_pred(self):
        return self.state.rpm_pred

    @property
    def rpm_rate(self):
        return self.state.rpm_rate

    @property
    def y_prev(self):
        return self.state.y_prev

    @property
    def out(self):
        b = self.buf
        return dict(rpm=b.rpm, torque=b.torque_B, R_des=b.R_WB_des, w_des=b.w_B_des, dw_des=b.dw_B_des,
                    p_des=b.p_W_des, v_des=b.v_W_des, a_des=b.a_W_des)

    def step(self, t, meas, reference, plan=None):
        """One call; the controller's latest plan is copied in first (a compiled loop's ``plan``
        hook writes it into the shared state)."""
        for f in self.PLAN_FIELDS:
            getattr(self.state, f)[...] = getattr(self.ctrl.state, f)
        mb = self.mb
        mb.p_W[:], mb.v_W[:], mb.a_W[:], mb.R_WB[:, :], mb.w_B[:] = meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B
        code = self.kernel(float(t), mb, reference_row(reference, t, self.k.lead_time), self.k, self.state,
                           self.buf)
        if code != KERNEL_OK:
            raise FloatingPointError(f"kernel code {code}")
        return self.buf.scalars[THRUST], bool(self.buf.scalars[SATURATED])


OPEN_GUARD = GuardSettings(gate=(math.inf,) * 5, motor_gain=0.0)
"""A measurement guard that takes every finite value: these tests feed the chain independent
random measurements (far apart in the state), which a guard would rightly reject; what they
compare is the control law after it (the guard is tested in test_faults.py)."""

STEP_CONTROLLERS = {   # compiled=False: update() runs the Python chain the fused kernel must equal
    "proposed": lambda: MPCController(PAPER, MPCSettings(), compiled=False, guard=OPEN_GUARD),
    "paper-literal, no motor lead": lambda: MPCController(
        PAPER, MPCSettings(), attitude_law=AttitudeLaw(PAPER.inertia, PAPER_LITERAL_GAINS), motor_lead=False,
        compiled=False, guard=OPEN_GUARD),
    "inverted branch, lead": lambda: MPCController(PAPER, MPCSettings(inverted=True), lead=True, compiled=False,
                                                   guard=OPEN_GUARD),
    "reachable allocation": lambda: MPCController(PAPER, MPCSettings(), reachable_allocation=True,
                                                  compiled=False, guard=OPEN_GUARD),
}


def _measurement(rng, t, ref, far):
    s = ref.sample(t)
    R_d = flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, M).R
    tilt = rng.normal(size=3) * (1.0 if far else 0.05)
    return Measurement(t=t, p_W=s.p + rng.normal(size=3) * 0.05, v_W=s.v + rng.normal(size=3) * 0.05,
                       a_W=s.a + rng.normal(size=3) * 0.1, R_WB=R_d @ exp_so3(tilt),
                       w_B=rng.normal(size=3) * (3.0 if far else 0.1))


@pytest.mark.parametrize("name", list(STEP_CONTROLLERS))
def test_fused_step_matches_mpc_controller_on_a_real_plan(name):
    """The fused step against MPCController.update (the Python chain) on a real plan near
    Eq. (45). No singular branch of flatness is reached there, so every output agrees to
    RTOL of its scale (the motor lead's gain 1 / (1 - e^{-k_m dt}) = 20.5 multiplies the
    allocation's round-off, about 1e-14 relative, still far below); the torque adds arccos's
    amplification where a far measurement puts theta_e near pi, and the saturated flag may
    differ only where the demand is a tie with a motor limit."""
    ctrl = STEP_CONTROLLERS[name]()
    ctrl.reset()
    ref = AggressiveReference()
    rng = np.random.default_rng([SEED, 30 + list(STEP_CONTROLLERS).index(name)])
    fused = FusedRunner(ctrl)
    Ts, dt = ctrl.mpc.settings.Ts, ctrl.dt
    worst = dict(rpm=0.0, thrust=0.0, torque=0.0, R_des=0.0, w_des=0.0, dw_des=0.0, p_des=0.0,
                 v_des=0.0, a_des=0.0, state=0.0)
    n_sat = 0
    t_plan = 1.3
    for cycle in range(3):                   # three MPC solves, ten attitude steps each
        planned = _measurement(rng, t_plan, ref, far=False)
        ctrl.plan(t_plan, planned, ref)
        assert ctrl.plan_.status == "solved"
        times = t_plan + dt * np.arange(10)
        if cycle == 2:                       # and further inside the plan (up to its end)
            times = np.concatenate([times, t_plan + rng.uniform(0.0, ctrl.mpc.settings.N * Ts, 10)])
        for i, t in enumerate(times):
            # the plan's instant has the plan's measurement (as in a loop: the guard decides once per time)
            meas = planned if i == 0 else _measurement(rng, t, ref, far=i % 3 == 2)   # some saturate the motors
            bounds = (ctrl.motors.reachable() if ctrl.motors.reachable_allocation
                      else ctrl.allocator.omega_sq_bounds)
            cmd = ctrl.update(t, meas, ref)
            thrust, sat = fused.step(t, meas, ref)
            o = fused.out
            if sat != cmd.saturated:   # only where the demand is a tie with a motor limit
                assert allocation_tie(ctrl.allocator.mixer_inv, np.append(cmd.torque_B, cmd.thrust), *bounds)
            n_sat += cmd.saturated
            worst["rpm"] = max(worst["rpm"], rel_err(o["rpm"], cmd.rpm, PAPER.omega_max))
            worst["thrust"] = max(worst["thrust"], rel_err(thrust, cmd.thrust, M * G))
            torque_scale = np.linalg.norm(PAPER.inertia, 2) * ctrl.attitude.gains.K_R * np.pi
            torque_tol = RTOL * torque_scale + law_singular_tolerance(
                ctrl.attitude, meas.R_WB, meas.w_B, cmd.R_WB_des, cmd.w_B_des, cmd.dw_B_des)
            worst["torque"] = max(worst["torque"], RTOL * float(np.max(np.abs(o["torque"] - cmd.torque_B)))
                                  / torque_tol)
            worst["R_des"] = max(worst["R_des"], rel_err(o["R_des"], cmd.R_WB_des, 1.0))
            for k, field in (("w_des", "w_B_des"), ("dw_des", "dw_B_des"), ("p_des", "p_W_des"),
                             ("v_des", "v_W_des"), ("a_des", "a_W_des")):
                worst[k] = max(worst[k], rel_err(o[k], getattr(cmd, field), RATE_FLOOR))
            worst["state"] = max(worst["state"], rel_err(fused.rpm_pred, ctrl.motors.rpm, PAPER.omega_max),
                                 rel_err(fused.rpm_rate, ctrl.motors.rate, PAPER.omega_max / dt),
                                 rel_err(fused.y_prev, ctrl.state.y_prev, 1.0))
        t_plan += Ts
    assert n_sat > 0
    assert max(worst.values()) <= RTOL, worst


class _NaNYaw(AggressiveReference):
    """Eq. (45) with a NaN yaw: the attitude law's torque is then NaN (a measurement cannot
    make it so any more: the guard rejects a non-finite one)."""

    def sample(self, t):
        from dataclasses import replace
        return replace(super().sample(t), yaw=np.nan)


def test_fused_step_raises_on_a_non_finite_torque_as_the_controller_does():
    ctrl = MPCController(PAPER)
    ref = AggressiveReference()
    rng = np.random.default_rng(SEED)
    meas = _measurement(rng, 0.0, ref, far=False)
    ctrl.plan(0.0, meas, ref)
    fused = FusedRunner(ctrl)
    rpm0 = fused.rpm_pred.copy()
    python = MPCController(PAPER, compiled=False)
    python.plan(0.0, meas, ref)
    ref = _NaNYaw()
    with pytest.raises(FloatingPointError), np.errstate(invalid="ignore"):
        python.update(0.0, meas, ref)
    with pytest.raises(FloatingPointError, match="non-finite torque"):
        ctrl.update(0.0, meas, ref)                           # the compiled path, from Python
    with pytest.raises(FloatingPointError, match=f"kernel code {KERNEL_NONFINITE}"):
        fused.step(0.0, meas, ref)
    np.testing.assert_array_equal(fused.rpm_pred, rpm0)   # the motor state is untouched


# ---------------------------------------------------------------------------------------
# 7. No heap allocation in the hot path
# ---------------------------------------------------------------------------------------
@njit
def _repeat_step(n, *args):
    for _ in range(n):
        mpc_step(*args)


@njit
def _repeat_allocate(n, *args):
    for _ in range(n):
        allocate_nb(*args)


def _allocations(fn, n, args):
    """NRT heap allocations of ``fn(n, *args)``: called from compiled code, so the
    wrapping of the argument arrays at the Python boundary is not counted."""
    was_enabled = nrt.memsys_stats_enabled()
    nrt.memsys_enable_stats()
    try:
        before = nrt.memsys_get_stats_alloc()
        fn(n, *args)
        return nrt.memsys_get_stats_alloc() - before
    finally:
        if not was_enabled:
            nrt.memsys_disable_stats()


def test_fused_step_and_saturated_allocation_allocate_nothing():
    ctrl = MPCController(PAPER, MPCSettings(inverted=True), lead=True, guard=OPEN_GUARD)
    ref = AggressiveReference()
    rng = np.random.default_rng(SEED)
    ctrl.plan(0.0, _measurement(rng, 0.0, ref, far=False), ref)
    fused = FusedRunner(ctrl)
    meas = _measurement(rng, 0.0, ref, far=True)
    fused.step(0.0, meas, ref)
    step_args = (0.01, fused.mb, reference_row(ref, 0.01, fused.k.lead_time), fused.k, fused.state, fused.buf)
    alloc_args = (np.array([1.0, -2.0, 0.1]), 60.0, ctrl.allocator.arrays, np.empty(4))
    assert allocate_nb(*alloc_args)                       # saturated: the active set runs
    for fn, args in ((_repeat_step, step_args), (_repeat_allocate, alloc_args)):
        fn(1, *args)                                        # compile first
        assert _allocations(fn, 20, args) == _allocations(fn, 0, args), fn
