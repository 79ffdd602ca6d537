"""The disturbance observer of proposed-dob: convergence, noise, closed loop."""
import numpy as np
import pytest

from quadmpc.control.dob import DisturbanceObserver, ObserverSettings
from quadmpc.plant import Disturbance, Plant, make_state
from quadmpc.sensors import TABLE6, Sensor, rng_streams
from quadmpc.vehicle import PAPER

DT = 5e-3
SETTLE = 0.3            # s: 15 force time constants (0.02 s), 6 torque ones (1/20 s)
CONVERGED = 0.01        # relative error of the estimate after SETTLE


def _observe(force, torque, noise=None, t_final=1.0):
    """Open loop at hover speeds under a constant disturbance; the observer's estimates."""
    v = PAPER
    plant = Plant(v, 1e-3, Disturbance(force_W=lambda t: np.asarray(force, float),
                                       torque_B=lambda t: np.asarray(torque, float)))
    sensor = Sensor(noise, rng_streams(1, 1)[0]) if noise else Sensor()
    obs = DisturbanceObserver(v, DT, ObserverSettings())
    x = make_state(p=(0, 0, 5), vehicle=v)
    rpm = np.full(4, v.hover_rpm)
    out = []
    for k in range(int(round(t_final / DT))):
        t = k * DT
        meas = sensor.measure(t, x, plant.acceleration(t, x))
        f, tau = obs.update(meas, x[13:17])
        out.append((t, f.copy(), tau.copy()))
        x = plant.advance(t, x, rpm, 5)
    return out


def test_observer_converges_to_a_constant_disturbance():
    f_true, tau_true = np.array([1.0, -0.5, 0.3]), np.array([2e-4, -1e-4, 5e-5])
    for t, f, tau in _observe(f_true, tau_true, t_final=0.6):
        if t >= SETTLE:
            assert np.linalg.norm(f - f_true) <= CONVERGED * np.linalg.norm(f_true), (t, f)
            assert np.linalg.norm(tau - tau_true) <= CONVERGED * np.linalg.norm(tau_true), (t, tau)


def test_estimate_stays_bounded_under_table6_noise_alone():
    est = _observe(np.zeros(3), np.zeros(3), noise=TABLE6, t_final=5.0)
    f = np.array([e[1] for e in est])
    tau = np.array([e[2] for e in est])
    # raw force error per step is up to T * 0.02 rad + m * 0.03 m/s^2, about 0.25 N; filtered
    assert np.max(np.abs(f)) < 0.15, np.max(np.abs(f))
    assert abs(np.mean(f)) < 0.02
    assert np.max(np.abs(tau)) < 2e-3, np.max(np.abs(tau))


@pytest.fixture
def disturbed(paper_flight):
    return paper_flight("aggressive-disturbed", "proposed"), paper_flight("aggressive-disturbed", "proposed-dob")


def test_dob_rejects_the_sec424_force(disturbed):
    """Issue 8: over 8-12 s at least 10 times smaller MSE than proposed on each axis."""
    plain, dob = disturbed
    assert plain.status == dob.status == "ok"
    assert np.all(dob.mse["8-12"] * 10.0 <= plain.mse["8-12"]), (dob.mse["8-12"], plain.mse["8-12"])
    for w in ("0-8", "12-20"):   # and no worse before and after the force
        assert np.all(dob.mse[w] <= plain.mse[w]), (w, dob.mse[w], plain.mse[w])


def test_dob_leaves_undisturbed_flights_as_they_were(paper_flight):
    """Issue 8: no worse than proposed by more than 10 % without disturbance."""
    for name in ("aggressive", "lemniscate"):
        plain, dob = paper_flight(name, "proposed"), paper_flight(name, "proposed-dob")
        for w in plain.mse:
            assert np.all(dob.mse[w] <= 1.1 * plain.mse[w]), (name, w, dob.mse[w], plain.mse[w])


def test_dob_estimate_follows_the_true_force_in_the_log():
    from quadmpc.control.registry import make_controller
    from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state
    from quadmpc.sim import SimConfig, simulate
    sc = SCENARIOS["aggressive-disturbed"]
    ref = sc.make_reference()
    ctrl = make_controller("proposed-dob", PAPER, compiled=False)   # the Python path calls observer.update
    seen = []
    update = ctrl.observer.update
    ctrl.observer.update = lambda meas, rpm: seen.append(update(meas, rpm)[0].copy()) or (seen[-1], ctrl.observer.torque)
    # to the end of the last window read below (the force acts 9-11 s)
    res = simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=11.0), noise=sc.noise,
                   disturbance=_disturbance(sc, PAPER, ref, 0), seed=0)
    f_hat = np.array(seen)[:len(res.log)]
    f_true = res.log[["f_ext_x", "f_ext_y", "f_ext_z"]]
    on = (res.log.t > 9.0 + SETTLE) & (res.log.t < 11.0)
    assert np.max(np.linalg.norm(f_hat[on] - f_true[on], axis=1)) < 0.25   # N, of a 3.5 N force
    off = (res.log.t > 1.0 + SETTLE) & (res.log.t < 9.0)
    assert np.sqrt(np.mean(np.sum(f_hat[off] ** 2, axis=1))) < 0.1


def test_observer_settings_are_validated():
    with pytest.raises(ValueError, match="force_tau"):
        ObserverSettings(force_tau=0.0)
    with pytest.raises(ValueError, match="torque_gain"):
        ObserverSettings(torque_gain=float("nan"))
