"""The gymnasium environment flies the plant of the loops, air included: ``wind`` and ``aero``
in its options, the compiled aerodynamics in its kernel."""
import importlib.util
import warnings

import numpy as np
import pytest

from quadmpc.plant import make_state, state_derivative
from quadmpc.vehicle import AERO_FIELDS, PAPER, get_vehicle
from quadmpc.wind import ConstantWind, DiscreteGust

pytestmark = pytest.mark.skipif(importlib.util.find_spec("gymnasium") is None,
                                reason="the gym extra: pip install 'quadmpc[gym]'")

HB = get_vehicle("hummingbird")
STEPS = 40
"""Attitude steps of the episodes (0.2 s, 200 RK4 substeps of 1 ms)."""
WIND = ConstantWind([2.0, -1.0, 0.5]) + DiscreteGust(4.0, [0.0, 1.0, 0.2], 0.05, 0.1)


def _env(**options):
    from quadmpc.gym import QuadrotorEnv
    x0 = make_state(p=(0.0, 0.0, 1.0), v=(3.0, 1.0, -0.5), w=(0.5, -0.3, 0.2), vehicle=HB)
    return QuadrotorEnv("motors", options={"vehicle": HB, "x0": x0, "t_final": STEPS * 5e-3, **options})


def _actions():
    rng = np.random.default_rng(3)
    return rng.uniform(-0.2, 0.6, size=(STEPS, 4))


def _episode(env):
    env.reset(seed=0)
    states = [env.state]
    for a in _actions():
        env.step(a)
        states.append(env.state)
    return np.array(states)


def _rk4_readable(vehicle, x0, commands, wind, dt_attitude=5e-3, n_sub=5):
    """The readable plant's state_derivative integrated by the kernel's RK4 (the command clipped
    to the motor limits, the stage winds at t, t + h/2, t + h, the quaternion normalised and the
    speeds clipped after each substep)."""
    h = dt_attitude / n_sub
    x, out, t = np.array(x0, float), [np.array(x0, float)], 0.0
    for u in commands:
        u = np.clip(u, vehicle.omega_min, vehicle.omega_max)
        for _ in range(n_sub):
            w = [None if wind is None else wind(t + s) for s in (0.0, 0.5 * h, h)]
            k1 = state_derivative(t, x, u, vehicle, wind=w[0])
            k2 = state_derivative(t, x + 0.5 * h * k1, u, vehicle, wind=w[1])
            k3 = state_derivative(t, x + 0.5 * h * k2, u, vehicle, wind=w[1])
            k4 = state_derivative(t, x + h * k3, u, vehicle, wind=w[2])
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            x[6:10] /= np.linalg.norm(x[6:10])
            x[13:17] = np.clip(x[13:17], vehicle.omega_min, vehicle.omega_max)
            t += h
        out.append(x.copy())
    return np.array(out)


def _agree(a, b):
    """Two integrations of the same formulas in a different order of operations: each RK4 stage
    agrees to a few ulps of its largest term (tests/test_aero.py's bound, 1e-13 relative); over
    200 substeps of a flow whose Lipschitz constant times 0.2 s is below 10 (the motor lag, 1/k_m
    ~ 20 ms, dominates), the states agree to 200 * 10 * 1e-13 ~ 2e-10 of each component's scale."""
    scale = np.maximum(np.abs(b).max(axis=0), 1.0)
    err = np.abs(a - b) / scale
    assert err.max() < 2e-10, (err.max(), np.unravel_index(err.argmax(), err.shape))


def test_a_gym_episode_in_wind_is_the_readable_plant_integrated():
    env = _env(wind=WIND)
    gym = _episode(env)
    cmds = [env.denormalize_action(a) for a in _actions()]
    _agree(gym, _rk4_readable(HB, gym[0], cmds, WIND))
    still = _rk4_readable(HB, gym[0], cmds, None)
    assert np.abs(gym[-1, 0:3] - still[-1, 0:3]).max() > 1e-4     # m: the wind moved it, 1e6 times the bound


def test_aero_off_flies_the_rigid_body_and_the_wind_then_warns_that_it_has_no_effect():
    rigid = HB.with_(**{f: 0.0 for f in AERO_FIELDS})
    with pytest.warns(UserWarning, match="no effect on vehicle 'hummingbird': its aerodynamics are off"):
        env = _env(wind=WIND, aero=False)
    gym = _episode(env)
    cmds = [env.denormalize_action(a) for a in _actions()]
    _agree(gym, _rk4_readable(rigid, gym[0], cmds, None))
    with_air = _rk4_readable(HB, gym[0], cmds, None)
    assert np.abs(gym[-1, 0:3] - with_air[-1, 0:3]).max() > 1e-4


def test_the_gym_acceleration_measurement_holds_the_aerodynamic_force():
    """The sensor measures the true acceleration: with the wind, Eq. (5) plus the aerodynamic
    force over the mass (the measurement without noise, the state after the step)."""
    from quadmpc.plant import aero_force_W
    env = _env(wind=ConstantWind([4.0, 0.0, 0.0]))
    env.reset(seed=0)
    env.step(_actions()[0])
    x = env.state
    a = state_derivative(0.005, x, x[13:17], HB, wind=np.array([4.0, 0.0, 0.0]))[3:6]
    np.testing.assert_allclose(env.measurement.a_W, a, rtol=1e-12, atol=1e-12)
    assert np.linalg.norm(aero_force_W(x, HB, [4.0, 0.0, 0.0])) > 0.05


def test_a_wind_text_is_the_run_commands_and_bad_air_options_are_named():
    from quadmpc.gym import QuadrotorEnv
    env = _env(wind="constant:2,-1,0.5")
    text = _episode(env)
    obj = _episode(_env(wind=ConstantWind([2.0, -1.0, 0.5])))
    np.testing.assert_array_equal(text, obj)
    with pytest.raises(ValueError, match=r"options\['aero'\]: expected True or False"):
        QuadrotorEnv("motors", options={"aero": "yes"})
    with pytest.raises(ValueError, match=r"options\['wind'\]: expected a quadmpc.wind wind"):
        QuadrotorEnv("motors", options={"wind": 5.0})
    with pytest.raises(ValueError, match="--wind 'breeze'"):
        QuadrotorEnv("motors", options={"wind": "breeze"})
    with pytest.warns(UserWarning, match="no effect on vehicle 'paper': it has no aerodynamic coefficients"):
        QuadrotorEnv("motors", options={"vehicle": PAPER, "wind": WIND})
    with warnings.catch_warnings():      # a vehicle with aerodynamics flies them: no warning
        warnings.simplefilter("error")
        QuadrotorEnv("motors", options={"vehicle": HB})
