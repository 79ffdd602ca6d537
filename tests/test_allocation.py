"""Control allocation, Sec. 3.4 (Eq. 43): the active-set Allocator against brute force.

Layers: closed-form cases (hover, all motors at a limit), an independent brute-force
reference (enumerate all 3^4 active sets, SVD least squares in raw units), a KKT check,
input validation, and a test that the comparison catches a wrong allocator (clipping).
"""
import itertools

import numpy as np
import pytest

from quadmpc.control.allocation import DEFAULT_Q, AllocationResult, Allocator
from quadmpc.vehicle import EGO_PLANNER, G, PAPER, Vehicle, x_layout

COST_RTOL = 1e-9
"""Relative tolerance on the Eq. (43) cost against brute force."""
COST_ATOL = 1e-18
"""Absolute floor on the cost difference ((N m)^2, N^2): costs near zero are pure rounding."""
OMEGA_SQ_RTOL = 1e-6
"""Relative tolerance on each squared speed (RPM^2) against brute force."""
OMEGA_SQ_ATOL_REL = 1e-9
"""Absolute floor on squared speeds, as a fraction of omega_max^2 (for omega_min = 0)."""
FEAS_RTOL = 1e-12
"""Brute-force candidates may leave the box by this fraction of omega_max^2 (rounding)."""
KKT_RTOL = 1e-9
"""Gradient tolerance of the KKT check, relative to the gradient scale."""
RESIDUAL_RTOL = 1e-12
"""Residual of an unsaturated demand, as a fraction of the vehicle's maximum thrust."""
HOVER_RTOL = 1e-12
"""Relative tolerance on the hover speed."""

N_RANDOM = 500
SEED = 557


# --- independent reference -------------------------------------------------------------

def allocate_brute_force(D, Q, lo, hi, b):
    """Exact minimiser of Eq. (43) by enumerating all 81 active sets.

    For each assignment of every variable to {free, lower bound, upper bound}, the free
    ones solve the equality-constrained weighted least squares (SVD pseudo-inverse,
    raw units, no scaling); feasible candidates are kept and the cheapest wins.

    Parameters
    ----------
    D : (4, 4) mixer; Q : (4,) weights; lo, hi : bounds on u (RPM^2);
    b : (4,) or (N, 4) demands [tau_x, tau_y, tau_z, T].

    Returns
    -------
    u : (N, 4) minimisers (RPM^2); cost : (N,) their costs.
    """
    b = np.atleast_2d(np.asarray(b, dtype=float))
    W = np.sqrt(np.asarray(Q, dtype=float))
    WD, Wb = W[:, None] * D, b * W
    best_u = np.full(b.shape, np.nan)
    best_J = np.full(b.shape[0], np.inf)
    for pattern in itertools.product((0, -1, 1), repeat=4):     # 0 free, -1 lo, +1 hi
        pattern = np.array(pattern)
        free = pattern == 0
        u = np.where(pattern < 0, lo, hi) * np.ones_like(b)
        if free.any():
            rhs = Wb - (WD[:, ~free] @ u[:, ~free].T).T
            u[:, free] = (np.linalg.pinv(WD[:, free]) @ rhs.T).T
        tol = FEAS_RTOL * hi
        feasible = np.all((u >= lo - tol) & (u <= hi + tol), axis=1)
        u = np.clip(u, lo, hi)
        r = b - u @ D.T
        J = np.einsum("ni,i,ni->n", r, Q, r)
        better = feasible & (J < best_J)
        best_u[better], best_J[better] = u[better], J[better]
    assert np.all(np.isfinite(best_J)), "brute force found no feasible candidate"
    return best_u, best_J


def cost(D, Q, b, u):
    r = np.asarray(b) - D @ u
    return float(r @ (np.asarray(Q) * r))


def clipped(D, lo, hi, b):
    """A wrong allocator: the unconstrained solution clipped to the box."""
    return np.clip(np.linalg.solve(D, b), lo, hi)


def demand(b):
    return b[:3], b[3]


def random_demands(rng, n):
    """Thrust 0..80 N, tau_x, tau_y in +-5 N m, tau_z in +-0.5 N m."""
    return np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n),
                            rng.uniform(-0.5, 0.5, n), rng.uniform(0, 80, n)])


