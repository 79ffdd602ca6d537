"""``robust``: its estimator, its MPC (reference feed-forward, thrust ball), its attitude law, the
paper's tables, other airframes and RotorPy (docs/design/robust.md "The robust controller").

Independent numerics: the filters' covariance against scipy's discrete Riccati solution, the
disturbance estimate against the closed form of the plant's true parameters, the feed-forward
plan against a brute-force least-squares solve of its cost, the coupled QP against DAQP on the
whole coupled problem, the compiled forms against the numpy ones (tests/roundoff.py's model:
O(1)-conditioned chains agree to about 1e-14; RTOL = 1e-9 keeps a wide margin).
"""
import math

import numpy as np
import pytest

from quadmpc.control.estimation import (SCRATCH, EstimatorSettings, StateEstimator, _split_nb, chain_model,
                                        chain_process_noise, estimator_update_nb, steady_state_covariance)
from quadmpc.control.mpc import LinearMPC, MPCSettings, simulate_plan_only
from quadmpc.control.registry import make_controller
from quadmpc.control.robust import (RobustController, RobustSettings, angular_jerk_authority, attitude_bandwidth,
                                    planned_thrust_fraction, robust_mpc_settings, robust_torque_nb, thrust_for,
                                    thrust_nb, tilt_yaw_error, tilt_yaw_error_nb)
from quadmpc.interfaces import Measurement
from quadmpc.metrics import tracking_metrics
from quadmpc.plant import Disturbance, Plant, make_state
from quadmpc.references import Reference, ReferenceSample
from quadmpc.scenarios import SCENARIOS, run_scenario
from quadmpc.sensors import NO_NOISE, TABLE6, Sensor, rng_streams
from quadmpc.so3 import exp_so3, log_so3
from quadmpc.vehicle import G, PAPER, load_vehicle

RTOL = 1e-9
"""Relative agreement of a compiled form with its numpy form (O(1)-conditioned chains, about
1e-14 measured; tests/roundoff.py)."""


# --- the estimator ----------------------------------------------------------------------

def _hover_flight(vehicle, model, force, t_final, noise=TABLE6, seed=3):
    """The estimator (for ``model``) open loop at the speeds that hold ``vehicle`` against
    ``force`` (N, world), the plant flying ``vehicle``; returns the estimator and the history
    of (t, d_hat, eta_hat, p_hat - p)."""
    plant = Plant(vehicle, 1e-3, Disturbance(force_W=lambda t: np.asarray(force, float)))
    sensor = Sensor(noise, rng_streams(seed, 1)[0])
    est = StateEstimator(model, 5e-3)
    # four equal speeds whose thrust holds the weight and the vertical part of the force
    T = vehicle.mass * G - force[2]
    rpm = np.full(4, math.sqrt(T / (4.0 * vehicle.k_f)))
    x = make_state(p=(0, 0, 5), rpm=rpm, vehicle=vehicle)
    hist = []
    for k in range(int(round(t_final / 5e-3))):
        t = k * 5e-3
        meas = sensor.measure(t, x, plant.acceleration(t, x))
        rpm_model = rpm   # the motor model predicts the commanded speeds exactly (held)
        est.update(t, meas, rpm_model)
        s = est.state
        hist.append((t, s.d.copy(), float(s.eta[0]), s.p - x[:3]))
        x = plant.advance(t, x, rpm, 5)
    return est, hist


def test_disturbance_estimate_is_the_closed_form_of_the_true_force_and_mass_error():
    """A constant force and a mass and thrust-coefficient error, estimated from measured
    kinematics (Table 6's noise): d = a_true - u_model, with a_true = (kappa T_model z_b + f) / m_true
    - g z_w (kappa = k_f_true / k_f_model) and u_model = T_model z_b / m_model - g z_w."""
    true = PAPER.with_(mass=PAPER.mass * 1.08, k_f=PAPER.k_f * 0.96)
    force = np.array([1.2, -0.8, 0.5])
    est, hist = _hover_flight(true, PAPER, force, t_final=4.0)
    # the closed form, from the true parameters only: level, at the speeds that carry
    # T = m_true g - f_z; the model believes their thrust is T k_f_model / k_f_true
    e3 = np.array([0.0, 0.0, 1.0])
    T = true.mass * G - force[2]
    T_model = T * PAPER.k_f / true.k_f
    a_true = (T * e3 + force) / true.mass - G * e3
    u_model = T_model / PAPER.mass * e3 - G * e3
    d_true = a_true - u_model
    d = np.array([h[1] for h in hist if h[0] >= 2.0])
    # the estimate's error: its own noise (steady-state sd sqrt(P_dd)) and the attitude
    # estimate's error seen through the thrust (g sqrt(P_theta)), slow, so not averaged away;
    # 3 sd of each bound the mean over the last 2 s
    tol = 3.0 * (G * math.sqrt(est.state.P_r[0, 0]) + math.sqrt(est.state.P_t[2, 2]))
    assert tol < 0.1   # against |d_true| = 1.5 m/s^2 (the mass error alone is 0.8 of it)
    np.testing.assert_allclose(d.mean(axis=0), d_true, atol=tol)
    assert np.linalg.norm(d_true) > 0.5   # not a trivial case


def test_filter_covariance_converges_to_the_riccati_solution():
    """The covariance the filters propagate does not depend on the data: after 2 s at 200 Hz
    the prior covariance of each is the steady-state solution of the discrete Riccati
    equation (scipy), translation measured in p, v, a and rotation in theta, w."""
    est, _ = _hover_flight(PAPER, PAPER, np.zeros(3), t_final=2.0)
    k, s = est.params, est.state
    prior_t = k.F @ s.P_t @ k.F.T + k.Q_t
    prior_r = k.F @ s.P_r @ k.F.T + k.Q_r
    st = EstimatorSettings()
    var = st.variances()
    dare_t = steady_state_covariance(5e-3, st.accel_process, st.disturbance_process, var[:3])
    dare_r = steady_state_covariance(5e-3, st.rate_process, st.torque_process, var[3:])
    np.testing.assert_allclose(prior_t, dare_t, rtol=1e-6, atol=1e-6 * np.abs(dare_t).max())
    np.testing.assert_allclose(prior_r, dare_r, rtol=1e-6, atol=1e-6 * np.abs(dare_r).max())


