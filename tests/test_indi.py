"""``indi``: its increments against the plant, its filter against the ODE it discretises, its
flatness feed-forward against finite differences of the reference, and a short flight.

Tolerances:

* ROUND_OFF: the increments are a few sums and one 4x4 solve (the mixer's condition number
  is below 1e5 for Table 1's vehicle), so each result carries at most 1e5 x 1e-16 relative
  error of its inputs' scale; 1e-9 relative leaves a factor 100.
* The first-order check: the torque of squared speeds is exactly quadratic, so the linear
  prediction with the plant's Jacobian misses exactly J^-1 D_tau (d omega)^2; the bound is
  that term's norm plus the central difference's own error (h^2 |f'''| = 0 for a quadratic,
  so round-off eps |f| / h only).
* Flatness: central differences of step h have error h^2/6 |x'''| ~ 1e-8 relative for the
  Eq. (45) reference's rates (|w'''| < 1e3 rad/s^4) and round-off eps / h ~ 1e-12; 1e-6
  relative to the largest value is 100 times both.
"""
import math

import numpy as np
import pytest

from quadmpc.control.indi import (IndiController, IndiFilter, IndiGains, attitude_accel_nb, filter_update_nb,
                                  filtered_mean_nb, filtered_rate_nb, thrust_increment_nb, torque_increment_nb)
from quadmpc.control.flatness import flat_to_attitude
from quadmpc.control.registry import make_controller
from quadmpc.interfaces import Measurement, run_compiled_step
from quadmpc.plant import Disturbance, RPM, V, W, make_state, state_derivative
from quadmpc.references import AggressiveReference, WaypointReference
from quadmpc.so3 import exp_so3, vee
from quadmpc.vehicle import G, PAPER

ROUND_OFF = 1e-9
E3 = np.array([0.0, 0.0, 1.0])


def _random_world(rng, vehicle=PAPER):
    """A state with a random attitude, rates and motor speeds, a constant force and torque."""
    R = exp_so3(rng.uniform(-0.8, 0.8, 3))
    rpm = vehicle.hover_rpm * rng.uniform(0.8, 1.2, 4)
    x = make_state(p=rng.normal(size=3), v=rng.normal(size=3), R=R, w=rng.uniform(-3, 3, 3) * (1, 1, 0.3), rpm=rpm)
    F, tau = rng.uniform(-2, 2, 3), rng.uniform(-1, 1, 3) * (0.05, 0.05, 0.002)
    return x, R, Disturbance(force_W=lambda t: F, torque_B=lambda t: tau)


def _with_z(R, z):
    """R turned by the smallest rotation that takes its third column to the unit vector ``z``."""
    axis = np.cross(R[:, 2], z)
    s, c = np.linalg.norm(axis), float(R[:, 2] @ z)
    return exp_so3(axis / s * math.atan2(s, c)) @ R if s > 0 else R


@pytest.mark.parametrize("seed", range(5))
def test_the_increments_realise_the_commanded_accelerations_in_the_plant(seed):
    """With the world's true values as the filtered signals, the thrust and torque of the two
    increments, allocated to rotor speeds, give the plant exactly the commanded linear and
    angular accelerations, whatever the external force and torque and the gyroscopic term."""
    rng = np.random.default_rng(seed)
    v = PAPER
    x, R, dist = _random_world(rng)
    dx = state_derivative(0.0, x, x[RPM], v, dist)
    wrench = v.mixer @ x[RPM] ** 2
    a_f, alpha_f = dx[V], dx[W]                                  # perfect accelerometer and gyro derivative
    f_f, tau_f = wrench[3] * R[:, 2], wrench[:3]                 # the rotor speeds' thrust vector and torque
    a_c, alpha_c = rng.normal(scale=3.0, size=3), rng.normal(scale=(10.0, 10.0, 0.5), size=3)
    c = np.array(thrust_increment_nb(tuple(a_c), tuple(a_f), tuple(f_f), v.mass))
    tau_c = np.array(torque_increment_nb(tuple(tau_f), tuple(alpha_f), tuple(alpha_c), v.inertia))
    u_c = np.linalg.solve(v.mixer, np.concatenate([tau_c, [v.mass * np.linalg.norm(c)]]))
    assert np.all(u_c > 0)
    x_c = make_state(p=x[:3], v=x[V], R=_with_z(R, c / np.linalg.norm(c)), w=x[W], rpm=np.sqrt(u_c))
    dx_c = state_derivative(0.0, x_c, x_c[RPM], v, dist)
    np.testing.assert_allclose(dx_c[V], a_c, rtol=0, atol=ROUND_OFF * (np.abs(a_c).max() + G))
    np.testing.assert_allclose(dx_c[W], alpha_c, rtol=0, atol=ROUND_OFF * np.abs(alpha_c).max() * 1e2)


