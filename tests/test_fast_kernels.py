"""The compiled attitude-rate kernels (quadmpc.control._fast) against the Python chain.

Each kernel is compared with its Python reference (Plan.evaluate, flat_to_attitude,
AttitudeLaw.torque, Allocator.solve, MotorLead.command) on many random inputs and on
the singular places each reference treats specially: the upright clamp, inverted flight
with y_prev, thrust near zero and exactly zero, z_b along x_c, cos(theta) near zero,
theta_e near 0 and pi, w_e -> 0, saturated and degenerate allocations. The fused
``attitude_step`` is then run against MPCController.update on a real LinearMPC plan
near the Eq. (45) reference, state (motor lead, y_prev) carried along. Finally: the hot
path allocates nothing on the numba heap.

Agreement is measured relative to each quantity's natural scale (named below); the
kernels repeat the Python arithmetic in the same order, and the remaining difference is
numpy's BLAS (dot/gemv/gemm with another summation order or FMA).
"""
import math

import numpy as np
import pytest
from numba import njit
from numba.core.runtime import _nrt_python as nrt

from quadmpc.control import _fast as F
from quadmpc.control.allocation import AllocationError, Allocator
from quadmpc.control.attitude import PAPER_LITERAL_GAINS, AttitudeGains, AttitudeLaw
from quadmpc.control.controllers import MotorLead, MPCController
from quadmpc.control.flatness import flat_to_attitude
from quadmpc.control.mpc import MPCSettings, Plan
from quadmpc.references import AggressiveReference
from quadmpc.sensors import Measurement
from quadmpc.so3 import exp_so3, rotation_angle
from quadmpc.vehicle import EGO_PLANNER, G, PAPER, Vehicle, x_layout

RTOL = 1e-9
"""Agreement with the Python reference, relative to the scale of each quantity."""
RATE_FLOOR = 1.0
"""Floor of the scale of rates and their derivatives (rad/s, rad/s^2, N/s, N/s^2, m/s^k):
differences of values much below it are round-off of larger intermediate terms."""
TIE_RTOL = 1e-12
"""A demand whose unconstrained D^-1 b is this close to a motor limit (relative to
omega_max^2) is an exact tie: the saturated flag is decided by the last bit, that is by
the BLAS summation order, and may differ (the speeds still agree to RTOL)."""
N_RANDOM = 400
SEED = 5

M = PAPER.mass
FP = F.flat_params(M)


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
        pa = F.plan_arrays(plan)
        ks = np.arange(plan.N + 2)
        samples = plan.t0 + ks * plan.Ts            # samples, and round-off either side of them
        ts = np.concatenate([rng.uniform(plan.t0 - plan.Ts, plan.t0 + (plan.N + 2) * plan.Ts, 30),
                             samples, samples * (1 + 1e-15), samples - 1e-12])
        for t in ts:
            F.plan_eval(t, *pa, *out)
            for fast, ref in zip(out, plan.evaluate(t)):
                worst = max(worst, rel_err(fast, ref, RATE_FLOOR))
    assert worst <= RTOL, worst


# ---------------------------------------------------------------------------------------
# 2. Flatness
# ---------------------------------------------------------------------------------------
def flat_nb(a, j, s, yaw, yaw_rate, yaw_acc, y_prev):
    R, w, dw, eu = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3)
    yp = np.zeros(3) if y_prev is None else np.asarray(y_prev, float)
    T, Td, Tdd = F.flat_to_attitude_nb(np.asarray(a, float), np.asarray(j, float), np.asarray(s, float),
                                       yaw, yaw_rate, yaw_acc, FP.mass, yp, y_prev is not None,
                                       R, w, dw, eu, FP.g, FP.eps_axis, FP.eps_cos, FP.c_min)
    return T, Td, Tdd, R, w, dw, eu