def assert_matches(alloc, b, u_ref, J_ref):
    D, Q = alloc.mixer, alloc.Q
    lo, hi = alloc.omega_sq_bounds
    res = alloc.solve(*demand(b))
    J = cost(D, Q, b, res.omega_sq)
    assert abs(J - J_ref) <= COST_RTOL * J_ref + COST_ATOL, (b, J, J_ref)
    np.testing.assert_allclose(res.omega_sq, u_ref, rtol=OMEGA_SQ_RTOL, atol=OMEGA_SQ_ATOL_REL * hi,
                               err_msg=f"demand {b}")
    at_bound = np.any((res.omega_sq == lo) | (res.omega_sq == hi))
    assert res.saturated == at_bound
    assert np.all((res.omega_sq >= lo) & (res.omega_sq <= hi))
    return res


def assert_kkt(alloc, b, res):
    """KKT of Eq. (43) in raw units: the gradient points out of the box at active bounds."""
    D, Q = alloc.mixer, alloc.Q
    lo, hi = alloc.omega_sq_bounds
    u = res.omega_sq
    grad = -2.0 * D.T @ (Q * (b - D @ u))
    scale = 2.0 * np.linalg.norm(D, 2) * Q.max() * (np.linalg.norm(b) + np.linalg.norm(D, 2) * hi)
    tol = KKT_RTOL * scale
    at_lo, at_hi = u == lo, u == hi
    free = ~(at_lo | at_hi)
    assert np.all(grad[at_lo] >= -tol) and np.all(grad[at_hi] <= tol), (b, grad)
    assert np.all(np.abs(grad[free]) <= tol), (b, grad)


# --- fixtures ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_alloc():
    return Allocator(PAPER)


@pytest.fixture(scope="module")
def random_case(paper_alloc):
    rng = np.random.default_rng(SEED)
    B = random_demands(rng, N_RANDOM)
    lo, hi = paper_alloc.omega_sq_bounds
    U, J = allocate_brute_force(paper_alloc.mixer, paper_alloc.Q, lo, hi, B)
    return B, U, J


def hand_picked(vehicle):
    mg = vehicle.mass * G
    Tmax = vehicle.thrust_max
    return np.array([
        [0.0, 0.0, 0.0, 1.5 * Tmax],        # thrust above 4 k_f omega_max^2
        [0.0, 0.0, 0.0, Tmax * 1.0000001],  # just above
        [0.0, 0.0, 0.0, 0.0],               # thrust 0
        [0.0, 0.0, 0.0, -5.0],              # negative thrust
        [0.0, 0.0, 10.0, mg],               # huge yaw torque at hover thrust
        [0.0, 0.0, -10.0, mg],
        [0.0, 0.0, 0.5, mg],                # beyond yaw authority
        [8.0, 0.0, 0.0, mg],                # huge roll torque at hover thrust
        [0.0, -8.0, 0.0, mg],
        [3.0, -3.0, 0.3, 3.0 * mg],         # everything large
        [0.5, 0.5, 0.0, 0.5 * vehicle.thrust_min],   # below the idle thrust
        [2.0, 1.0, -0.2, 0.9 * Tmax],       # near full thrust with torque
    ])


# --- closed-form cases -------------------------------------------------------------------

def test_hover_gives_four_equal_hover_speeds(paper_alloc):
    res = paper_alloc.solve(np.zeros(3), PAPER.mass * G)
    np.testing.assert_allclose(res.omega, np.full(4, PAPER.hover_rpm), rtol=HOVER_RTOL)
    assert not res.saturated
    assert np.all(np.abs(res.residual) <= RESIDUAL_RTOL * PAPER.thrust_max)


def test_thrust_above_max_puts_all_motors_at_max(paper_alloc):
    res = paper_alloc.solve([0.0, 0.0, 0.0], 1.5 * PAPER.thrust_max)
    assert np.all(res.omega == PAPER.omega_max) and res.saturated
    np.testing.assert_allclose(res.residual, [0, 0, 0, 0.5 * PAPER.thrust_max], atol=1e-12)


