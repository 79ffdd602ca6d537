"""Plant of Sec. 2: equilibria, conservation laws, integrator order, motors, mixer."""
import numpy as np
import pytest

from quadmpc.plant import (P, Q, RPM, V, W, Disturbance, Plant, make_state, rk4_step,
                           state_derivative, constant_force_window)
from quadmpc.so3 import quat_to_rot
from quadmpc.vehicle import PAPER, Vehicle, x_layout

HOVER_TOL = 1e-9          # m over 10 s: hover at the hover speeds stays put
CONSERVATION_TOL = 1e-6   # relative, over 10 s
ORTHO_TOL = 1e-12


def test_hover_is_an_equilibrium():
    v = PAPER
    x = make_state(p=(1.0, -2.0, 3.0), vehicle=v)
    plant = Plant(v, dt=1e-3)
    cmd = np.full(4, v.hover_rpm)
    for k in range(10_000):
        x = plant.step(k * 1e-3, x, cmd)
    assert np.max(np.abs(x[P] - [1.0, -2.0, 3.0])) < HOVER_TOL
    assert np.max(np.abs(x[V])) < HOVER_TOL


def test_eq4_mixer_matches_print_for_plus_frame():
    kf, kn, l = PAPER.k_f, PAPER.k_n, PAPER.arm
    D_paper = np.array([[0, kf * l, 0, -kf * l],
                        [-kf * l, 0, kf * l, 0],
                        [-kn, kn, -kn, kn],
                        [kf, kf, kf, kf]])
    np.testing.assert_allclose(PAPER.mixer, D_paper, rtol=1e-14, atol=0)


@pytest.mark.parametrize("motor, signs", [
    (0, (0, -1, -1)), (1, (1, 0, 1)), (2, (0, 1, -1)), (3, (-1, 0, 1))])
def test_each_motor_alone_gives_the_torque_signs_of_eq4(motor, signs):
    v = PAPER.with_(omega_min=0.0)
    rpm = np.zeros(4)
    rpm[motor] = 20_000.0
    x = make_state(rpm=rpm)
    dw = state_derivative(0.0, x, rpm, v)[W]
    tau = v.inertia @ dw
    np.testing.assert_array_equal(np.sign(np.round(tau, 12)), signs)


def test_x_layout_mixer_from_geometry():
    pos, spins = x_layout(0.2)
    v = Vehicle(rotor_positions=pos, rotor_spins=spins, arm=0.2)
    for i in range(4):
        r = np.array(pos[i])
        f = np.array([0, 0, v.k_f])
        tau = np.cross(r, f) + np.array([0, 0, -spins[i] * v.k_n])
        np.testing.assert_allclose(v.mixer[:3, i], tau, rtol=1e-12, atol=1e-20)


def test_torque_free_body_conserves_energy_and_angular_momentum():
    J = np.array([[3e-3, 2e-4, -1e-4], [2e-4, 4e-3, 3e-4], [-1e-4, 3e-4, 6e-3]])
    v = Vehicle(J=J, omega_min=0.0)
    x = make_state(w=(3.0, -5.0, 8.0), rpm=np.zeros(4), q=(0.9, 0.1, -0.3, 0.2))
    def invariants(x):
        R, w = quat_to_rot(x[Q]), x[W]
        return 0.5 * w @ J @ w, R @ J @ w
    E0, L0 = invariants(x)
    for k in range(10_000):
        x = rk4_step(k * 1e-3, x, np.zeros(4), 1e-3, v)
    E1, L1 = invariants(x)
    R = quat_to_rot(x[Q])
    assert abs(E1 - E0) / E0 < CONSERVATION_TOL
    assert np.linalg.norm(L1 - L0) / np.linalg.norm(L0) < CONSERVATION_TOL
    assert np.max(np.abs(R.T @ R - np.eye(3))) < ORTHO_TOL
    assert abs(np.linalg.det(R) - 1) < ORTHO_TOL


def _fly(dt, t_end=1.0):
    v = PAPER
    x = make_state(vehicle=v, w=(0.5, -0.3, 0.2))
    cmd = v.hover_rpm * np.array([1.05, 0.98, 1.02, 0.99])
    n = int(round(t_end / dt))
    for k in range(n):
        x = rk4_step(k * dt, x, cmd, dt, v)
    return x


