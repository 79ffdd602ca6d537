"""``robust`` with a sensing delay it is told of (EstimatorSettings.sensing_delay;
docs/design/robust-delay.md).

The cause measured there: a late accelerometer, compared with the thrust acceleration the model
predicts now, shows every thrust change as an opposite disturbance d, which the thrust then
cancels. Told the delay, the filter compares it with the thrust acceleration predicted that long
ago. Checked here: the disturbance estimate against the plant's true (zero) disturbance through a
thrust step seen by a late accelerometer, the compiled filter against the numpy one with a delay,
and a short hover of the controller with every channel delayed.
"""
import math
from dataclasses import replace

import numpy as np
import pytest

from quadmpc.control.estimation import SCRATCH, EstimatorSettings, StateEstimator, estimator_update_nb
from quadmpc.control.robust import RobustController, RobustSettings
from quadmpc.interfaces import CHANNELS, Measurement
from quadmpc.plant import Plant, make_state
from quadmpc.sensors import NO_NOISE, TABLE6, Sensor, rng_streams
from quadmpc.vehicle import PAPER, get_vehicle

DT = 5e-3
RTOL = 1e-9
"""Compiled against numpy form: O(1)-conditioned chains agree to about 1e-14 (tests/roundoff.py)."""


def _step_flight(settings, lag, n_steps=200, step_at=100, rise=0.2):
    """Open loop on Table 1's vehicle, noise-free: the motors' command steps up by ``rise`` (a
    share of hover speed) at step ``step_at``; the accelerometer is ``lag`` steps late, the other
    channels are not. The estimator is given the plant's true motor speeds. Returns the largest
    |d| after the step and the thrust acceleration's change (m/s^2)."""
    plant = Plant(PAPER, 1e-3)
    sensor = Sensor(NO_NOISE, rng_streams(0, 1)[0])
    est = StateEstimator(PAPER, DT, settings)
    x = make_state(p=(0, 0, 5), vehicle=PAPER)
    hover = np.array(x[13:17])
    acc = []
    worst = 0.0
    for k in range(n_steps):
        t = k * DT
        acc.append(plant.acceleration(t, x))
        m = sensor.measure(t, x, acc[-1])
        late = acc[max(k - lag, 0)]
        est.update(t, Measurement(t, m.p_W, m.v_W, late, m.R_WB, m.w_B, m.valid), np.array(x[13:17]))
        if k >= step_at:
            worst = max(worst, float(np.max(np.abs(est.state.d))))
        cmd = hover * (1.0 + rise) if k >= step_at else hover
        x = plant.advance(t, x, cmd, 5)
    return worst, float(acc[-1][2] - acc[0][2])


def test_a_known_accelerometer_delay_leaves_the_disturbance_estimate_at_the_true_zero():
    """The plant has no disturbance, so d must stay 0 through a thrust step. Told the 20 ms
    (4 steps) delay, the accelerometer's innovation a(t - 4 dt) - u(t - 4 dt) is zero to
    round-off; what could be left is the position and velocity prediction's trapezoid rule over
    the motors' exponential transient: u'' <= k_m^2 du, a velocity error of dt^3 u'' / 12 per
    step, which the velocity's gain (about 1 / dt into d) turns into at most dt^2 k_m^2 du / 12.
    Not told, the innovation right after the step is u(t - 4 dt) - u(t) = -du (1 - e^{-4 k_m dt})
    and d follows it (the accelerometer's weight makes that gain nearly 1; more than half here)."""
    lag = 4
    told, du = _step_flight(EstimatorSettings(noise=NO_NOISE, sensing_delay=lag * DT), lag)
    untold, _ = _step_flight(EstimatorSettings(noise=NO_NOISE), lag)
    assert du > 4.0      # the step is a real thrust change: (1.2^2 - 1) g = 4.3 m/s^2 once the motors settle
    k_m = PAPER.k_m
    assert told < DT ** 2 * k_m ** 2 / 12.0 * du, (told, du)
    assert untold > 0.5 * du * (1.0 - math.exp(-k_m * lag * DT)), (untold, du)   # the cause


