"""The Sec. 4.2 baselines: the attitude PID, pid-ff, mpc-pid, their gains file
and the tuning objective."""
from dataclasses import replace

import numpy as np
import pytest

from quadmpc.control.controllers import MPCController
from quadmpc.control.registry import CONTROLLER_NAMES, make_controller
from quadmpc.control.pid import (BaselineGainsError, CascadedPIDAttitude, PIDFFController, PIDGains,
                                 PositionPIDGains, load_baseline_gains, parse_baseline_gains)
from quadmpc.metrics import tracking_metrics
from quadmpc.plant import make_state
from quadmpc.references import HelixReference, ReferenceSample
from quadmpc.sim import LOG_COLUMNS, FlightLog, FlightResult, SimConfig, simulate
from quadmpc.so3 import exp_so3, log_so3, rot_z
from quadmpc.tuning import DIVERGED_PENALTY, flight_objective, tuning_objective
from quadmpc.vehicle import G, PAPER

DT = 5e-3                 # s, attitude rate
SETTLED = 1e-3            # rad and rad/s: "driven to zero"
HOVER_TOL = 0.035         # m, error 3-4 s into a hover recovery; measured 0.0118 (the
                          # position integrator's tail: integral time kp/ki = 24 s)
HELIX_MSE_MAX = 0.03      # m^2, sum over axes, 6 s helix; measured 0.0103 with the stored gains
OBJECTIVE_RTOL = 1e-9     # the tuning flight is deterministic
OBJECTIVE_T = 3.0         # s, a short tuning flight
OBJECTIVE_3S_MAX = {"pid-ff": 1.5, "mpc-pid": 3.5}     # m^2; measured 0.491 and 1.153
ABSURD_FACTOR = 10        # absurd gains score above 10 x those bounds (measured 700 and 59)


@pytest.fixture(scope="module")
def gains():
    return load_baseline_gains()


def _spin_rigid_body(law, R, w, desired, t_final, J=PAPER.inertia, n_sub=10):
    """Zero-order-hold the law's torque every DT on a free rigid body; R' = R hat(w),
    J w' = tau - w x J w (RK4 on w, exponential map on R). ``desired(t)`` -> (R_d, w_d)."""
    J_inv = np.linalg.inv(J)
    h = DT / n_sub
    for k in range(int(round(t_final / DT))):
        R_d, w_d = desired(k * DT)
        tau = law.torque(R, w, R_d, w_d, np.zeros(3))
        for _ in range(n_sub):
            f = lambda w_: J_inv @ (tau - np.cross(w_, J @ w_))  # noqa: E731
            k1 = f(w)
            k2 = f(w + 0.5 * h * k1)
            k3 = f(w + 0.5 * h * k2)
            k4 = f(w + h * k3)
            w_new = w + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            R = R @ exp_so3(0.5 * h * (w + w_new))
            w = w_new
    return R, w


# --- the attitude PID ------------------------------------------------------------------

def test_attitude_pid_drives_a_rotation_error_to_zero(gains):
    law = CascadedPIDAttitude(PAPER.inertia, gains["mpc-pid"]["attitude"], DT)
    R0 = exp_so3([0.6, -0.4, 0.3])     # 45 degrees about a skew axis
    R, w = _spin_rigid_body(law, R0, np.zeros(3), lambda t: (np.eye(3), np.zeros(3)), 3.0)
    assert np.linalg.norm(log_so3(R)) < SETTLED
    assert np.linalg.norm(w) < SETTLED


@pytest.mark.parametrize("feedforward", [True, False])
def test_rate_feedforward_removes_the_steady_lag_of_a_rotation(feedforward):
    """Desired attitude spinning about z at 1 rad/s. With w^d fed forward the error goes to
    zero; without, the rate integrator holds w = 1 rad/s by an angle error of
    1 / k_angle_z rad (closed form of the angle P loop)."""
    omega = 1.0
    g = PIDGains(k_angle=(10.0, 10.0, 5.0), kp_rate=(60.0, 60.0, 30.0), ki_rate=(20.0, 20.0, 10.0))
    law = CascadedPIDAttitude(PAPER.inertia, g, DT, rate_feedforward=feedforward)
    R, w = _spin_rigid_body(law, np.eye(3), np.zeros(3),
                            lambda t: (rot_z(omega * t), np.array([0.0, 0.0, omega])), 4.0)
    err = log_so3(R.T @ rot_z(omega * 4.0))
    expected = 0.0 if feedforward else omega / g.k_angle[2]
    assert abs(err[2] - expected) < 0.02 * omega / g.k_angle[2] + 1e-4
    assert np.linalg.norm(err[:2]) < 1e-6
    assert abs(w[2] - omega) < 1e-3


