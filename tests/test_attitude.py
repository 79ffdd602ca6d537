"""Attitude law of Eq. (27) on the Eq. (44) reference (Sec. 4.1)."""
import numpy as np
import pytest

from quadmpc.control.attitude import (PROPOSED_GAINS, AttitudeGains,
                                      AttitudeLaw, lyapunov)
from quadmpc.scenarios import attitude_errors
from quadmpc.so3 import euler_zxy_to_rot, exp_so3, quat_to_rot
from quadmpc.vehicle import PAPER

SETTLE_TOL = 0.01   # rad, Fig. 3's settling
SETTLE_TIME = 2.0   # s


@pytest.fixture
def runs(paper_flight):
    return {c: paper_flight("attitude", c) for c in ("proposed", "paper-literal")}


def test_proposed_settles_within_two_seconds_and_stays(runs):
    r = runs["proposed"]
    e = np.linalg.norm(attitude_errors(r.log), axis=1)
    assert r.status == "ok"
    assert e[0] > 0.5  # the 30 degree initial pitch error is really there
    assert np.max(e[r.log.t >= SETTLE_TIME]) < SETTLE_TOL


def test_paper_literal_is_slow_as_predicted(runs):
    """With the unit gain on log(R_e) the slow pole sits near -0.1 1/s."""
    e = np.linalg.norm(attitude_errors(runs["paper-literal"].log), axis=1)
    t = runs["paper-literal"].log.t
    assert e[np.argmin(abs(t - 6.0))] > 0.2


@pytest.mark.parametrize("name, K_R", [("proposed", PROPOSED_GAINS.K_R), ("paper-literal", 1.0)])
def test_lyapunov_function_decreases(runs, name, K_R):
    L = runs[name].log
    V = np.array([lyapunov(quat_to_rot(q), euler_zxy_to_rot(*d), w, wd, K_R) for q, d, w, wd in zip(
        L[["qw", "qx", "qy", "qz"]], L[["roll_des", "pitch_des", "yaw_des"]],
        L[["wx", "wy", "wz"]], L[["wx_des", "wy_des", "wz_des"]])])
    # Non-increasing along the run, up to 1e-6 V(0) (the floor set by the 5 ms zero-order hold)
    assert np.max(np.diff(V)) < 1e-6 * V[0]
    assert V[-1] < 0.2 * V[0]


def test_zero_error_gives_pure_feedforward():
    law = AttitudeLaw(PAPER.inertia, PROPOSED_GAINS)
    R = exp_so3([0.2, -0.4, 1.0])
    w, dw = np.array([0.3, -1.0, 2.0]), np.array([5.0, 1.0, -2.0])
    J = PAPER.inertia
    np.testing.assert_allclose(law.torque(R, w, R, w, dw), J @ dw + np.cross(w, J @ w), atol=1e-15)


def test_torque_is_finite_at_zero_rate_error_and_pi_attitude_error():
    law = AttitudeLaw(PAPER.inertia, PROPOSED_GAINS)
    R_des = exp_so3([np.pi, 0, 0])
    tau = law.torque(np.eye(3), np.zeros(3), R_des, np.zeros(3), np.zeros(3))
    assert np.all(np.isfinite(tau)) and np.linalg.norm(tau) > 0


def test_gains_are_validated():
    with pytest.raises(ValueError, match="K1"):
        AttitudeGains(K1=-1)
    with pytest.raises(ValueError, match="w_reg"):
        AttitudeGains(w_reg=0.0)