def test_process_noise_is_the_integral_of_the_continuous_model():
    """chain_process_noise against a numerical quadrature of int e^{A s} W e^{A' s} ds."""
    dt, qa, qd = 7e-3, 0.3, 11.0
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0.0]])
    W = np.diag([0.0, qa, qd])
    s = np.linspace(0, dt, 2001)
    vals = []
    for si in s:
        E = np.eye(3) + A * si + A @ A * si * si / 2.0
        vals.append(E @ W @ E.T)
    Q_num = np.trapezoid(np.array(vals), s, axis=0)
    np.testing.assert_allclose(chain_process_noise(dt, qa, qd), Q_num, rtol=1e-6)
    np.testing.assert_allclose(chain_model(dt), np.eye(3) + A * dt + A @ A * dt * dt / 2.0)


def test_filtered_estimates_are_closer_than_the_raw_measurements():
    """Table 6's noise: the filters' position, velocity and attitude errors are well below the
    measurements' (uniform, sd A / sqrt 3)."""
    from quadmpc.so3 import quat_to_rot
    r = run_scenario("aggressive-disturbed", "proposed", seed=1)
    log = r.log
    est = StateEstimator(PAPER, 5e-3)
    e_p, e_v, e_R = [], [], []
    for k in range(len(log)):
        m = Measurement(log.t[k], log[["x_meas", "y_meas", "z_meas"]][k], log[["vx_meas", "vy_meas", "vz_meas"]][k],
                        log[["ax_meas", "ay_meas", "az_meas"]][k], _euler_rot(log[["roll_meas", "pitch_meas",
                                                                                    "yaw_meas"]][k]),
                        log[["wx_meas", "wy_meas", "wz_meas"]][k])
        est.update(log.t[k], m, log[["motor1_rpm", "motor2_rpm", "motor3_rpm", "motor4_rpm"]][k])
        if log.t[k] >= 2.0:
            s = est.state
            e_p.append(s.p - log.position()[k])
            e_v.append(s.v - log[["vx", "vy", "vz"]][k])
            e_R.append(log_so3(quat_to_rot(log[["qw", "qx", "qy", "qz"]][k]).T @ s.R))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    assert rms(e_p) < 0.2 * TABLE6.position / math.sqrt(3), rms(e_p)
    assert rms(e_v) < 0.7 * TABLE6.velocity / math.sqrt(3), rms(e_v)
    assert rms(e_R) < 0.2 * TABLE6.attitude / math.sqrt(3), rms(e_R)


def _euler_rot(e):
    from quadmpc.so3 import euler_zxy_to_rot
    return euler_zxy_to_rot(*e)


def test_compiled_estimator_equals_the_numpy_one():
    true = PAPER.with_(mass=PAPER.mass * 1.05)
    plant = Plant(true, 1e-3, Disturbance(force_W=lambda t: np.array([0.5, 0.2, -0.3]) * (t > 0.3)))
    sensor = Sensor(TABLE6, rng_streams(5, 1)[0])
    a, b = StateEstimator(PAPER, 5e-3), StateEstimator(PAPER, 5e-3)
    x = make_state(p=(0, 0, 1), vehicle=true)
    rng = np.random.default_rng(2)
    for k in range(300):
        t = k * 5e-3
        rpm = true.hover_rpm * (1.0 + 0.05 * rng.standard_normal(4))
        meas = sensor.measure(t, x, plant.acceleration(t, x))
        valid = np.ones(5)
        if k % 37 == 5:   # a channel that did not arrive is skipped by both
            valid[k % 5] = 0.0
        a.update(t, Measurement(t, meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B, valid.astype(bool)), rpm)
        estimator_update_nb(t, meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B, valid, rpm, b.params, b.state)
        x = plant.advance(t, x, rpm, 5)
    for name, u, v in zip(a.state._fields, a.state, b.state):
        if name in SCRATCH:        # the compiled update's scratch, not a state
            continue
        scale = max(1.0, float(np.max(np.abs(u))))
        np.testing.assert_allclose(v, u, rtol=RTOL, atol=RTOL * scale, err_msg=name)


def test_an_update_at_the_same_time_is_skipped():
    est = StateEstimator(PAPER, 5e-3)
    m = Measurement(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
    rpm = np.full(4, PAPER.hover_rpm)
    est.update(0.0, m, rpm)
    est.update(0.005, Measurement(0.005, np.ones(3), np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)), rpm)
    before = [a.copy() for a in est.state]
    est.update(0.005, Measurement(0.005, 5 * np.ones(3), np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)), rpm)
    for u, v in zip(before, est.state):
        np.testing.assert_array_equal(u, v)


def test_thrust_scale_is_learnt_while_the_thrust_varies():
    """A mass error alone (no force), a climbing and descending flight: the split filter finds
    eta = k_f_true m_model / (k_f_model m_true) - 1, the share of d that grows with the thrust."""
    true = PAPER.with_(mass=PAPER.mass * 1.1)
    plant = Plant(true, 1e-3)
    sensor = Sensor(NO_NOISE, rng_streams(0, 1)[0])
    est = StateEstimator(PAPER, 5e-3)
    x = make_state(p=(0, 0, 5), vehicle=true)
    for k in range(int(6.0 / 5e-3)):
        t = k * 5e-3
        T = true.mass * (G + 6.0 * math.sin(2.0 * t))   # the commanded thrust swings by +-60 %
        cmd = np.full(4, math.sqrt(T / (4.0 * true.k_f)))
        # the controller's motor model predicts the speeds the (lagging) motors really have
        est.update(t, sensor.measure(t, x, plant.acceleration(t, x)), x[13:17])
        x = plant.advance(t, x, cmd, 5)
    eta_true = 1.0 / 1.1 - 1.0
    assert est.state.eta[0] == pytest.approx(eta_true, abs=0.005)   # measured -0.0894 after 6 s
    np.testing.assert_allclose(est.state.b, 0.0, atol=0.05)


def _start_transient(steps=80):
    """(d, u_T) of a start 20 % heavier than the model, as robust's first 0.4 s see them: the fast
    estimate d settling to -1.9 m/s^2 while the controller raises the thrust by 10 %."""
    k = np.arange(1, steps + 1)
    d = -1.9 * (1.0 - np.exp(-k / 4.0))
    return d, G * (1.0 + 0.1 * (1.0 - np.exp(-k / 6.0)))


def _started_estimator():
    est = StateEstimator(PAPER, 5e-3)
    est.update(0.0, Measurement(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)),
               np.full(4, PAPER.hover_rpm))
    return est