@pytest.mark.parametrize("seed", range(3))
def test_the_torque_increment_is_the_plants_linearisation_to_first_order(seed):
    """alpha_f + (d alpha / d omega) (omega_c - omega), the Jacobian by central differences of
    the plant's state derivative, misses alpha_c by exactly the quadratic remainder of the
    squared speeds: the increment inverts the plant's own control effectiveness."""
    rng = np.random.default_rng(100 + seed)
    v = PAPER
    x, R, dist = _random_world(rng)
    omega = x[RPM].copy()
    alpha_f = state_derivative(0.0, x, omega, v, dist)[W]
    tau_f = (v.mixer @ omega ** 2)[:3]
    alpha_c = alpha_f + rng.normal(scale=(5.0, 5.0, 0.3), size=3)
    tau_c = np.array(torque_increment_nb(tuple(tau_f), tuple(alpha_f), tuple(alpha_c), v.inertia))
    T = float(v.mixer[3] @ omega ** 2)
    d_omega = np.sqrt(np.linalg.solve(v.mixer, np.concatenate([tau_c, [T]]))) - omega
    h = 1.0                                                       # RPM; the map is quadratic in omega
    B = np.empty((3, 4))
    for i in range(4):
        xp, xm = x.copy(), x.copy()
        xp[RPM.start + i] += h
        xm[RPM.start + i] -= h
        B[:, i] = (state_derivative(0.0, xp, xp[RPM], v, dist)[W] - state_derivative(0.0, xm, xm[RPM], v, dist)[W]) / (2 * h)
    predicted = alpha_f + B @ d_omega
    remainder = np.linalg.norm(v.inertia_inv @ v.mixer[:3] @ d_omega ** 2)
    fd_error = 1e-16 * np.abs(alpha_f).max() * 1e3 / h
    assert np.linalg.norm(predicted - alpha_c) <= remainder * (1 + 1e-6) + fd_error
    assert remainder < 0.05 * np.linalg.norm(alpha_c - alpha_f)   # and that remainder is second order


def test_the_filter_is_the_exact_discretisation_of_its_ode():
    """Ad, Bd against a fine RK4 integration of y'' = w_n^2 (u - y) - 2 zeta w_n y' over one
    held step; in steady state the filtered rate of a ramp is its slope and the filtered
    value of a constant is the constant."""
    f_cut, zeta, dt = 25.0, 0.7, 5e-3
    flt = IndiFilter.design(f_cut, zeta, dt)
    wn = 2 * math.pi * f_cut

    def rhs(s, u):
        return np.array([s[1], wn * wn * (u - s[0]) - 2 * zeta * wn * s[1]])

    for s0, u in (((0.3, -2.0), 1.5), ((0.0, 0.0), 1.0)):
        s = np.array(s0, float)
        n = 2000
        hh = dt / n
        for _ in range(n):
            k1 = rhs(s, u)
            k2 = rhs(s + hh / 2 * k1, u)
            k3 = rhs(s + hh / 2 * k2, u)
            k4 = rhs(s + hh * k3, u)
            s = s + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        # RK4's error: (wn hh)^4 / 120 per step of the state's scale, n steps
        np.testing.assert_allclose(flt.Ad @ np.array(s0) + flt.Bd * u, s, rtol=0, atol=1e-9 * (1 + wn))
    ctrl = IndiController(PAPER, IndiGains(f_cut=f_cut, zeta=zeta))
    filt = np.zeros((12, 3))
    for k in range(400):                                         # 2 s, 50 time constants
        filter_update_nb(filt, 0, 3.0 * k * dt, ctrl.filter.Ad, ctrl.filter.Bd)
        filter_update_nb(filt, 1, -0.7, ctrl.filter.Ad, ctrl.filter.Bd)
    assert filtered_rate_nb(filt, 0, dt) == pytest.approx(3.0, rel=1e-9)
    assert filtered_mean_nb(filt, 1) == pytest.approx(-0.7, rel=1e-9)


def _kernel_desired(ctrl, ref, t):
    """The kernel's desired attitude, rates and angular acceleration at ``t`` for a vehicle on
    the reference with every filter at rest on the values the reference implies (no feedback,
    no increment): only the flatness feed-forward remains."""
    s = ref.sample(t)
    flat = flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, PAPER.mass)
    ctrl.reset()
    step = ctrl.compiled_step()
    cs, fs = step.state
    cs.rpm_pred[:] = math.sqrt(flat.thrust / (4 * PAPER.k_f))
    fs.filt[:] = 0.0
    fs.filt[0:3, 0] = flat.w
    fs.filt[3:6, 0] = (PAPER.mixer @ cs.rpm_pred ** 2)[:3]
    fs.filt[6:9, 0] = flat.thrust * flat.R[:, 2]
    fs.filt[9:12, 0] = s.a
    fs.filt[:, 2] = fs.filt[:, 0]
    fs.flags[0] = 1.0
    cmd = run_compiled_step(step, t, Measurement(t, s.p, s.v, s.a, flat.R, flat.w), ref)
    return cmd, flat


