"""Observation errors and the sampled torque disturbance (Sec. 4, Table 6)."""
import numpy as np

from quadmpc.plant import make_state
from quadmpc.sensors import SEC41, TABLE6, SampledTorqueNoise, Sensor, rng_streams
from quadmpc.so3 import log_so3
from quadmpc.vehicle import PAPER

N = 6_000


def _errors(noise, seed=1):
    s = Sensor(noise, np.random.default_rng(seed))
    x = make_state(p=(1, 2, 3), v=(0.5, 0, 0), w=(0.1, 0.2, 0.3), vehicle=PAPER)
    a = np.array([0.1, 0.2, 0.3])
    e = []
    for k in range(N):
        m = s.measure(k * 5e-3, x, a)
        e.append(np.concatenate([m.p_W - x[0:3], m.v_W - x[3:6], m.a_W - a, log_so3(np.eye(3).T @ m.R_WB), m.w_B - x[10:13]]))
    return np.array(e)


def test_table6_amplitudes_and_means():
    e = _errors(TABLE6)
    amp = np.repeat([0.05, 0.05, 0.03, 0.02, 0.01], 3)
    np.testing.assert_allclose(np.max(np.abs(e), axis=0), amp, rtol=2e-3)
    assert np.all(np.max(np.abs(e), axis=0) <= amp + 1e-12)
    # uniform on [-A, A]: mean 0 (std of the mean A/sqrt(3N)), variance A^2/3
    assert np.all(np.abs(e.mean(axis=0)) < 5 * amp / np.sqrt(3 * N))
    np.testing.assert_allclose(e.var(axis=0), amp ** 2 / 3, rtol=0.05)


def test_sec41_noise_only_on_attitude_and_rate():
    e = _errors(SEC41)
    assert np.all(e[:, :9] == 0)
    np.testing.assert_allclose(np.max(np.abs(e[:, 9:]), axis=0), 0.1, rtol=2e-3)


def test_same_seed_same_draws_and_other_seed_differs():
    assert np.array_equal(_errors(TABLE6, 3)[:100], _errors(TABLE6, 3)[:100])
    assert not np.array_equal(_errors(TABLE6, 3)[:100], _errors(TABLE6, 4)[:100])


def test_torque_noise_is_held_for_its_period():
    d = SampledTorqueNoise([1e-3, 2e-3, 3e-3], period=0.2, t_final=10, rng=np.random.default_rng(0))
    assert np.array_equal(d(0.0), d(0.199)) and not np.array_equal(d(0.199), d(0.2))
    s = np.array([d(0.2 * k + 0.1) for k in range(50)])
    assert np.all(np.abs(s) <= [1e-3, 2e-3, 3e-3])
    assert np.all(np.max(np.abs(s), axis=0) > 0.8 * np.array([1e-3, 2e-3, 3e-3]))


def test_streams_are_independent_and_reproducible():
    a, b = rng_streams(5, 2)
    a2, _ = rng_streams(5, 2)
    assert a.uniform() == a2.uniform()
    assert a.uniform() != b.uniform()