def flat_errors(a, j, s, yaw, yaw_rate, yaw_acc, y_prev):
    ref = flat_to_attitude(a, j, s, yaw, yaw_rate, yaw_acc, M, y_prev=y_prev)
    T, Td, Tdd, R, w, dw, eu = flat_nb(a, j, s, yaw, yaw_rate, yaw_acc, y_prev)
    return max(rel_err(T, ref.thrust, M * FP.c_min), rel_err(Td, ref.thrust_rate, RATE_FLOOR),
               rel_err(Tdd, ref.thrust_acc, RATE_FLOOR), rel_err(R, ref.R, 1.0),
               rel_err(w, ref.w, RATE_FLOOR), rel_err(dw, ref.dw, RATE_FLOOR),
               rel_err(eu, ref.euler, 1.0)), ref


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
    assert worst <= RTOL, (case, worst)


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
        assert err <= RTOL, (y_prev, err)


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
        T, _, _, R, w, dw, _ = flat_nb(a, j, s, 0.0, 0.0, 0.0, y_nb if have else None)
        worst = max(worst, rel_err(R, ref.R, 1.0), rel_err(w, ref.w, RATE_FLOOR),
                    rel_err(dw, ref.dw, RATE_FLOOR), rel_err(T, ref.thrust, 1.0))
        y_py, y_nb, have = ref.R[:, 1], R[:, 1].copy(), True
    assert worst <= RTOL, worst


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


def law_err(law, R, w, R_d, w_d, dw_d):
    ref = law.torque(R, w, R_d, w_d, dw_d)
    out = np.empty(3)
    F.attitude_torque_nb(R, w, R_d, w_d, dw_d, *F.law_params(law), out)
    return float(np.max(np.abs(out - ref))) / law_scale(law, R, w, R_d, w_d, dw_d)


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
    assert worst <= RTOL, (case, worst)


def test_attitude_kernel_at_exactly_pi_about_axes():
    """R_e a half turn about a coordinate axis or a diagonal: the argmax ties of the log map."""
    law = AttitudeLaw(PAPER.inertia)
    rng = np.random.default_rng(SEED)
    for axis in (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2]):
        R_d = 2.0 * np.outer(axis, axis) - np.eye(3)   # exact half turn
        assert law_err(law, np.eye(3), rng.normal(size=3), R_d, rng.normal(size=3),
                       rng.normal(size=3)) <= RTOL
    axis = unit(np.array([1.0, 1.0, 0.0]))
    R_d = exp_so3(axis * (np.pi - 1e-5))
    assert law_err(law, np.eye(3), rng.normal(size=3), R_d, rng.normal(size=3), rng.normal(size=3)) <= RTOL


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


@pytest.mark.parametrize("name", list(ALLOCATORS))
def test_allocation_kernel_matches_allocator(name):
    alloc = ALLOCATORS[name]()
    arrays = F.allocator_arrays(alloc)
    rng = np.random.default_rng([SEED, 20 + list(ALLOCATORS).index(name)])
    omega = np.empty(4)
    worst, n_sat, n_not_clip = 0.0, 0, 0
    lo, hi = alloc.omega_sq_bounds
    w_max = math.sqrt(hi)
    for b in _demands(alloc, rng, 5 * N_RANDOM):
        ref = alloc.solve(b[:3], b[3])
        sat = F.allocate_nb(b[:3], b[3], *arrays, omega)
        if sat != ref.saturated:
            u = alloc.mixer_inv @ b
            assert np.min(np.abs(np.concatenate([u - lo, u - hi]))) <= TIE_RTOL * hi, b
        worst = max(worst, float(np.max(np.abs(omega - ref.omega))) / w_max)
        n_sat += sat
        clipped = np.sqrt(np.clip(alloc.mixer_inv @ b, *alloc.omega_sq_bounds))
        n_not_clip += sat and np.max(np.abs(clipped - ref.omega)) > 1e-6 * w_max
    assert worst <= RTOL, worst
    assert n_sat > N_RANDOM and n_not_clip > N_RANDOM // 2   # the active set really worked


def test_allocation_kernel_raises_as_the_allocator_does():
    alloc = Allocator(PAPER)
    arrays = F.allocator_arrays(alloc)._replace(max_iter=0)
    omega = np.empty(4)
    assert not F.allocate_nb(np.zeros(3), PAPER.mass * G, *arrays, omega)   # no iteration needed
    with pytest.raises(AllocationError):
        F.allocate_nb(np.array([5.0, 0.0, 0.0]), 10.0, *arrays, omega)
    with pytest.raises(ValueError, match="finite"):
        F.allocate_nb(np.array([np.nan, 0.0, 0.0]), 10.0, *F.allocator_arrays(alloc), omega)