def test_the_flatness_feedforward_is_the_derivative_of_the_desired_attitude():
    """On the reference, the kernel's w^d and dw^d are the central differences of its own R^d
    along the reference (Eq. 45's aggressive trajectory), and R^d is the reference's."""
    ref = AggressiveReference()
    ctrl = make_controller("indi", PAPER)
    h = 1e-4
    for t in (1.3, 4.7, 8.2):
        cmd, flat = _kernel_desired(ctrl, ref, t)
        np.testing.assert_allclose(cmd.R_WB_des, flat.R, atol=1e-9)
        (cp, _), (cm, _) = _kernel_desired(ctrl, ref, t + h), _kernel_desired(ctrl, ref, t - h)
        w_fd = vee(cmd.R_WB_des.T @ (cp.R_WB_des - cm.R_WB_des) / (2 * h))
        dw_fd = (cp.w_B_des - cm.w_B_des) / (2 * h)
        np.testing.assert_allclose(cmd.w_B_des, w_fd, rtol=0, atol=1e-6 * max(1.0, np.abs(w_fd).max()))
        np.testing.assert_allclose(cmd.dw_B_des, dw_fd, rtol=0, atol=1e-6 * max(1.0, np.abs(dw_fd).max()) * 1e2)


def test_the_attitude_law_is_zero_on_the_desired_state():
    """alpha_c = dw^d when the vehicle is on its desired attitude and rates."""
    rng = np.random.default_rng(7)
    R = exp_so3(rng.normal(size=3))
    w_d, dw_d = rng.normal(size=3), rng.normal(size=3)
    ctrl = IndiController(PAPER)
    a = attitude_accel_nb(R, tuple(w_d), tuple(R[:, 0]), tuple(R[:, 1]), tuple(R[:, 2]), tuple(w_d), tuple(dw_d),
                          ctrl.params)
    np.testing.assert_allclose(a, dw_d, atol=1e-12)


def test_indi_rejects_a_constant_force_without_a_model_of_it():
    """Hover under a 2 N side force (a fifth of the weight) from the start: the increment on
    the measured acceleration takes it out, so the vehicle holds its position to 1 cm after
    1.5 s (a PD with these gains alone would sit 2 N / (m k_p) = 13 cm off)."""
    from quadmpc.sim import SimConfig, simulate
    ref = WaypointReference([0.0, 5.0], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    F = np.array([2.0, 0.0, 0.0])
    ctrl = make_controller("indi", PAPER)
    res = simulate(PAPER, ctrl, ref, make_state(vehicle=PAPER), SimConfig(t_final=2.0),
                   disturbance=Disturbance(force_W=lambda t: F))
    assert res.status == "ok"
    t = res.log.t
    e = res.log.position() - res.log.reference_position()
    assert np.abs(e[t >= 1.5]).max() < 0.01
    assert 2.0 / (PAPER.mass * ctrl.gains.k_p[0]) > 0.1



def test_rotorpy_gives_a_controller_that_reads_the_acceleration_the_velocitys_difference():
    """RotorPy's state has no acceleration: a controller with ``reads_acceleration`` gets the
    mean acceleration over the last step, (v - v_prev) / dt, which holds every force; the others
    keep the thrust model's value, which holds none but the rotors'."""
    from quadmpc.integrations.rotorpy import measurement_from_rotorpy
    state = {"x": np.zeros(3), "v": np.array([1.0, -2.0, 0.5]), "q": np.array([0.0, 0.0, 0.0, 1.0]),
             "w": np.zeros(3), "rotor_speeds": np.full(4, 1500.0)}
    v_prev, dt = np.array([0.9, -2.0, 0.6]), 0.01
    kin = measurement_from_rotorpy(0.5, state, PAPER, v_prev, dt, kinematic=True)
    np.testing.assert_allclose(kin.a_W, (state["v"] - v_prev) / dt, rtol=1e-12)
    model = measurement_from_rotorpy(0.5, state, PAPER, v_prev, dt)
    rpm = 1500.0 * 60.0 / (2.0 * math.pi)
    np.testing.assert_allclose(model.a_W, [0.0, 0.0, 4 * PAPER.k_f * rpm ** 2 / PAPER.mass - G], rtol=1e-9)
    assert IndiController.reads_acceleration


def test_indi_flies_the_attitude_only_test_with_its_own_attitude_level():
    """Sec. 4.1 (Eq. 44) flown by indi's attitude level: over 1-2 s the attitude error stays
    below 1e-3 rad rms per axis (measured 2026-12-20: 2.1e-4 to 2.6e-4 rad; the increment
    without the rotor torque tau_f, i.e. half the gains, 8e-3 to 1.6e-2 rad; without alpha_f,
    1.5e-2 to 6.9e-2 rad)."""
    from quadmpc.scenarios import SCENARIOS, run_scenario, scenario_controller
    from quadmpc.control.indi import IndiAttitudeOnly
    from quadmpc.sim import SimConfig
    sc = SCENARIOS["attitude"]
    assert isinstance(scenario_controller(sc, "indi", PAPER), IndiAttitudeOnly)
    r = run_scenario(sc, "indi", windows=((1.0, 2.0),), config=SimConfig(t_final=2.0))
    assert r.status == "ok"
    assert np.all(np.sqrt(r.mse["1-2"]) < 1e-3), r.mse