def test_the_split_at_its_bound_is_the_constrained_least_squares_estimate():
    """Where the update leaves |eta| <= scale_limit, (eta, b) is the point of the bound closest to
    the unconstrained posterior in the metric of its covariance P^-1: recomputed here as one batch
    Kalman update of the three rows and the KKT system of that projection, both by linear solves."""
    est = _started_estimator()
    s, k = est.state, est.params
    projected = 0
    for d, uT in zip(*_start_transient(40)):
        x0, P0 = np.concatenate([s.eta, s.b]), s.P_s + np.diag(k.split_q)
        s.d[:] = [0.0, 0.0, d]
        u_T = np.array([0.05 * d, -0.02 * d, uT])    # a little thrust on every axis
        est._split(u_T)
        H = np.hstack([u_T[:, None], np.eye(3)])      # d = eta u_T + b, one row per axis
        S = H @ P0 @ H.T + k.split_r * np.eye(3)
        K = np.linalg.solve(S, H @ P0).T
        x = x0 + K @ (s.d - H @ x0)
        P = P0 - K @ H @ P0
        if abs(x[0]) > k.scale_limit:
            projected += 1
            e0 = np.eye(4)[0]
            Pinv = np.linalg.inv(P)
            kkt = np.block([[Pinv, e0[:, None]], [e0[None, :], np.zeros((1, 1))]])
            x = np.linalg.solve(kkt, np.concatenate([Pinv @ x, [np.sign(x[0]) * k.scale_limit]]))[:4]
        np.testing.assert_allclose(np.concatenate([s.eta, s.b]), x, rtol=RTOL, atol=RTOL * max(1.0, np.abs(x).max()))
    assert projected >= 5   # the bound was active (measured: from the 3rd step on)


def test_the_external_acceleration_stays_what_d_leaves_when_eta_is_at_its_bound():
    """At the start of a flight 20 % heavier than the model eta reaches its bound; b = d - eta u_T
    then stays within |d| + scale_limit u_T of zero (clipping eta alone took b to 154 m/s^2 while
    |d| < 1.9), and the compiled split is the numpy one."""
    est, other = _started_estimator(), _started_estimator()
    s, k = est.state, est.params
    d_seq, u_seq = _start_transient()
    for d, uT in zip(d_seq, u_seq):
        for st in (s, other.state):
            st.d[:] = [0.0, 0.0, d]
        est._split(np.array([0.0, 0.0, uT]))
        _split_nb((0.0, 0.0, uT), other.params, other.state)
        assert abs(s.b[2]) <= abs(d) + k.scale_limit * uT
        for name in ("eta", "b", "P_s"):
            u, v = getattr(s, name), getattr(other.state, name)
            np.testing.assert_allclose(v, u, rtol=RTOL, atol=RTOL * max(1.0, float(np.abs(u).max())), err_msg=name)
    assert s.eta[0] == pytest.approx(-k.scale_limit, abs=1e-3)   # the bound was reached
    assert abs(s.eta[0] * u_seq[-1] + s.b[2] - d_seq[-1]) < 1e-3  # and d is explained


# --- the feed-forward MPC ------------------------------------------------------------------

class _Polynomial(Reference):
    """p(t) = sum_k c_k t^k / k! (up to k = 5): with constant snap (k <= 4) a trajectory of the
    MPC's own model, which the feed-forward cost's plan can follow exactly."""

    duration = 6.0

    def __init__(self, c):
        self.c = [np.asarray(x, float) for x in c]

    def _d(self, t, nu):
        out = np.zeros(3)
        for k in range(nu, len(self.c)):
            out = out + self.c[k] * t ** (k - nu) / math.factorial(k - nu)
        return out

    def sample(self, t):
        return ReferenceSample(float(t), *(self._d(t, nu) for nu in range(5)), 0.0, 0.0, 0.0)

    def positions(self, ts):
        return np.array([self._d(t, 0) for t in np.atleast_1d(ts)])

    def yaws(self, ts):
        return np.zeros(np.atleast_1d(ts).shape)


POLY = _Polynomial([(0, 0, 1), (1.0, -0.5, 0.2), (0.4, 0.6, -0.1), (0.1, -0.2, 0.05), (-0.2, 0.25, 0.1)])
QUINTIC = _Polynomial([(0, 0, 1), (1.0, -0.5, 0.2), (0.4, 0.6, -0.1), (0.1, -0.2, 0.05), (-0.2, 0.25, 0.1),
                       (0.15, -0.1, 0.05)])


def test_feed_forward_floor_on_a_feasible_polynomial_is_round_off():
    """The reference is a trajectory of the MPC's model (constant snap), started on: the
    feed-forward cost plans it exactly, the floor is round-off."""
    windows = ((0, 3), (3, 6))
    out = _plan_only_from_state(LinearMPC(PAPER, robust_mpc_settings(PAPER)), POLY, 6.0)
    ours = tracking_metrics(out.ts, out.positions, POLY.positions(out.ts), windows).mse
    for w in ours:
        assert np.all(ours[w] < 1e-18), (w, ours[w])          # 1e-9 m rms: round-off of 10 m paths


def test_feed_forward_floor_is_far_below_eq15s_on_a_quintic():
    """A quintic (snap changing at a constant crackle, 4 m/s^2 at most): the mean snap per interval
    leaves only the model's O(Ts^5 crackle) mismatch, far below what Eq. (15) with Table 2's
    weights smooths away (measured: feed-forward 4e-16 and 5e-21 m^2 on x over 0-3 and 3-6 s, Table 2
    4e-9 and 5e-9)."""
    windows = ((0, 3), (3, 6))
    ff = _plan_only_from_state(LinearMPC(PAPER, robust_mpc_settings(PAPER)), QUINTIC, 6.0)
    t2 = _plan_only_from_state(LinearMPC(PAPER, MPCSettings()), QUINTIC, 6.0)
    ours = tracking_metrics(ff.ts, ff.positions, QUINTIC.positions(ff.ts), windows).mse
    theirs = tracking_metrics(t2.ts, t2.positions, QUINTIC.positions(t2.ts), windows).mse
    for w in ours:
        assert np.all(ours[w] < 1e-10), (w, ours[w])
        assert np.all(ours[w] < 1e-3 * theirs[w]), (w, ours[w], theirs[w])