# ---------------------------------------------------------------------------------------
# 5. Motor lead
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("enabled", [True, False])
def test_motor_lead_kernel_matches_motor_lead(enabled):
    rng = np.random.default_rng(SEED)
    lead = MotorLead(PAPER, 5e-3, enabled=enabled)
    lead.reset(rng.uniform(PAPER.omega_min, PAPER.omega_max, 4))
    rpm, rate, cmd = lead.rpm.copy(), lead.rate.copy(), np.empty(4)
    lp = F.lead_params(lead)
    worst = 0.0
    for _ in range(N_RANDOM):
        des = rng.uniform(0.0, 1.2 * PAPER.omega_max, 4)
        ref = lead.command(des)
        F.motor_lead_nb(des, rpm, rate, lp.decay, lp.enabled, lp.omega_min, lp.omega_max, lp.dt, cmd)
        worst = max(worst, rel_err(cmd, ref, PAPER.omega_max), rel_err(rpm, lead.rpm, PAPER.omega_max),
                    rel_err(rate, lead.rate, PAPER.omega_max / lead.dt))
    assert worst <= RTOL, worst


# ---------------------------------------------------------------------------------------
# 6. The fused step against MPCController.update on a real plan
# ---------------------------------------------------------------------------------------
class FusedRunner:
    """Calls attitude_step with the state it keeps, as MPCController.update would."""

    def __init__(self, ctrl):
        self.k = F.step_constants(ctrl)
        self.rpm_pred, self.rpm_rate = ctrl.motors.rpm.copy(), ctrl.motors.rate.copy()
        self.have_prev = ctrl._y_prev is not None
        self.y_prev = np.zeros(3) if ctrl._y_prev is None else ctrl._y_prev.copy()
        self.out = dict(rpm=np.empty(4), torque=np.empty(3), R_des=np.empty((3, 3)), w_des=np.empty(3),
                        dw_des=np.empty(3), p_des=np.empty(3), v_des=np.empty(3), a_des=np.empty(3))

    def step(self, t, meas, reference, plan):
        r = reference.sample(t)
        r_e = reference.sample(t + self.k.lead_time) if self.k.lead_time else r
        thrust, sat = F.attitude_step(t, meas.R, meas.w, r.yaw, r.yaw_rate, r.yaw_acc,
                                      r_e.yaw, r_e.yaw_rate, r_e.yaw_acc, *F.plan_arrays(plan),
                                      self.have_prev, self.y_prev, self.rpm_pred, self.rpm_rate,
                                      *self.out.values(), *self.k)
        self.have_prev = True
        return thrust, sat


STEP_CONTROLLERS = {   # compiled=False: update() runs the Python chain the fused kernel must equal
    "proposed": lambda: MPCController(PAPER, MPCSettings(), compiled=False),
    "paper-literal, no motor lead": lambda: MPCController(
        PAPER, MPCSettings(), attitude_law=AttitudeLaw(PAPER.inertia, PAPER_LITERAL_GAINS), motor_lead=False,
        compiled=False),
    "inverted branch, lead": lambda: MPCController(PAPER, MPCSettings(inverted=True), lead=True, compiled=False),
    "reachable allocation": lambda: MPCController(PAPER, MPCSettings(), reachable_allocation=True,
                                                  compiled=False),
}


def _measurement(rng, t, ref, far):
    s = ref.sample(t)
    R_d = flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, M).R
    tilt = rng.normal(size=3) * (1.0 if far else 0.05)
    return Measurement(t=t, p=s.p + rng.normal(size=3) * 0.05, v=s.v + rng.normal(size=3) * 0.05,
                       a=s.a + rng.normal(size=3) * 0.1, R=R_d @ exp_so3(tilt),
                       w=rng.normal(size=3) * (3.0 if far else 0.1))