def test_zero_thrust_puts_all_motors_at_min(paper_alloc):
    res = paper_alloc.solve([0.0, 0.0, 0.0], 0.0)
    assert np.all(res.omega == PAPER.omega_min) and res.saturated
    np.testing.assert_allclose(res.residual[3], -PAPER.thrust_min, rtol=1e-12)


def test_inside_box_reproduces_demand_exactly(paper_alloc):
    rng = np.random.default_rng(SEED + 1)
    lo, hi = paper_alloc.omega_sq_bounds
    for _ in range(200):
        u0 = rng.uniform(lo, hi, 4) * (1 - 1e-9) + 1e-9 * lo
        b = paper_alloc.mixer @ u0
        res = paper_alloc.solve(*demand(b))
        assert not res.saturated
        np.testing.assert_allclose(res.omega_sq, u0, rtol=1e-10)
        assert np.all(np.abs(res.residual) <= RESIDUAL_RTOL * PAPER.thrust_max), res.residual
        np.testing.assert_array_equal(res.omega, np.sqrt(res.omega_sq))


def test_unconstrained_solution_on_a_bound(paper_alloc):
    """Degenerate: D^{-1} b has components exactly at the limits."""
    lo, hi = paper_alloc.omega_sq_bounds
    u0 = np.array([hi, 0.5 * (lo + hi), lo, 0.3 * hi])
    res = paper_alloc.solve(*demand(paper_alloc.mixer @ u0))
    np.testing.assert_allclose(res.omega_sq, u0, rtol=OMEGA_SQ_RTOL)
    assert np.all(np.abs(res.residual) <= 1e-9 * PAPER.thrust_max)


# --- against brute force -----------------------------------------------------------------

def test_random_demands_match_brute_force(paper_alloc, random_case):
    B, U, J = random_case
    n_sat = 0
    for b, u_ref, J_ref in zip(B, U, J):
        res = assert_matches(paper_alloc, b, u_ref, J_ref)
        assert_kkt(paper_alloc, b, res)
        n_sat += res.saturated
    # the sample must exercise both paths
    assert 0.3 * N_RANDOM < n_sat < N_RANDOM, n_sat


def test_unsaturated_random_demands_match_brute_force(paper_alloc):
    """Smaller demands, mostly inside the box: the fast path against brute force."""
    rng = np.random.default_rng(SEED + 2)
    B = random_demands(rng, 200) * [0.2, 0.2, 0.2, 0.5]
    lo, hi = paper_alloc.omega_sq_bounds
    U, J = allocate_brute_force(paper_alloc.mixer, paper_alloc.Q, lo, hi, B)
    n_free = sum(not assert_matches(paper_alloc, b, u, j).saturated for b, u, j in zip(B, U, J))
    assert n_free > 100, n_free


@pytest.mark.parametrize("vehicle", [PAPER, EGO_PLANNER], ids=lambda v: v.name)
def test_hand_picked_saturated_cases(vehicle):
    alloc = Allocator(vehicle)
    B = hand_picked(vehicle)
    lo, hi = alloc.omega_sq_bounds
    U, J = allocate_brute_force(alloc.mixer, alloc.Q, lo, hi, B)
    for b, u_ref, J_ref in zip(B, U, J):
        res = assert_matches(alloc, b, u_ref, J_ref)
        assert res.saturated, b
        assert_kkt(alloc, b, res)


def test_huge_yaw_at_hover_closed_form(paper_alloc):
    """tau_z = 10 N m at T = m g: the CCW rotors 1, 3 (drag -k_n) idle at omega_min and the
    CW rotors 2, 4 share u, the 1-D minimiser of 5 (tau_z - 2 k_n (u - lo))^2
    + 10 (m g - 2 k_f (u + lo))^2 (Eq. 43 restricted by symmetry)."""
    k_f, k_n, lo = PAPER.k_f, PAPER.k_n, PAPER.omega_min ** 2
    tz, mg = 10.0, PAPER.mass * G
    u = (5 * k_n * tz + 10 * k_f * mg + 10 * k_n ** 2 * lo - 20 * k_f ** 2 * lo) / (10 * k_n ** 2 + 20 * k_f ** 2)
    res = paper_alloc.solve([0.0, 0.0, tz], mg)
    assert res.saturated
    assert res.omega_sq[0] == res.omega_sq[2] == lo
    np.testing.assert_allclose(res.omega_sq[[1, 3]], [u, u], rtol=1e-12)