def test_rate_integrator_is_clamped_and_reset_clears_it():
    g = PIDGains(ki_rate=(10.0, 10.0, 10.0), i_limit=(2.0, 1.0, 0.5), kd_rate=(0.1, 0.1, 0.1))
    law = CascadedPIDAttitude(PAPER.inertia, g, DT, rate_feedforward=True)
    R, w_d = np.eye(3), np.array([5.0, -5.0, 5.0])   # a rate error the body never closes
    first = law.torque(R, np.zeros(3), R, w_d, np.zeros(3))
    for _ in range(2000):                              # 10 s: unclamped it would reach 50 rad
        law.torque(R, np.zeros(3), R, w_d, np.zeros(3))
    np.testing.assert_allclose(np.abs(np.array(g.ki_rate) * law.integral), g.i_limit, rtol=1e-12)
    np.testing.assert_allclose(np.sign(law.integral), np.sign(w_d))
    law.torque(R, np.array([1.0, 2.0, 3.0]), R, w_d, np.zeros(3))   # excite the D filter too
    law.reset()
    assert not np.any(law.integral) and not np.any(law.dw_filt)
    np.testing.assert_allclose(law.torque(R, np.zeros(3), R, w_d, np.zeros(3)), first, rtol=1e-15)


def test_gains_are_validated():
    with pytest.raises(ValueError, match="kp_rate"):
        PIDGains(kp_rate=(60.0, -1.0, 30.0))
    with pytest.raises(ValueError, match="k_angle"):
        PIDGains(k_angle=(1.0, 2.0))
    with pytest.raises(ValueError, match="max_tilt_deg"):
        PositionPIDGains(max_tilt_deg=95.0)
    with pytest.raises(ValueError, match="thrust_fraction"):
        PositionPIDGains(thrust_fraction=1.5)


# --- pid-ff ------------------------------------------------------------------------------

def test_pid_ff_clamp_keeps_the_thrust_producible(gains):
    c = PIDFFController(PAPER, gains["pid-ff"]["position"], gains["pid-ff"]["attitude"])
    pg = gains["pid-ff"]["position"]
    for a in ([100.0, -50.0, 0.0], [3.0, 0.0, -30.0], [0.0, 0.0, 200.0], [40.0, 40.0, 40.0]):
        thrust_acc = c.clamp(np.array(a)) + G * np.array([0.0, 0.0, 1.0])
        assert np.linalg.norm(thrust_acc) <= c.c_max * (1 + 1e-12)
        assert thrust_acc[2] >= pg.c_z_min - 1e-12
        tilt = np.degrees(np.arctan2(np.linalg.norm(thrust_acc[:2]), thrust_acc[2]))
        assert tilt <= pg.max_tilt_deg + 1e-9
    small = np.array([1.0, -0.5, 0.3])
    np.testing.assert_allclose(c.clamp(small), small)          # inside: untouched
    inv = PIDFFController(PAPER, continuous_branch=True)
    down = inv.clamp(np.array([0.0, 0.0, -30.0]))               # inverted: only |c| is limited
    np.testing.assert_allclose(down, [0.0, 0.0, -30.0])


class _Point:
    """A constant position reference (hover at ``p``, yaw 0)."""

    def __init__(self, p):
        self.p = np.asarray(p, float)

    def sample(self, t):
        z = np.zeros(3)
        return ReferenceSample(t, self.p, z, z, z, z, 0.0, 0.0, 0.0)

    def positions(self, ts):
        return np.tile(self.p, (len(ts), 1))


def test_pid_ff_recovers_hover_at_a_point():
    target = np.array([0.5, -1.0, 2.0])
    ctrl = make_controller("pid-ff", PAPER)
    x0 = make_state(p=target + [0.3, -0.2, -0.4], vehicle=PAPER)
    res = simulate(PAPER, ctrl, _Point(target), x0, SimConfig(t_final=4.0))
    assert res.ok, res.status
    err = np.linalg.norm(res.log.position() - target, axis=1)
    assert err[0] > 0.5
    assert np.max(err[res.log.t >= 3.0]) < HOVER_TOL
    assert np.max(err) <= err[0] + 1e-9                         # no overshoot beyond the start