def _plan_only_from_state(mpc, ref, t_final):
    """simulate_plan_only from the reference's state at 0 (p, v, a, j) and snap, not from rest:
    as a plan that had followed the reference so far would leave the MPC (u(k-1) the reference's)."""
    from quadmpc.control.mpc.constraints import motor_inputs_for_thrust
    from quadmpc.control.mpc.plan_only import PlanOnlyResult
    Ts, N = mpc.settings.Ts, mpc.settings.N
    s0 = ref.sample(0.0)
    x = np.stack([s0.p, s0.v, s0.a, s0.j], axis=1)
    mpc.reset()
    mpc._u_prev = s0.s.copy()        # the snap applied before t = 0 was the reference's
    if mpc.settings.cost == "reference":
        mpc._u_ref_prev = s0.s.copy()
    ts_all, pos_all = [], []
    for k in range(int(round(t_final / Ts))):
        t = k * Ts
        rpm, rate = motor_inputs_for_thrust(mpc.vehicle, x[:, 2], x[:, 3])
        D = ref.sample_many(t + np.arange(N + 1) * Ts)[0] if mpc.settings.cost == "reference" else None
        plan = mpc.solve(t, x[:, 0], x[:, 1], x[:, 2], x[:, 3], ref.positions(t + Ts * np.arange(1, N + 1)), rpm,
                         rate, ref_derivatives=D)
        ts = t + np.arange(10) * Ts / 10
        ts_all.append(ts)
        pos_all.append(plan.evaluate(ts)[0])
        x = x @ mpc.A.T + plan.first_snap[:, None] * mpc.B[:, 0]
    return PlanOnlyResult(np.concatenate(ts_all), np.concatenate(pos_all), {})


def test_feed_forward_plan_is_the_least_squares_minimiser_of_its_cost():
    """The unconstrained plan against a brute-force solve: the cost written out as a stacked
    least-squares problem and solved by numpy's lstsq (independent of LinearMPC's matrices)."""
    st = MPCSettings(cost="reference", g1=20.0, w_vel=3.0, w_acc=0.5, w_jerk=0.02, w_snap=1e-4, g2_first=1e-3,
                     g2=5e-4, terminal="g1", g1_terminal=200.0, N=12, shortcut=True)
    mpc = LinearMPC(PAPER, st)
    N, Ts = st.N, st.Ts
    t0 = 0.4
    D = POLY.sample_many(t0 + Ts * np.arange(N + 1))[0] * 1.0
    D[:4] += 0.01 * np.random.default_rng(0).standard_normal((4, N + 1, 3))   # not the model's: a real optimum
    x0 = np.array([[0.1, 0.9, 0.3, 0.0], [-0.2, -0.4, 0.5, 0.1], [1.1, 0.2, -0.2, 0.0]])
    plan = mpc.solve(t0, *x0.T, D[0, 1:], np.full(4, PAPER.hover_rpm), np.zeros(4), ref_derivatives=D)
    A, B = mpc.A, mpc.B[:, 0]
    w_stage = np.array([st.g1, st.w_vel, st.w_acc, st.w_jerk])
    w_last = w_stage.copy()
    w_last[0] = st.g1_terminal
    for i in range(3):
        rows, rhs = [], []
        # x_{k+1} as an affine function of U: X = P U + M x0, built by propagation
        Phi, c = np.zeros((4, N)), x0[i].copy()
        u_ref = (D[3, 1:, i] - D[3, :-1, i]) / Ts
        for k in range(N):
            Phi = A @ Phi
            Phi[:, k] += B
            c = A @ c
            w = w_last if k == N - 1 else w_stage
            r = D[:4, k + 1, i]
            rows.append(np.sqrt(w)[:, None] * Phi)
            rhs.append(np.sqrt(w) * (r - c))
        rows.append(np.sqrt(st.w_snap) * np.eye(N))
        rhs.append(np.sqrt(st.w_snap) * u_ref)
        g2 = np.full(N, st.g2)
        g2[0] = st.g2_first
        S = np.eye(N) - np.eye(N, k=-1)
        du_ref = S @ u_ref
        du_ref[0] = 0.0   # the first solve: u(k-1) = 0 against u_ref(k-1) = u_ref(k), so row 0 is u(k)
        rows.append(np.sqrt(g2)[:, None] * S)
        rhs.append(np.sqrt(g2) * du_ref)
        U, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
        np.testing.assert_allclose(plan.snaps[:, i], U, rtol=1e-7, atol=1e-7 * np.abs(U).max())