@pytest.mark.parametrize("vehicle, Q", [
    (Vehicle(rotor_positions=x_layout(PAPER.arm)[0], name="x-frame"), DEFAULT_Q),
    (Vehicle(omega_min=0.0, name="no-idle"), DEFAULT_Q),
    (EGO_PLANNER, DEFAULT_Q),
    (PAPER, (1.0, 1.0, 1.0, 1.0)),
    (PAPER, (100.0, 100.0, 1.0, 0.1)),
    (PAPER, (1e-3, 1e-3, 1e3, 1e3)),
], ids=["x-frame", "omega_min=0", "ego-planner", "Q=I", "Q=torque-heavy", "Q=yaw-thrust-heavy"])
def test_other_vehicles_and_weights_match_brute_force(vehicle, Q):
    alloc = Allocator(vehicle, Q=Q)
    rng = np.random.default_rng(SEED + 3)
    B = np.vstack([random_demands(rng, 100), hand_picked(vehicle)])
    lo, hi = alloc.omega_sq_bounds
    U, J = allocate_brute_force(alloc.mixer, alloc.Q, lo, hi, B)
    for b, u_ref, J_ref in zip(B, U, J):
        assert_kkt(alloc, b, assert_matches(alloc, b, u_ref, J_ref))


def test_clipping_fails_the_brute_force_comparison(paper_alloc, random_case):
    """The comparison has teeth: clipping D^{-1} b to the box is not the minimiser."""
    D, Q = paper_alloc.mixer, paper_alloc.Q
    lo, hi = paper_alloc.omega_sq_bounds
    B, U, J = random_case
    Bh = hand_picked(PAPER)
    Uh, Jh = allocate_brute_force(D, Q, lo, hi, Bh)
    n_cost = n_u = 0
    for b, u_ref, J_ref in zip(np.vstack([B, Bh]), np.vstack([U, Uh]), np.concatenate([J, Jh])):
        u = clipped(D, lo, hi, b)
        n_cost += abs(cost(D, Q, b, u) - J_ref) > COST_RTOL * J_ref + COST_ATOL
        n_u += not np.allclose(u, u_ref, rtol=OMEGA_SQ_RTOL, atol=OMEGA_SQ_ATOL_REL * hi)
    assert n_cost >= 1 and n_u >= 1
    # and not marginally: most saturated random demands expose it
    assert n_cost > 0.3 * N_RANDOM, n_cost
    # the huge-yaw case alone does
    b = Bh[4]
    assert cost(D, Q, b, clipped(D, lo, hi, b)) > (1 + COST_RTOL) * Jh[4] + COST_ATOL


def test_brute_force_reference_on_a_closed_form_case():
    """The reference itself: thrust above the maximum means all four at omega_max."""
    lo, hi = PAPER.omega_min ** 2, PAPER.omega_max ** 2
    u, J = allocate_brute_force(PAPER.mixer, np.array(DEFAULT_Q), lo, hi,
                                [0.0, 0.0, 0.0, 2.0 * PAPER.thrust_max])
    np.testing.assert_allclose(u[0], np.full(4, hi), rtol=1e-12)
    np.testing.assert_allclose(J[0], 10.0 * PAPER.thrust_max ** 2, rtol=1e-9)


# --- result object and validation --------------------------------------------------------

def test_result_is_frozen_and_read_only(paper_alloc):
    res = paper_alloc.solve([0.1, -0.2, 0.01], 12.0)
    assert isinstance(res, AllocationResult)
    with pytest.raises(Exception):
        res.saturated = True
    for arr in (res.omega_sq, res.omega, res.residual):
        assert arr.shape == (4,)
        with pytest.raises(ValueError):
            arr[0] = 0.0


def test_accepts_numpy_scalars_and_lists(paper_alloc):
    a = paper_alloc.solve([0.0, 0.0, 0.0], np.float32(9.0)).omega_sq
    b = paper_alloc.solve(np.zeros(3), np.array(9.0)).omega_sq
    c = paper_alloc.solve((0, 0, 0), 9).omega_sq
    np.testing.assert_allclose(a, b, rtol=1e-15)
    np.testing.assert_allclose(b, c, rtol=1e-15)