@pytest.mark.parametrize("name", list(STEP_CONTROLLERS))
def test_fused_step_matches_mpc_controller_on_a_real_plan(name):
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
        ctrl.plan(t_plan, _measurement(rng, t_plan, ref, far=False), ref)
        assert ctrl.plan_.status == "solved"
        times = t_plan + dt * np.arange(10)
        if cycle == 2:                       # and further inside the plan (up to its end)
            times = np.concatenate([times, t_plan + rng.uniform(0.0, ctrl.mpc.settings.N * Ts, 10)])
        for i, t in enumerate(times):
            meas = _measurement(rng, t, ref, far=i % 3 == 2)   # some saturate the motors
            cmd = ctrl.update(t, meas, ref)
            thrust, sat = fused.step(t, meas, ref, ctrl.plan_)
            o = fused.out
            assert sat == cmd.saturated
            n_sat += sat
            worst["rpm"] = max(worst["rpm"], rel_err(o["rpm"], cmd.rpm, PAPER.omega_max))
            worst["thrust"] = max(worst["thrust"], rel_err(thrust, cmd.thrust, M * G))
            torque_scale = np.linalg.norm(PAPER.inertia, 2) * ctrl.attitude.gains.K_R * np.pi
            worst["torque"] = max(worst["torque"], rel_err(o["torque"], cmd.torque, torque_scale))
            worst["R_des"] = max(worst["R_des"], rel_err(o["R_des"], cmd.R_des, 1.0))
            for k in ("w_des", "dw_des", "p_des", "v_des", "a_des"):
                worst[k] = max(worst[k], rel_err(o[k], getattr(cmd, k), RATE_FLOOR))
            worst["state"] = max(worst["state"], rel_err(fused.rpm_pred, ctrl.motors.rpm, PAPER.omega_max),
                                 rel_err(fused.rpm_rate, ctrl.motors.rate, PAPER.omega_max / dt),
                                 rel_err(fused.y_prev, ctrl._y_prev, 1.0))
        t_plan += Ts
    assert n_sat > 0
    assert max(worst.values()) <= RTOL, worst


def test_fused_step_raises_on_a_non_finite_torque_as_the_controller_does():
    ctrl = MPCController(PAPER)
    ref = AggressiveReference()
    rng = np.random.default_rng(SEED)
    ctrl.plan(0.0, _measurement(rng, 0.0, ref, far=False), ref)
    meas = _measurement(rng, 0.0, ref, far=False)
    meas = Measurement(meas.t, meas.p, meas.v, meas.a, meas.R, np.array([np.inf, 0.0, 0.0]))
    fused = FusedRunner(ctrl)
    rpm0 = fused.rpm_pred.copy()
    with pytest.raises(FloatingPointError), np.errstate(invalid="ignore"):
        ctrl.update(0.0, meas, ref)
    with pytest.raises(FloatingPointError):
        fused.step(0.0, meas, ref, ctrl.plan_)
    np.testing.assert_array_equal(fused.rpm_pred, rpm0)   # the motor state is untouched


# ---------------------------------------------------------------------------------------
# 7. No heap allocation in the hot path
# ---------------------------------------------------------------------------------------
@njit
def _repeat_step(n, *args):
    for _ in range(n):
        F.attitude_step(*args)


@njit
def _repeat_allocate(n, *args):
    for _ in range(n):
        F.allocate_nb(*args)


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
    ctrl = MPCController(PAPER, MPCSettings(inverted=True), lead=True)
    ref = AggressiveReference()
    rng = np.random.default_rng(SEED)
    ctrl.plan(0.0, _measurement(rng, 0.0, ref, far=False), ref)
    fused = FusedRunner(ctrl)
    meas = _measurement(rng, 0.0, ref, far=True)
    step_args = (0.01, meas.R, meas.w, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *F.plan_arrays(ctrl.plan_),
                 True, fused.y_prev, fused.rpm_pred, fused.rpm_rate, *fused.out.values(), *fused.k)
    alloc_args = (np.array([1.0, -2.0, 0.1]), 60.0, *F.allocator_arrays(ctrl.allocator), np.empty(4))
    assert F.allocate_nb(*alloc_args)                       # saturated: the active set runs
    for fn, args in ((_repeat_step, step_args), (_repeat_allocate, alloc_args)):
        fn(1, *args)                                        # compile first
        assert _allocations(fn, 20, args) == _allocations(fn, 0, args), fn