def test_no_delay_is_the_filter_without_one():
    """sensing_delay 0 (the default) and a delay shorter than half a step are the same filter,
    value for value."""
    a, _ = _step_flight(EstimatorSettings(noise=NO_NOISE), 0)
    b, _ = _step_flight(EstimatorSettings(noise=NO_NOISE, sensing_delay=0.4 * DT), 0)
    assert a == b


def test_compiled_estimator_equals_the_numpy_one_with_a_sensing_delay():
    plant = Plant(PAPER, 1e-3)
    sensor = Sensor(TABLE6, rng_streams(5, 1)[0])
    st = EstimatorSettings(sensing_delay=0.03)
    a, b = StateEstimator(PAPER, DT, st), StateEstimator(PAPER, DT, st)
    assert a.state.u_hist.shape == (7, 3)
    x = make_state(p=(0, 0, 1), vehicle=PAPER)
    rng = np.random.default_rng(2)
    for k in range(300):
        t = k * DT
        rpm = PAPER.hover_rpm * (1.0 + 0.05 * rng.standard_normal(4))
        meas = sensor.measure(t, x, plant.acceleration(t, x))
        valid = np.ones(5)
        if k % 37 == 5:
            valid[k % 5] = 0.0
        a.update(t, Measurement(t, meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B, valid.astype(bool)), rpm)
        estimator_update_nb(t, meas.p_W, meas.v_W, meas.a_W, meas.R_WB, meas.w_B, valid, rpm, b.params, b.state)
        x = plant.advance(t, x, rpm, 5)
    for name, u, v in zip(a.state._fields, a.state, b.state):
        if name in SCRATCH:
            continue
        scale = max(1.0, float(np.max(np.abs(u))))
        np.testing.assert_allclose(v, u, rtol=RTOL, atol=RTOL * scale, err_msg=name)


@pytest.mark.parametrize("value", [-0.01, math.nan, True, "0.02"])
def test_a_bad_sensing_delay_is_refused(value):
    with pytest.raises(ValueError, match="sensing_delay"):
        EstimatorSettings(sensing_delay=value)


def test_robust_told_of_a_20ms_delay_on_every_channel_holds_a_hover():
    """RotorPy's Crazyflie, 2 s hover from 2 cm off, every channel 20 ms late. Not told, robust
    enters a vertical limit cycle with the motors saturated most of the time and leaves a 2 m
    tube (docs/design/robust-delay.md), 0.12 m RMS where it does not; told, it settles: in the
    second second the error stays below half the 2.4 cm start offset and still shrinks (a
    stable loop's decay, not a cycle), with no motor saturated."""
    from quadmpc.arena.cells import HOVER_POINT, HoverReference
    from quadmpc.sim import SimConfig, simulate
    from quadmpc.plant import make_state as ms
    cf = get_vehicle("crazyflie")
    delay = 0.02
    ctrl = RobustController(cf, settings=RobustSettings(estimator=EstimatorSettings(sensing_delay=delay)))
    ref = HoverReference(HOVER_POINT, 2.0)
    x0 = ms(p=np.asarray(HOVER_POINT, float) + np.array([0.004, -0.019, 0.014]), vehicle=cf)
    res = simulate(cf, ctrl, ref, x0, SimConfig(t_final=2.0, envelope=2.0),
                   faults=tuple(f"{c}:delayed={delay:g}@0" for c in CHANNELS))
    log = res.log
    assert res.ok, res.status
    err = np.linalg.norm(log.position() - log.reference_position(), axis=1)
    second = log.t >= 1.0
    start = float(np.linalg.norm(x0[:3] - np.asarray(HOVER_POINT)))
    assert float(np.max(err[second])) < 0.5 * start
    assert err[-1] < 0.5 * err[second][0]
    assert float(np.mean(log["saturated"][second])) == 0.0