@pytest.mark.parametrize("torque, thrust, name", [
    ([np.nan, 0.0, 0.0], 9.0, "torque_B"),
    ([0.0, np.inf, 0.0], 9.0, "torque_B"),
    ([0.0, 0.0, -np.inf], 9.0, "torque_B"),
    ([0.0, 0.0, 0.0], np.nan, "thrust"),
    ([0.0, 0.0, 0.0], np.inf, "thrust"),
    ([0.0, 0.0, 0.0], -np.inf, "thrust"),
    ([0.0, 0.0], 9.0, "torque_B"),
    ([[0.0, 0.0, 0.0]], 9.0, "torque_B"),
    (["a", 0.0, 0.0], 9.0, "torque_B"),
    ([0.0, 0.0, 0.0], [9.0], "thrust"),
    ([0.0, 0.0, 0.0], "9", "thrust"),
    ([0.0, 0.0, 0.0], None, "thrust"),
    ([0.0, 0.0, 0.0], True, "thrust"),
])
def test_bad_demand_raises_naming_the_argument(paper_alloc, torque, thrust, name):
    with pytest.raises(ValueError, match=name):
        paper_alloc.solve(torque, thrust)


@pytest.mark.parametrize("Q", [
    (5.0, 5.0, 5.0), (5.0, 5.0, 5.0, 10.0, 1.0), (0.0, 5.0, 5.0, 10.0), (5.0, -1.0, 5.0, 10.0),
    (5.0, 5.0, np.nan, 10.0), (5.0, 5.0, 5.0, np.inf), np.eye(4), "abcd", None,
])
def test_bad_Q_raises(Q):
    with pytest.raises(ValueError, match="Q"):
        Allocator(PAPER, Q=Q)


def test_vehicle_must_be_a_vehicle():
    with pytest.raises(TypeError, match="vehicle"):
        Allocator(PAPER.mixer)


def test_default_Q_is_table_2(paper_alloc):
    np.testing.assert_array_equal(paper_alloc.Q, [5.0, 5.0, 5.0, 10.0])
    np.testing.assert_allclose(paper_alloc.mixer_inv @ paper_alloc.mixer, np.eye(4), atol=1e-12)


# --- per-motor bounds: the speeds reachable by the next step (MotorLead.reachable) ------

def reachable_boxes(rng, n, vehicle=PAPER, decay=np.exp(-10.0 * 5e-3)):
    """Boxes [lo, hi] (RPM^2) the motors can reach in one 5 ms step from random speeds."""
    w = rng.uniform(vehicle.omega_min, vehicle.omega_max, (n, 4))
    lo = np.clip(w * decay + vehicle.omega_min * (1 - decay), vehicle.omega_min, vehicle.omega_max)
    hi = np.clip(w * decay + vehicle.omega_max * (1 - decay), vehicle.omega_min, vehicle.omega_max)
    return lo ** 2, hi ** 2


def test_per_motor_bounds_match_brute_force(paper_alloc):
    """Eq. (43) over a per-motor box (the reachable speeds) against enumeration of active sets."""
    rng = np.random.default_rng(SEED + 1)
    n = 200
    B = random_demands(rng, n) * np.array([0.2, 0.2, 0.2, 1.0])   # torques the box can nearly give
    LO, HI = reachable_boxes(rng, n)
    inside = rng.uniform(LO, HI)                         # half the demands producible exactly
    B[::2] = inside[::2] @ paper_alloc.mixer.T
    n_sat = 0
    for b, lo, hi in zip(B, LO, HI):
        u_ref, J_ref = allocate_brute_force(paper_alloc.mixer, paper_alloc.Q, lo, hi, b)
        res = paper_alloc.solve(b[:3], b[3], (lo, hi))
        J = cost(paper_alloc.mixer, paper_alloc.Q, b, res.omega_sq)
        assert abs(J - J_ref[0]) <= COST_RTOL * J_ref[0] + COST_ATOL, (b, J, J_ref)
        np.testing.assert_allclose(res.omega_sq, u_ref[0], rtol=OMEGA_SQ_RTOL,
                                   atol=OMEGA_SQ_ATOL_REL * PAPER.omega_max ** 2)
        assert np.all((res.omega_sq >= lo) & (res.omega_sq <= hi))
        n_sat += res.saturated
    assert 0.3 * n < n_sat < n, n_sat   # both paths exercised