def test_pid_ff_tracks_the_helix():
    ref = HelixReference()
    res = simulate(PAPER, make_controller("pid-ff", PAPER), ref,
                   make_state(p=ref.sample(0.0).p, vehicle=PAPER), SimConfig(t_final=6.0))
    assert res.ok, res.status
    m = tracking_metrics(res.log.t, res.log.position(), res.log.reference_position(), [(0.0, 6.0)])
    assert np.sum(m.mse["0-6"]) < HELIX_MSE_MAX, m.mse
    # the log carries the reference and the commanded acceleration
    np.testing.assert_allclose(res.log[["x_des", "y_des", "z_des"]], res.log.reference_position())
    assert np.all(np.isfinite(res.log[["ax_des", "ay_des", "az_des"]]))


# --- registration ----------------------------------------------------------------------

def test_make_controller_builds_both_baselines(gains):
    assert {"pid-ff", "mpc-pid"} <= set(CONTROLLER_NAMES)
    pid = make_controller("pid-ff", PAPER)
    assert isinstance(pid, PIDFFController) and pid.name == "pid-ff" and not pid.continuous_branch
    assert pid.gains == gains["pid-ff"]["position"]
    assert make_controller("pid-ff", PAPER, mpc_overrides={"inverted": True}).continuous_branch
    mp = make_controller("mpc-pid", PAPER)
    assert isinstance(mp, MPCController) and mp.name == "mpc-pid"
    assert isinstance(mp.attitude, CascadedPIDAttitude)
    assert mp.attitude.rate_feedforward and not mp.attitude.accel_feedforward
    assert mp.attitude.gains == gains["mpc-pid"]["attitude"]
    assert make_controller("mpc-pid", PAPER, mpc_overrides={"inverted": True}).continuous_branch


# --- gains file and tuning ----------------------------------------------------------------

def test_gains_file_loads_with_every_table(gains):
    assert set(gains) == {"pid-ff", "mpc-pid"}
    assert set(gains["pid-ff"]) == {"position", "attitude", "tuning"}
    assert set(gains["mpc-pid"]) == {"attitude", "tuning"}
    assert isinstance(gains["pid-ff"]["position"], PositionPIDGains)
    assert isinstance(gains["mpc-pid"]["attitude"], PIDGains)
    for name in gains:
        assert gains[name]["tuning"]["evaluations"] >= 1
        assert 0.0 < gains[name]["tuning"]["objective"] <= gains[name]["tuning"]["start_objective"]


def test_unknown_key_in_gains_names_it():
    data = {"pid-ff": {"position": {"kp": [1, 1, 1], "kpp": 3}, "attitude": {}},
            "mpc-pid": {"attitude": {}}}
    with pytest.raises(BaselineGainsError, match="kpp"):
        parse_baseline_gains(data)
    with pytest.raises(BaselineGainsError, match="missing table \\[mpc-pid\\]"):
        parse_baseline_gains({"pid-ff": {"position": {}, "attitude": {}}})


@pytest.mark.parametrize("name", ["pid-ff", "mpc-pid"])
def test_objective_is_small_for_the_stored_gains_and_large_for_absurd_ones(gains, name):
    ok = tuning_objective(name, gains[name], t_final=OBJECTIVE_T)
    assert np.isfinite(ok) and ok < OBJECTIVE_3S_MAX[name], ok
    # a rate loop with P 0.01 1/s is a pure integrator loop: it oscillates and flies away
    absurd = dict(gains[name], attitude=replace(gains[name]["attitude"], kp_rate=(1e-2, 1e-2, 1e-2)))
    assert tuning_objective(name, absurd, t_final=OBJECTIVE_T) > ABSURD_FACTOR * OBJECTIVE_3S_MAX[name]


def test_a_run_that_stops_scores_the_penalty():
    t = np.arange(0.0, 1.0, DT)
    log = FlightLog(np.zeros((len(t), len(LOG_COLUMNS))))
    log.data[:, 0] = t
    stopped = flight_objective(FlightResult(log, "diverged at t=0.995 s: body rate 300 rad/s"), 4.0)
    assert DIVERGED_PENALTY < stopped <= 2 * DIVERGED_PENALTY
    earlier = flight_objective(FlightResult(FlightLog(log.data[:20]), "diverged at t=0.1 s"), 4.0)
    assert earlier > stopped                     # failing sooner scores worse
    assert flight_objective(FlightResult(log, "ok"), 1.0) == 0.0   # zero error flown to the end


@pytest.mark.parametrize("name", ["pid-ff", "mpc-pid"])
def test_stored_gains_reproduce_the_stored_tuning_objective(gains, name):
    tun = gains[name]["tuning"]
    assert tun["noise"] == "TABLE6"
    val = tuning_objective(name, gains[name], t_final=tun["t_final"], seed=tun["seed"])
    np.testing.assert_allclose(val, tun["objective"], rtol=OBJECTIVE_RTOL)