def test_rk4_is_fourth_order():
    ref = _fly(1e-3 / 16)
    e1 = np.linalg.norm((_fly(4e-3) - ref)[:13])
    e2 = np.linalg.norm((_fly(2e-3) - ref)[:13])
    assert 16 / 1.5 < e1 / e2 < 16 * 1.5, e1 / e2


def test_motor_step_reaches_63_percent_in_one_time_constant():
    v = PAPER
    x = make_state(vehicle=v)
    w0, target = v.hover_rpm, 30_000.0
    plant = Plant(v, dt=1e-3)
    n = int(round(1.0 / v.k_m / 1e-3))
    for k in range(n):
        x = plant.step(k * 1e-3, x, np.full(4, target))
    frac = (x[RPM] - w0) / (target - w0)
    np.testing.assert_allclose(frac, 1 - np.exp(-1), rtol=1e-6)


def test_motor_speed_stays_within_limits():
    v = PAPER
    x = make_state(vehicle=v)
    for k in range(500):
        x = rk4_step(k * 1e-3, x, np.array([1e6, -1e6, 5e4, 0.0]), 1e-3, v)
    assert np.all(x[RPM] <= v.omega_max + 1e-9) and np.all(x[RPM] >= v.omega_min - 1e-9)


def test_external_force_accelerates_as_newton_says():
    v = PAPER
    f = np.array([2.5, 2.0, 1.5])
    dist = Disturbance(force_W=constant_force_window(f, 1.0, 2.0))
    x = make_state(vehicle=v)
    d0 = state_derivative(0.5, x, np.full(4, v.hover_rpm), v, dist)[V]
    d1 = state_derivative(1.5, x, np.full(4, v.hover_rpm), v, dist)[V]
    np.testing.assert_allclose(d0, 0, atol=1e-12)
    np.testing.assert_allclose(d1, f / v.mass, rtol=1e-12)


def test_compiled_and_numpy_backends_agree_on_random_flights():
    """The numba kernel integrates the same equations as rk4_step (independent code paths).

    Tolerance: per RK4 step the two evaluations differ by round-off in the wrench D omega^2
    (gamma_4, numpy's BLAS against scalar sums), in J w and J^-1 (...) (gamma_3) and in the
    quaternion's normalisation, about 20 U relative per state entry (tests/roundoff.py). The
    motors contract (k_m = 10 1/s) and 0.2 s of rigid-body motion at these rates (|w| ~ 2 rad/s)
    grows a perturbation by less than e^{|w| t} = 1.5, so 200 steps stay within
    200 x 20 U x 1.5 = 1.3e-12 relative; measured 6e-16 on every OpenBLAS kernel."""
    rng = np.random.default_rng(3)
    v = PAPER
    dist = Disturbance(force_W=lambda t: np.array([np.sin(7 * t), 0.5, -0.2 * t]),
                       torque_B=lambda t: 1e-3 * np.array([np.cos(5 * t), t, -1.0]))
    fast = Plant(v, 1e-3, dist, backend="numba")
    slow = Plant(v, 1e-3, dist, backend="numpy")
    for trial in range(5):
        q = rng.normal(size=4)
        x = make_state(p=rng.normal(size=3), v=rng.normal(size=3), q=q, w=rng.normal(size=3),
                       rpm=rng.uniform(v.omega_min, v.omega_max, 4))
        xa = xb = x
        t = 0.0
        for k in range(40):
            cmd = rng.uniform(0.0, 1.2 * v.omega_max, 4)   # outside the limits too (Eq. 2 clip)
            xa = fast.advance(t, xa, cmd, 5)
            xb = slow.advance(t, xb, cmd, 5)
            t += 5e-3
        np.testing.assert_allclose(xa, xb, rtol=2e-12, atol=2e-12)


def test_acceleration_is_the_derivative_of_velocity():
    v = PAPER
    dist = Disturbance(force_W=lambda t: np.array([1.0, -2.0, 0.5]))
    plant = Plant(v, 1e-3, dist)
    x = make_state(q=(0.9, 0.2, -0.3, 0.1), rpm=[9000, 12000, 15000, 11000])
    np.testing.assert_allclose(plant.acceleration(0.0, x), plant.derivative(0.0, x, x[RPM])[V],
                               rtol=1e-13, atol=1e-13)


def test_unknown_plant_backend_is_refused():
    with pytest.raises(ValueError, match="backend"):
        Plant(PAPER, 1e-3, backend="fortran")