def test_per_motor_bounds_equal_to_the_motor_box_change_nothing(paper_alloc, random_case):
    B, U, _ = random_case
    lo, hi = paper_alloc.omega_sq_bounds
    for b in B[:50]:
        a = paper_alloc.solve(b[:3], b[3])
        c = paper_alloc.solve(b[:3], b[3], (np.full(4, lo), np.full(4, hi)))
        np.testing.assert_array_equal(a.omega_sq, c.omega_sq)


@pytest.mark.parametrize("bounds", [
    (np.full(4, 1e6), np.full(4, 1e5)),                       # lo above hi
    (np.full(4, 0.0), np.full(4, 1e8)),                       # below omega_min^2
    (np.full(4, 2e6), np.full(4, 1e12)),                      # above omega_max^2
    (np.full(4, np.nan), np.full(4, 1e8)),
    (np.full(3, 2e6), np.full(3, 1e8)),                       # wrong shape
    "box",
])
def test_bad_per_motor_bounds_raise(paper_alloc, bounds):
    with pytest.raises(ValueError, match="bounds"):
        paper_alloc.solve([0.0, 0.0, 0.0], 10.0, bounds)


# --- roll and pitch before the thrust ------------------------------------------------------

def thrusts_giving_roll_pitch(D, lo, hi, tau_x, tau_y, grid):
    """Brute force: the thrusts of ``grid`` at which D^-1 [tau_x, tau_y, 0, T] is inside the
    box of squared speeds, and each thrust's largest relative distance to it."""
    U = np.linalg.solve(D, np.stack([np.full_like(grid, tau_x), np.full_like(grid, tau_y), np.zeros_like(grid),
                                     grid]))                                 # (4, n) squared speeds
    excess = np.maximum(lo - U, U - hi).max(axis=0) / hi
    return excess <= FEAS_RTOL, excess


@pytest.mark.parametrize("vehicle", [PAPER, EGO_PLANNER, Vehicle(rotor_positions=x_layout(PAPER.arm)[0], name="x-frame")],
                         ids=["paper", "ego-planner", "x-frame"])
def test_roll_pitch_first_thrust_matches_a_brute_force_search(vehicle):
    """The thrust is the demand's where the rotors give the roll and pitch torques at it; above
    those thrusts the highest of them, below them the lowest but raised at most to the weight;
    the demand's where no thrust gives them: against a dense search over thrusts, within the
    search's spacing."""
    from quadmpc.control.allocation import roll_pitch_thrust_nb
    al = Allocator(vehicle).arrays
    D = np.array(vehicle.mixer, dtype=float)
    lo, hi = vehicle.omega_min ** 2, vehicle.omega_max ** 2
    T_max, weight = vehicle.thrust_max, vehicle.mass * G
    tau_max = np.abs(D[:2] * hi).sum(axis=1) / 2                                 # N m, about the largest
    grid = np.linspace(-0.5 * T_max, 1.5 * T_max, 200_001)
    step = grid[1] - grid[0]
    rng = np.random.default_rng(SEED)
    kinds = set()
    for _ in range(400):
        tx, ty = rng.uniform(-1.3, 1.3, 2) * tau_max
        T = rng.uniform(-0.2, 1.2) * T_max
        got = roll_pitch_thrust_nb(tx, ty, T, al, weight)
        ok, _ = thrusts_giving_roll_pitch(D, lo, hi, tx, ty, grid)
        if not ok.any():
            kinds.add("beyond")
            assert got == T
            continue
        first, last = grid[ok][0], grid[ok][-1]
        if first + step <= T <= last - step:
            kinds.add("kept")
            assert got == T                                       # untouched where the rotors give it
        elif T > last:
            kinds.add("lowered")
            assert abs(got - last) <= step * (1 + 1e-9)
        elif T < first:
            want = max(T, min(first, weight))
            kinds.add("raised" if first <= weight else "raised to the weight")
            assert abs(got - want) <= step * (1 + 1e-9)
    assert kinds == {"kept", "lowered", "raised", "raised to the weight", "beyond"}   # every branch