def test_reference_cost_is_off_by_default():
    """proposed, proposed-tuned, proposed-dob keep Eq. (15): the default settings use the
    increment cost, and the feed-forward cost's inputs change nothing there."""
    st = MPCSettings()
    assert st.cost == "increment" and st.box == "fixed"
    a, b = LinearMPC(PAPER, st), LinearMPC(PAPER, st)
    x = np.array([[0.1, 0.2, 0.0, 0.0], [0.0, 0.1, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    ref = POLY.positions(0.05 * np.arange(1, 51))
    D = POLY.sample_many(0.05 * np.arange(51))[0]
    pa = a.solve(0.0, *x.T, ref, np.full(4, PAPER.hover_rpm), np.zeros(4))
    pb = b.solve(0.0, *x.T, ref, np.full(4, PAPER.hover_rpm), np.zeros(4), ref_derivatives=D)
    np.testing.assert_array_equal(pa.snaps, pb.snaps)


def test_reference_cost_needs_the_derivatives():
    mpc = LinearMPC(PAPER, robust_mpc_settings(PAPER))
    N = mpc.settings.N
    x = np.zeros((3, 4))
    with pytest.raises(ValueError, match="ref_derivatives"):
        mpc.solve(0.0, *x.T, np.zeros((N, 3)), np.full(4, PAPER.hover_rpm), np.zeros(4))
    with pytest.raises(ValueError, match="ref_derivatives: expected shape"):
        mpc.solve(0.0, *x.T, np.zeros((N, 3)), np.full(4, PAPER.hover_rpm), np.zeros(4),
                  ref_derivatives=np.zeros((5, N, 3)))
    bad = np.zeros((5, N + 1, 3))
    bad[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="ref_derivatives: must be finite"):
        mpc.solve(0.0, *x.T, np.zeros((N, 3)), np.full(4, PAPER.hover_rpm), np.zeros(4), ref_derivatives=bad)


def _acrobatic_solve():
    """An MPC of robust's at the acrobatic loop's approach to its bottom (the thrust ball binds)."""
    sc = SCENARIOS["acrobatic"]
    mpc = LinearMPC(PAPER, robust_mpc_settings(PAPER, overrides=sc.mpc_overrides))
    ref = sc.make_reference()
    N, Ts = mpc.settings.N, mpc.settings.Ts
    t = 1.2
    D = ref.sample_many(t + Ts * np.arange(N + 1))[0]
    x = np.stack([D[0, 0], D[1, 0], D[2, 0], D[3, 0]], axis=1)
    return mpc, t, x, D


def test_thrust_ball_plan_stays_in_the_ball_and_is_the_coupled_optimum():
    """Where the per-axis plan leaves the ball, the plan is the coupled QP's solution: it meets
    every half-space, and it equals DAQP's solution of the whole coupled problem (every per-axis
    row and every half-space at once, not the two-step of LinearMPC)."""
    import daqp

    from quadmpc.control.mpc._kernel import qp_axis
    from quadmpc.control.mpc.ball import half_space_rows, predicted_directions, thrust_rate_rows
    mpc, t, x, D = _acrobatic_solve()
    st = mpc.settings
    rpm, rate = np.full(4, PAPER.hover_rpm * 1.6), np.zeros(4)
    plan = mpc.solve(t, *x.T, D[0, 1:], rpm, rate, ref_derivatives=D)
    assert plan.status == "solved"
    Tm = st.thrust_fraction * PAPER.thrust_max / PAPER.mass
    c = plan.states()[1:, :, 2] + [0, 0, G]
    dirs = predicted_directions(D[0, 1:], None, st.Ts, G, np.zeros(3))
    assert np.all(np.sum(dirs * c, axis=1) <= Tm * (1 + 1e-7))
    # the same problem in one coupled QP
    mpc.reset()
    vec, u_prev, _ = mpc._cost_inputs(D[0, 1:], D)   # the first solve's d
    from quadmpc.control.mpc.constraints import snap_bound
    S, _, _ = snap_bound(PAPER, rpm, rate)
    lo, hi, S_stage = mpc.stage_bounds(D[0, 1:], S)
    N, n_rows = st.N, mpc.constraint_matrix.shape[0]
    q, l, u = np.empty((3, N)), np.empty((3, n_rows)), np.empty((3, n_rows))
    for i in range(3):
        qp_axis(i, x, vec, u_prev, mpc._q_ref, mpc._q_x, mpc._q_u, mpc._Ma, lo, hi, S_stage, q[i], l[i], u[i],
                mpc._Mj, mpc._no_jerk)
    A, b = half_space_rows(dirs, mpc._Pa, mpc._Ma, x, G, np.zeros(3), Tm)
    _, mags = predicted_directions(D[0, 1:], None, st.Ts, G, np.zeros(3), magnitudes=True)
    Aj, lj, uj = thrust_rate_rows(dirs, mags, mpc._Pj, mpc._Mj, x, PAPER, st.thrust_rate_share)
    H3 = np.kron(np.eye(3), mpc.hessian)
    C = np.kron(np.eye(3), mpc.constraint_matrix)
    Afull = np.vstack([C, A, Aj])
    up = np.concatenate([u.ravel(), b, uj])
    low = np.concatenate([l.ravel(), np.full(len(b), -1e30), lj])
    U, _, flag, _ = daqp.solve(H3, q.ravel(), Afull, np.minimum(up, 1e30), np.maximum(low, -1e30))
    assert flag == 1
    np.testing.assert_allclose(plan.snaps, np.asarray(U).reshape(3, N).T, rtol=1e-6, atol=1e-6 * np.abs(U).max())


def test_compiled_check_of_the_coupled_rows_agrees_with_the_rows():
    """coupled_violation_nb (no rows built) against the rows of half_space_rows and
    thrust_rate_rows evaluated on the same plans, near and far from their bounds."""
    from quadmpc.control.mpc._kernel import propagate
    from quadmpc.control.mpc.ball import (coupled_violation_nb, half_space_rows, predicted_directions,
                                          thrust_rate_rows, tilt_rows, violates)
    rng = np.random.default_rng(4)
    seen = set()
    for name, times in (("lemniscate", (0.5, 3.0, 7.0)), ("acrobatic", (0.3, 1.2))):
        sc = SCENARIOS[name]   # upright with the tilt rows, and inverted at the loop's bottom
        mpc = LinearMPC(PAPER, robust_mpc_settings(PAPER, overrides=sc.mpc_overrides))
        traj = sc.make_reference()
        st = mpc.settings
        Tm = st.thrust_fraction * PAPER.thrust_max / PAPER.mass
        tilted = not st.inverted
        tan_tilt = math.tan(math.radians(st.max_tilt)) if tilted else 0.0
        for t in times:
            D = traj.sample_many(t + st.Ts * np.arange(st.N + 1))[0]
            x = np.stack([D[0, 0], D[1, 0], D[2, 0], D[3, 0]], axis=1)
            ref = D[0, 1:]
            dirs, mags = predicted_directions(ref, None, st.Ts, G, np.zeros(3), magnitudes=True)
            A, b = half_space_rows(dirs, mpc._Pa, mpc._Ma, x, G, np.zeros(3), Tm)
            Aj, lj, uj = thrust_rate_rows(dirs, mags, mpc._Pj, mpc._Mj, x, PAPER, st.thrust_rate_share)
            rows, up, low = [A, Aj], [b, uj], [np.full(len(b), -np.inf), lj]
            if tilted and st.max_tilt < 90.0:
                At, bt = tilt_rows(ref, None, st.Ts, G, np.zeros(3), mpc._Pa, mpc._Ma, x, tan_tilt)
                rows, up, low = rows + [At], up + [bt], low + [np.full(len(bt), -np.inf)]
            u_ref = (D[3, 1:] - D[3, :-1]) / st.Ts
            for scale in (0.0, 0.01, 0.1, 1.0, 10.0):
                for _ in range(8):
                    snaps = u_ref + scale * max(np.abs(u_ref).max(), 1.0) * rng.standard_normal(u_ref.shape)
                    states = np.empty((st.N + 1, 3, 4))
                    propagate(x, snaps, mpc.A, mpc._B_flat, states)
                    want = violates(np.vstack(rows), np.concatenate(up), snaps, Tm, np.concatenate(low))
                    got = coupled_violation_nb(states, ref, mpc._no_states, False, st.Ts, G, np.zeros(3), Tm,
                                               st.thrust_rate_share, PAPER.k_f, PAPER.mass, PAPER.k_m,
                                               PAPER.omega_min, PAPER.omega_max, tan_tilt, tilted and st.max_tilt < 90,
                                               1e-9 * Tm)
                    assert got == want, (name, t, scale)
                    seen.add(want)
    assert seen == {True, False}


def test_staged_snap_box_kernel_equals_the_numpy_form():
    from quadmpc.control.mpc._kernel import staged_limits
    from quadmpc.control.mpc.constraints import staged_snap_bounds
    rng = np.random.default_rng(8)
    N = 50
    c = np.abs(rng.normal(0, 10, (N, 3)))
    c[:, 2] += 5.0
    prev = rng.normal(0, 3, (N + 1, 3, 4))
    out = np.empty((N, 3))
    rot = 0.25 * 1559.0
    staged_limits(c, prev, True, G, PAPER.k_f, PAPER.mass, PAPER.k_m, PAPER.omega_min, PAPER.omega_max, rot, out)
    idx = np.minimum(np.arange(N) + 2, N)
    pc = prev[idx, :, 2] + [0, 0, G]
    rate = np.sum(pc * prev[idx, :, 3], axis=1) / np.linalg.norm(pc, axis=1)
    n = np.linalg.norm(c, axis=1)
    S = staged_snap_bounds(PAPER, n, rate)
    d = c / n[:, None]
    want = S[:, None] * d + n[:, None] * rot * np.sqrt(np.clip(1 - d * d, 0, 1))
    np.testing.assert_allclose(out, want, rtol=RTOL)


# --- reference shaping ------------------------------------------------------------------------

def _shaped(shaper, ref, t_final, vehicle_state=None):
    """The shaper's trajectory over [0, t_final]: the first sample of each shaped window, and the
    raw windows' first samples (times, shaped (n, 5, 3), raw (n, 5, 3)); ``vehicle_state`` (3, 2)
    is handed to every plan (the catch-up's comparison)."""
    from quadmpc.control.robust import _derivatives
    st = shaper.mpc.settings
    ts, out, raw = [], [], []
    for k in range(int(round(t_final / st.Ts)) + 1):
        t = k * st.Ts
        D = _derivatives(ref, t + st.Ts * np.arange(st.N + 1))
        ts.append(t)
        out.append(shaper.shape(t, D, vehicle_state=vehicle_state)[:, 0])
        raw.append(D[:, 0])
    return np.array(ts), np.array(out), np.array(raw)


def test_the_shaper_passes_a_reference_it_can_fly_unchanged():
    """A reference of the MPC's own model (constant snap, well inside the thrust ball): the shaper
    starts on it at once and its trajectory is the reference to round-off, position through
    jerk. Bound: the plan is a Cholesky solve, relative error about cond(H) u (backward
    stable); 10 cond(H) u = 3.8e-8 for the shaper's H (cond 3.4e7; measured 4e-10 on the jerk,
    3e-13 on the position)."""
    from roundoff import U
    from quadmpc.control.mpc.shaping import ReferenceShaper
    from quadmpc.control.robust import shaping_mpc_settings
    shaper = ReferenceShaper(PAPER, shaping_mpc_settings(PAPER))
    ts, out, raw = _shaped(shaper, POLY, 4.5)
    assert shaper.engaged_at == 0.0
    bound = 10.0 * np.linalg.cond(shaper.mpc.hessian) * U
    for k in range(4):
        err = np.max(np.abs(out[:, k] - raw[:, k])) / np.max(np.abs(raw[:, k]))
        assert err < bound, ("pvaj"[k], err, bound)


def test_the_shaper_flies_the_acrobatic_loop_within_the_thrust_ball_far_below_the_trackers_floor():
    """Eq. (47): the loop's bottom needs 67 m/s^2 of thrust acceleration against T_max / m = 64.7.
    The shaper starts at the first plan where the reference's own thrust acceleration is inside
    the ball (computed here from the reference), stays inside it, and its 4-8 s MSE is below
    Table 5's and a tenth of the tracking MPC's own plan-only floor (measured [8.1e-5, 0, 1.0e-4]
    against [2.1e-3, 0, 3.5e-3] m^2)."""
    from quadmpc.control.mpc.shaping import ReferenceShaper
    from quadmpc.control.robust import shaping_mpc_settings
    sc = SCENARIOS["acrobatic"]
    ref = sc.make_reference()
    st = shaping_mpc_settings(PAPER, RobustSettings(), sc.mpc_overrides)
    Tm = st.thrust_fraction * PAPER.thrust_max / PAPER.mass
    shaper = ReferenceShaper(PAPER, st)
    ts, out, raw = _shaped(shaper, ref, 8.0)
    c_ref = np.linalg.norm(raw[:, 2] + [0.0, 0.0, G], axis=1)
    assert c_ref.max() > Tm
    first = ts[np.argmax(c_ref <= Tm)]
    assert first > 0.0 and shaper.engaged_at == first
    on = ts >= first
    assert np.all(np.linalg.norm(out[on, 2] + [0.0, 0.0, G], axis=1) <= Tm)
    np.testing.assert_array_equal(out[~on], raw[~on])   # the reference as it is before
    m = (ts >= 4.0 - 1e-9) & (ts <= 8.0 + 1e-9)
    shaped = np.mean((out[m, 0] - raw[m, 0]) ** 2, axis=0)
    floor = simulate_plan_only(LinearMPC(PAPER, robust_mpc_settings(PAPER, overrides=sc.mpc_overrides)), ref, 8.0,
                               p0=np.array(sc.p0, float))
    floor = tracking_metrics(floor.ts, floor.positions, ref.positions(floor.ts), ((4, 8),)).mse["4-8"]
    paper = sc.paper["proposed"]["4-8"]
    for i in (0, 2):
        assert shaped[i] <= paper[i] and shaped[i] <= 0.1 * floor[i], ("xyz"[i], shaped[i], paper[i], floor[i])
    assert shaped[1] < 1e-20


def test_the_shaper_starts_again_when_plans_are_not_one_step_apart():
    from quadmpc.control.mpc.shaping import ReferenceShaper
    from quadmpc.control.robust import _derivatives, shaping_mpc_settings
    shaper = ReferenceShaper(PAPER, shaping_mpc_settings(PAPER))
    st = shaper.mpc.settings
    for t in (1.0, 1.0 + st.Ts, 1.0 + 3 * st.Ts):
        shaper.shape(t, _derivatives(POLY, t + st.Ts * np.arange(st.N + 1)))
    assert shaper.engaged_at == 1.0 + 3 * st.Ts
    shaper.reset()
    assert shaper.engaged_at is None


# --- the attitude law and the thrust ----------------------------------------------------------

def test_tilt_and_heading_split_of_the_attitude_error():
    rng = np.random.default_rng(1)
    for _ in range(20):   # small errors: xi = log(R_e) to second order
        R = exp_so3(rng.normal(0, 1, 3))
        e = rng.normal(0, 1e-3, 3)
        xi, th = tilt_yaw_error(R, R @ exp_so3(e), 1.0)
        # log(R_tilt R_yaw) = tilt + yaw + [tilt, yaw] / 2 + ...: they differ at second order
        np.testing.assert_allclose(xi, e, atol=float(e @ e))
    R = exp_so3([0.3, -0.2, 1.0])
    xi, _ = tilt_yaw_error(R, R @ exp_so3([0, 0, 0.5]), 0.3)      # a pure heading error
    np.testing.assert_allclose(xi, [0, 0, 0.15], atol=1e-12)
    axis = np.array([0.6, 0.8, 0.0])
    xi, th = tilt_yaw_error(R, R @ exp_so3(0.7 * axis), 0.3)      # a pure tilt about a body axis in the xy plane
    np.testing.assert_allclose(xi, 0.7 * axis, atol=1e-12)
    assert th == pytest.approx(0.7)


def test_compiled_law_and_thrust_equal_the_numpy_ones():
    from quadmpc.control.robust import DisturbanceLaw
    rng = np.random.default_rng(6)
    law = DisturbanceLaw(PAPER.inertia, RobustController(PAPER).attitude.gains, yaw_share=0.6)
    for _ in range(50):
        R = exp_so3(rng.normal(0, 1, 3))
        Rd = R @ exp_so3(rng.normal(0, 0.5, 3))
        w, wd, dwd = rng.normal(0, 2, 3), rng.normal(0, 2, 3), rng.normal(0, 20, 3)
        cols = tuple(tuple(Rd[:, i]) for i in range(3))
        want = law.torque(R, w, Rd, wd, dwd)
        got = robust_torque_nb(R, tuple(w), *cols, tuple(wd), tuple(dwd), law.params, 0.6)
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.abs(want).max())
        xi, th = tilt_yaw_error(R, Rd, 0.6)
        xi2, th2 = tilt_yaw_error_nb(R, *cols, 0.6)
        np.testing.assert_allclose(xi2, xi, rtol=RTOL, atol=1e-15)
        c = rng.normal(0, 5, 3) + [0, 0, G]
        for k, mode in enumerate(("flatness", "projected", "vertical", "weighted")):
            a = thrust_for(c, R, w, 5e-3, PAPER.mass, mode, False, 100.0)
            b = thrust_nb(tuple(c), R, tuple(w), 5e-3, PAPER.mass, k, False, 100.0)
            assert b == pytest.approx(a, rel=RTOL), mode


def test_vertical_thrust_gives_the_planned_vertical_acceleration():
    """The "vertical" thrust with a tilt error: T (z_b)_z / m = c_z, whatever the tilt."""
    R = exp_so3([0.05, -0.03, 0.2])
    c = np.array([3.0, -1.0, 10.0])
    T = thrust_for(c, R, np.zeros(3), 5e-3, PAPER.mass, "vertical", False)
    assert T * R[2, 2] / PAPER.mass == pytest.approx(c[2], rel=1e-12)


# --- vehicle-aware settings and refusals ------------------------------------------------------

def test_settings_follow_the_vehicle():
    cf = load_vehicle("benchmarks/vehicles/crazyflie.toml")
    assert attitude_bandwidth(PAPER, 5e-3) == pytest.approx(angular_jerk_authority(PAPER, 5e-3) ** (1 / 3))
    assert attitude_bandwidth(cf, 5e-3) < attitude_bandwidth(PAPER, 5e-3)
    assert planned_thrust_fraction(PAPER) == pytest.approx(0.9)
    tw = cf.thrust_max / (cf.mass * G)
    assert planned_thrust_fraction(cf) == pytest.approx(1 - 0.4 / tw)
    # the angular jerk from hover, against a finite difference of the torque of the mixer
    dt = 5e-3
    wh = PAPER.hover_rpm
    dw = min(PAPER.omega_max - wh, wh - PAPER.omega_min) * (1 - math.exp(-PAPER.k_m * dt))
    signs = np.sign(PAPER.mixer[0])
    tau = PAPER.mixer @ ((wh + signs * dw) ** 2) - PAPER.mixer @ ((wh - signs * dw) ** 2)
    alpha_fd = tau[0] / 2.0 / PAPER.inertia[0, 0]
    assert angular_jerk_authority(PAPER, dt) == pytest.approx(alpha_fd / dt, rel=1e-3)


@pytest.mark.parametrize("name", ["proposed", "proposed-tuned", "proposed-dob", "mpc-pid", "robust", "pid-ff"])
def test_a_box_that_cannot_hold_the_vehicle_up_is_refused(name):
    """Every controller refuses settings whose largest thrust acceleration is below g, with a
    one-line error naming the setting and the vehicle (RotorPy's Crazyflie, thrust-to-weight
    1.95, and proposed-tuned's thrust_fraction 0.45: a box top of 6.1 m/s^2)."""
    cf = load_vehicle("benchmarks/vehicles/crazyflie.toml")
    heavy = cf.with_(mass=cf.mass * 2.1, name="overloaded")      # thrust-to-weight 0.93
    for vehicle, must in ((cf, name == "proposed-tuned"), (heavy, True)):
        if must:
            with pytest.raises(ValueError, match=r"thrust_fraction.*below g") as e:
                make_controller(name, vehicle)
            assert "\n" not in str(e.value) and vehicle.name in str(e.value)
        else:
            make_controller(name, vehicle)


def test_the_cli_refuses_with_exit_status_2(tmp_path, capsys):
    from quadmpc.cli import main
    code = main(["run", "aggressive", "--vehicle", "benchmarks/vehicles/crazyflie.toml", "--controller",
                 "proposed-tuned", "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "thrust_fraction" in err and "Traceback" not in err and err.count("\n") == 1


# --- the paper's tables, closed loop, seed 0 -------------------------------------------------

@pytest.fixture(scope="module")
def tables():
    return {n: run_scenario(n, "robust") for n in ("aggressive", "lemniscate", "acrobatic", "aggressive-disturbed")}


@pytest.mark.parametrize("scenario", ["aggressive", "lemniscate", "acrobatic", "aggressive-disturbed"])
def test_robust_is_at_or_below_the_paper_in_every_cell(tables, scenario):
    r = tables[scenario]
    assert r.status == "ok"
    for w, paper in SCENARIOS[scenario].paper["proposed"].items():
        for i, p in enumerate(paper):
            o = r.mse[w][i]
            assert o <= max(p, 1e-6 if p == 0 else p), (scenario, w, "xyz"[i], o, p)


def test_robust_is_offset_free_against_a_force_and_a_mass_error():
    """Hover against a constant 2 N force with the vehicle 8 % heavier than its model: robust's
    position error vanishes (its disturbance estimate is an integrating state), proposed's
    does not."""
    from quadmpc.references import WaypointReference
    from quadmpc.sim import SimConfig, simulate
    ref = WaypointReference([0.0, 10.0], [[0, 0, 1.0], [0, 0, 1.0]])
    true = PAPER.with_(mass=PAPER.mass * 1.08)
    dist = Disturbance(force_W=lambda t: np.array([1.2, -1.0, 1.2]))
    offsets = {}
    for name in ("robust", "proposed"):
        ctrl = make_controller(name, PAPER)
        r = simulate(true, ctrl, ref, make_state(p=(0, 0, 1), vehicle=true), SimConfig(t_final=8.0),
                     disturbance=dist)
        assert r.status == "ok"
        late = r.log.t >= 6.0
        offsets[name] = np.abs(np.mean(r.log.position()[late] - r.log.reference_position()[late], axis=0))
    assert np.all(offsets["robust"] < 1e-3), offsets
    assert np.max(offsets["proposed"]) > 10 * np.max(offsets["robust"]), offsets



def test_robust_holds_a_hover_through_a_body_torque_step_beyond_its_thrust_priority():
    """A body-x torque step of 0.45 m g l at 1 s (the arena's torque experiment): the motors'
    lag lets the vehicle tilt before the counter-torque builds up, and with the thrust before
    roll and pitch in Eq. (43) the falling thrust of the tilted vehicle took the torque with it
    and it tumbled (body rate 200 rad/s at 1.66 s). Roll and pitch before the thrust
    (docs/design/robust.md "Roll and pitch before the thrust"): it is back on the point."""
    from quadmpc.references import WaypointReference
    from quadmpc.sim import SimConfig, simulate
    torque = 0.45 * PAPER.mass * G * PAPER.arm
    ref = WaypointReference([0.0, 10.0], [[0, 0, 1.0], [0, 0, 1.0]])
    dist = Disturbance(torque_B=lambda t: np.array([torque, 0.0, 0.0]) * (t >= 1.0))
    r = simulate(PAPER, make_controller("robust", PAPER), ref, make_state(p=(0, 0, 1)), SimConfig(t_final=4.0),
                 disturbance=dist)
    assert r.status == "ok", r.status
    late = r.log.t >= 3.0
    err = np.linalg.norm(r.log.position()[late] - r.log.reference_position()[late], axis=1)
    assert err.max() < 0.01, err.max()

# --- campaigns ------------------------------------------------------------------------------

CAMPAIGN_LIMITS = {"aggressive-disturbed": (100, "12-20", 5e-3), "acrobatic": (60, "4-8", 0.05)}
"""Scenario: (flights, window, bound on the p99 of its MSE per axis, m^2): every flight ok and
the p99 under the bound (docs/design/status-against-the-paper.md "`robust`: the paper's tables, campaigns, RotorPy")."""


@pytest.mark.parametrize("scenario", sorted(CAMPAIGN_LIMITS))
def test_robust_campaign_flights_are_ok_and_their_p99_is_bounded(scenario):
    """The campaign's own flight function (perturbed mass, inertia, k_f, noise and force per
    seed, as ``quadmpc campaign``) for seeds 0 ... n-1; the p99 is numpy's linear percentile,
    the store's (tests/test_campaign.py)."""
    from quadmpc.campaign import fly
    from quadmpc.campaign.store import mse_column
    runs, window, bound = CAMPAIGN_LIMITS[scenario]
    rows = [fly(scenario, "robust", seed) for seed in range(runs)]
    bad = [(r["seed"], r["status"]) for r in rows if r["status"] != "ok"]
    assert not bad, bad
    mse = np.array([[r[mse_column(window, a)] for a in "xyz"] for r in rows], dtype=float)
    assert np.all(np.isfinite(mse))
    p99 = np.percentile(mse, 99, axis=0)
    assert np.all(p99 <= bound), (scenario, window, p99)


# --- vehicles it was not tuned on ----------------------------------------------------------------

@pytest.mark.parametrize("vehicle", ["crazyflie", "paper-tw195", "x-frame-1.5kg"])
def test_robust_holds_the_steady_window_on_other_airframes(vehicle):
    """From TOML files, the controller built for each: Eq. (46) and Eq. (45) stay ok and their
    second window under 1e-3 m^2 per axis (measured in docs/design/robust.md "Vehicle-aware
    bandwidths; refusing a box that cannot hold the vehicle up")."""
    v = load_vehicle(f"benchmarks/vehicles/{vehicle}.toml")
    for sc, w in (("lemniscate", "6-12"), ("aggressive", "10-20")):
        r = run_scenario(sc, "robust", vehicle=v)
        assert r.status == "ok", (vehicle, sc, r.status)
        assert np.all(r.mse[w] < 1e-3), (vehicle, sc, r.mse[w])


def test_robust_builds_its_settings_for_the_vehicle():
    c = make_controller("robust", PAPER, mpc_overrides={"inverted": True, "box": "adaptive", "rate_limit": 10.0,
                                                         "thrust_fraction": 1.0})
    st = c.mpc.settings
    assert st.inverted and st.box == "ball" and st.rate_limit == 0.0 and st.thrust_fraction == 1.0
    assert st.cost == "reference"
    assert isinstance(c, RobustController) and c.name == "robust"
    with pytest.raises(ValueError, match="robust thrust"):
        RobustSettings(thrust="sideways")
    with pytest.raises(ValueError, match="robust headroom"):
        RobustSettings(headroom=-1.0)


# --- RotorPy ------------------------------------------------------------------------------------

@pytest.mark.long   # among the slowest (docs/design/test-suite.md "Measurements")
def test_robust_halves_se3controls_error_in_rotorpy():
    """RotorPy's Crazyflie and Hummingbird (its Multirotor defaults: aerodynamics on), on
    ThreeDCircularTraj and TwoDLissajous (their defaults), 100 Hz, 10 s, started on the
    trajectory: the RMS position error of the second half is at most half SE3Control's on each
    run (measured 0.45, 0.32, 0.09, 0.07; benchmarks/rotorpy_compare.py, docs/design/status-against-the-paper.md
    "`robust`: the paper's tables, campaigns, RotorPy")."""
    pytest.importorskip("rotorpy", reason="RotorPy is an extra: pip install 'quadmpc[rotorpy]'")
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from rotorpy_compare import compare
    res = compare(["robust"], t_final=10.0)
    assert len(res) == 4
    for key, row in res.items():
        assert row["ratio"]["robust"] <= 0.5, (key, row)


def test_the_report_shows_robust_beside_the_paper():
    from quadmpc.report import cells_above_paper, report_controllers
    for name in ("aggressive", "lemniscate", "acrobatic", "aggressive-disturbed"):
        assert "robust" in report_controllers(SCENARIOS[name])
    sc = SCENARIOS["aggressive"]

    class _R:
        status = "ok"
        mse = {w: np.array(v) * f for (w, v), f in zip(sc.paper["proposed"].items(), (1.0, 2.0, 0.5))}
    assert cells_above_paper(sc, _R()) == ["10-20 s x", "10-20 s y", "10-20 s z"]
