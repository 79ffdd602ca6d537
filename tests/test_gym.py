"""The gymnasium extra: quadmpc's simulator as a ``gymnasium.Env``, its controllers as experts.

Skipped only when gymnasium is not installed (``pip install 'quadmpc[gym]'``). What must hold:
gymnasium's own checker passes in each action mode; episodes are functions of the seed and the
actions alone (single and vectorised); the expert's motor commands reproduce
:func:`quadmpc.sim.simulate` step for step; the observation, actions, statuses and reward are
what the documentation says, checked against independent computations.
"""
import importlib.util
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("gymnasium") is None:  # any other import problem is a failure
    pytest.skip("gymnasium is not installed: pip install 'quadmpc[gym]'", allow_module_level=True)

import gymnasium  # noqa: E402
from gymnasium.utils.env_checker import check_env, data_equivalence  # noqa: E402
from test_loop import SENSITIVITY_FACTOR, perturbed_start  # noqa: E402

import quadmpc.gym as qg  # noqa: E402
from quadmpc.control.registry import CONTROLLER_NAMES, make_controller  # noqa: E402
from quadmpc.plant import P, Q, RPM, V, W, Disturbance, constant_force_window, make_state  # noqa: E402
from quadmpc.references import HelixReference  # noqa: E402
from quadmpc.scenarios import SCENARIOS  # noqa: E402
from quadmpc.sensors import TABLE6  # noqa: E402
from quadmpc import simulate  # noqa: E402  (the front door: controllers by name)
from quadmpc.sim import SimConfig  # noqa: E402
from quadmpc.sim.loop import check_state  # noqa: E402
from quadmpc.so3 import exp_so3, quat_to_rot, rot_to_euler_zxy, rot_to_quat  # noqa: E402
from quadmpc.vehicle import PAPER  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TRACK, HOVER = qg.ENV_IDS
F32_HALF_ULP = 2.0 ** -25
"""The float32 rounding of a number in [-1, 1) moves it by at most 2^-25 (half its ulp, <= 2^-24)."""
F32_RTOL = 2.0 ** -24
"""Relative rounding of one float32 conversion."""
INFINITE_BOUNDS = ("minimum value is -infinity", "maximum value is infinity")
"""check_env's advice about unbounded observation entries (errors, rates, preview, time left):
they are unbounded, and say so."""


def _episode(env, policy, seed=0, options=None, steps=None):
    """(observations, infos, rewards, status) of one episode under ``policy(obs, info)``."""
    obs, info = env.reset(seed=seed, options=options)
    observations, infos, rewards = [obs], [info], []
    while steps is None or len(rewards) < steps:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        observations.append(obs)
        infos.append(info)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.array(observations), infos, np.array(rewards), info["termination_reason"]


def _positions(infos):
    return np.array([i["p"] for i in infos])


# ---------------------------------------------------------------------------------------
# Registration, the checker, seeding
# ---------------------------------------------------------------------------------------
def test_import_quadmpc_leaves_gymnasium_unimported_and_import_quadmpc_gym_registers_both_ids():
    code = ("import sys, quadmpc; quadmpc.simulate; quadmpc.SCENARIOS; assert 'gymnasium' not in sys.modules; "
            "import gymnasium; assert 'quadmpc/Track-v0' not in gymnasium.registry; import quadmpc.gym; "
            "assert {'quadmpc/Track-v0', 'quadmpc/Hover-v0'} <= set(gymnasium.registry)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize("env_id", qg.ENV_IDS)
@pytest.mark.parametrize("mode", qg.ACTION_MODES)
def test_gymnasium_check_env_passes_in_each_action_mode(env_id, mode):
    env = gymnasium.make(env_id, action_mode=mode)
    assert isinstance(env.unwrapped, gymnasium.Env)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    other = [str(w.message) for w in caught if not any(s in str(w.message) for s in INFINITE_BOUNDS)]
    assert not other, other
    space = env.action_space
    assert space.dtype == np.float32 and np.all(space.low == -1.0) and np.all(space.high == 1.0)
    assert env.observation_space.dtype == np.float32


def test_the_same_seed_and_actions_give_identical_observations_and_infos():
    rng = np.random.default_rng(1)
    actions = -0.26 + 0.02 * rng.uniform(-1, 1, size=(300, 4))   # around hover
    options = {"noise": TABLE6}

    def run(seed):
        env = gymnasium.make(HOVER)
        it = iter(actions)
        return _episode(env, lambda o, i: next(it), seed=seed, options=options, steps=len(actions))

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[2], b[2])
    assert all(data_equivalence(x, y, exact=True) for x, y in zip(a[1], b[1]))
    assert not np.array_equal(a[0][0], c[0][0])      # another seed: another start and other sensor errors


def test_randomness_comes_only_from_np_random_after_super_reset():
    env = gymnasium.make(HOVER)
    _, info = env.reset(seed=11)
    start = info["state"]
    spread = qg.HOVER_SPREAD
    rng = np.random.default_rng(11)                  # what super().reset(seed=11) seeds np_random with
    x = make_state(p=qg.tasks.HOVER_POINT, vehicle=PAPER)
    e = rng.uniform(-1, 1, size=12)
    assert np.allclose(start[P], x[P] + spread.position * e[0:3], rtol=0, atol=1e-15)
    assert np.allclose(start[V], spread.velocity * e[3:6], rtol=0, atol=1e-15)
    assert np.allclose(quat_to_rot(start[Q]), exp_so3(spread.attitude * e[6:9]), rtol=0, atol=1e-15)
    assert np.allclose(start[W], spread.rate * e[9:12], rtol=0, atol=1e-15)
    _, again = env.reset(seed=11)
    assert np.array_equal(again["state"], start)


# ---------------------------------------------------------------------------------------
# The expert reproduces simulate
# ---------------------------------------------------------------------------------------
def _expert_flight(controller, options, dtype, perturb=None, mode="motors"):
    """The expert's episode; ``perturb``: a seed for moving every float64 action by
    F32_HALF_ULP in random directions (the size of float32 rounding)."""
    env = gymnasium.make(TRACK, action_mode=mode)
    expert = qg.ExpertPolicy(env, controller, dtype=dtype)
    rng = None if perturb is None else np.random.default_rng(perturb)

    def policy(obs, info):
        a = expert(obs, info)
        return a if rng is None else a + F32_HALF_ULP * rng.choice([-1.0, 1.0], 4)
    obs, infos, rewards, status = _episode(env, policy, options=options)
    return _positions(infos), status, infos


def _simulated(controller, scenario, t_final, seed=0, x0=None):
    sc = SCENARIOS[scenario]
    ref = sc.make_reference()
    start = make_state(p=sc.p0, vehicle=PAPER) if x0 is None else x0
    dist = Disturbance(force_W=constant_force_window(*sc.force)) if sc.force else Disturbance()
    res = simulate(PAPER, controller, ref, start, SimConfig(t_final=t_final), noise=sc.noise,
                   disturbance=dist, seed=seed)
    return res, start


def test_the_expert_reproduces_simulate_on_aggressive_with_proposed():
    """float64 actions: the env and the compiled loop fly the same kernels; the action's round trip
    moves a command by a few ulp, within the loop's own sensitivity to a start moved by 4 ulp.
    float32 actions: each command moves by up to F32_HALF_ULP (omega_max - omega_min) = 6.1e-4 RPM;
    the positions stay within SENSITIVITY_FACTOR times the spread of flights whose actions are
    moved by exactly that much in random directions (measured: float64 4.1e-12 m against the
    loop's 5.8e-12 m; float32 3.4e-7 m against 9.7e-6 m)."""
    res, x0 = _simulated("proposed", "aggressive", 20.0)
    perturbed = [simulate(PAPER, make_controller("proposed", PAPER), SCENARIOS["aggressive"].make_reference(),
                          perturbed_start(x0, k), SimConfig(t_final=20.0)).log.position() for k in range(2)]
    ref_pos = res.log.position()
    options = {"scenario": "aggressive"}
    pos64, status64, _ = _expert_flight("proposed", options, np.float64)
    pos32, status32, _ = _expert_flight("proposed", options, np.float32)
    moved = [_expert_flight("proposed", options, np.float64, perturb=k)[0] for k in range(2)]
    assert status64 == status32 == res.status == "ok"
    assert pos64.shape == pos32.shape == ref_pos.shape == (4001, 3)
    loop_spread = max(np.max(np.abs(p - ref_pos)) for p in perturbed)
    err64 = np.max(np.abs(pos64 - ref_pos))
    assert err64 <= max(SENSITIVITY_FACTOR * loop_spread, 1e-12), (err64, loop_spread)
    f32_spread = max(np.max(np.abs(p - pos64)) for p in moved)
    err32 = np.max(np.abs(pos32 - ref_pos))
    assert 0 < err32 <= SENSITIVITY_FACTOR * f32_spread, (err32, f32_spread)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_every_registered_controller_is_an_expert_that_reproduces_simulate(name):
    """Table 6's observation errors and a force from 1 to 2 s; the sensor's uniforms from
    simulate's stream (options sensor_seed); float64 actions, as above."""
    sc = SCENARIOS["aggressive-disturbed"]
    t_final, seed = 2.0, 5
    force = Disturbance(force_W=constant_force_window((2.5, 2.0, 1.5), 1.0, 2.0))
    ref, x0 = sc.make_reference(), make_state(p=sc.p0, vehicle=PAPER)

    def flight(start):
        return simulate(PAPER, name, ref, start, SimConfig(t_final=t_final), noise=sc.noise, disturbance=force,
                        seed=seed)
    res = flight(x0)
    spread = max(np.max(np.abs(flight(perturbed_start(x0, k)).log.position() - res.log.position()))
                 for k in range(2))
    options = {"scenario": sc.name, "t_final": t_final, "sensor_seed": seed, "disturbance": force}
    pos, status, infos = _expert_flight(name, options, np.float64)
    assert status == res.status == "ok"
    err = np.max(np.abs(pos - res.log.position()))
    assert err <= max(SENSITIVITY_FACTOR * spread, 1e-12), (name, err, spread)
    cmd = res.log[["motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm"]][:-1]
    applied = np.array([i["rpm_cmd"] for i in infos[1:]])
    assert np.max(np.abs(applied - cmd)) <= 1e-6 * PAPER.omega_max + SENSITIVITY_FACTOR * spread * 1e6


@pytest.mark.parametrize("faults", [("motor2:weak=0.7@0.5", "rate:delayed@1.0"),
                                    ("position:garbage@0.6-0.9", "velocity:stuck@1.0-1.4", "attitude:off@1.5-1.6")])
def test_faults_in_the_environment_are_simulates_faults(faults):
    """options['faults'] are simulate(faults=...)'s: the same motor shares in the plant and the
    same faulty measurements (garbage from simulate's stream with sensor_seed), so the expert
    flies the compiled loop's flight within the loop's sensitivity, and the fault acts (the
    flight differs from the fault-free one by far more than that)."""
    sc = SCENARIOS["aggressive-disturbed"]
    t_final, seed, name = 2.0, 3, "proposed-dob"
    ref, x0 = sc.make_reference(), make_state(p=sc.p0, vehicle=PAPER)

    def flight(start, f=faults):
        return simulate(PAPER, name, ref, start, SimConfig(t_final=t_final), noise=sc.noise, seed=seed, faults=f)
    res = flight(x0)
    spread = max(np.max(np.abs(flight(perturbed_start(x0, k)).log.position() - res.log.position()))
                 for k in range(2))
    clean = flight(x0, ())
    options = {"scenario": sc.name, "t_final": t_final, "sensor_seed": seed, "disturbance": None, "faults": faults}
    pos, status, infos = _expert_flight(name, options, np.float64)
    assert status == res.status == "ok"
    err = np.max(np.abs(pos - res.log.position()))
    assert err <= max(SENSITIVITY_FACTOR * spread, 1e-12), (faults, err, spread)
    assert np.max(np.abs(clean.log.position() - res.log.position())) > 1e3 * max(err, 1e-12)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_every_registered_controller_flies_the_ctbr_mode_as_an_expert(name):
    """Collective thrust and w_des + k log(R^T R_des) through the rate loop: 10 s of Eq. (45) from
    its 3.6 m start error; the last second within 0.25 m (measured: 0.002 m proposed-tuned to
    0.072 m pid-ff; docs/design/gymnasium.md "Expert")."""
    pos, status, infos = _expert_flight(name, {"scenario": "aggressive", "t_final": 10.0}, np.float32, mode="ctbr")
    assert status == "ok"
    err = np.linalg.norm(pos - np.array([i["p_ref"] for i in infos]), axis=1)
    assert err[0] > 3.5 and np.max(err[-200:]) < 0.25, (name, err[-200:].max())


def test_the_hover_task_is_flown_by_the_expert_from_its_random_start():
    """Within 0.05 m after 5 s from any start of the spread (measured over seeds 0-5: 4-13 mm)."""
    env = gymnasium.make(HOVER)
    expert = qg.ExpertPolicy(env, "proposed")
    for seed in range(3):
        _, infos, rewards, status = _episode(env, expert, seed=seed)
        err = np.linalg.norm(_positions(infos) - np.array(qg.tasks.HOVER_POINT), axis=1)
        assert status == "ok" and len(rewards) == 1000
        assert err[0] > 0.1 and err[-1] < 0.05, (seed, err[0], err[-1])


def test_the_expert_acts_on_the_latest_step_only_and_offers_predict():
    env = gymnasium.make(TRACK)
    expert = qg.ExpertPolicy(env, "pid-ff")
    obs, info = env.reset(seed=0)
    action, state = expert.predict(obs)
    assert state is None and action.dtype == np.float32 and action.shape == (4,)
    env.step(action)
    with pytest.raises(ValueError, match="not the environment's latest"):
        expert(obs, info)                                     # stale
    with pytest.raises(ValueError, match="not the environment's latest"):
        expert.predict(obs)
    twin = qg.ExpertPolicy(gymnasium.make(TRACK), "pid-ff")
    o, i = twin.env.reset(seed=0)
    assert np.array_equal(twin(o, i), action)                 # __call__ and predict agree
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        qg.ExpertPolicy(env, "nope")


# ---------------------------------------------------------------------------------------
# make_vec
# ---------------------------------------------------------------------------------------
def test_make_vec_sync_with_two_envs_matches_two_single_envs():
    vec = gymnasium.make_vec(HOVER, num_envs=2, vectorization_mode="sync")
    singles = [gymnasium.make(HOVER) for _ in range(2)]
    rng = np.random.default_rng(2)
    obs, infos = vec.reset(seed=7, options={"noise": TABLE6})
    single = [e.reset(seed=7 + i, options={"noise": TABLE6}) for i, e in enumerate(singles)]
    assert not np.array_equal(obs[0], obs[1])
    for step in range(60):
        for i, (o, inf) in enumerate(single):
            assert np.array_equal(obs[i], o), (step, i)
            for key, value in inf.items():
                assert np.array_equal(np.asarray(infos[key][i]), np.asarray(value)), (step, i, key)
        actions = -0.26 + 0.02 * rng.uniform(-1, 1, size=(2, 4))
        obs, rewards, terminated, truncated, infos = vec.step(actions.astype(np.float32))
        results = [e.step(a.astype(np.float32)) for e, a in zip(singles, actions)]
        single = [(r[0], r[4]) for r in results]
        assert np.array_equal(rewards, [r[1] for r in results])
        assert not terminated.any() and not truncated.any()
    vec.close()


# ---------------------------------------------------------------------------------------
# The end of an episode and its statuses
# ---------------------------------------------------------------------------------------
def _hover_env(**kw):
    env = gymnasium.make(TRACK, options={"scenario": "aggressive"}, **kw)
    env.reset(seed=0)
    return env, env.unwrapped.normalize_action(np.full(4, PAPER.hover_rpm))


@pytest.mark.parametrize("slot", [0, 4, 7, 11, 15])
def test_a_nan_injected_into_the_state_terminates_the_episode(slot):
    env, hover = _hover_env()
    env.step(hover)
    x = env.unwrapped.state
    x[slot] = np.nan
    env.unwrapped.set_state(x)
    obs, reward, terminated, truncated, info = env.step(hover)
    assert terminated and not truncated
    reason = info["termination_reason"]
    assert reason == check_state(0.010, info["state"], SimConfig()) == "non-finite state at t=0.010 s"
    assert np.all(np.isfinite(obs)) and reward == -qg.RewardWeights().termination_penalty
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(hover)


def test_a_non_finite_action_stops_the_episode_as_a_controller_would():
    env, hover = _hover_env()
    before = env.unwrapped.state
    _, reward, terminated, _, info = env.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert terminated and info["termination_reason"] == "controller stopped at t=0.000 s: non-finite motor command"
    assert np.array_equal(env.unwrapped.state, before)     # nothing was integrated


@pytest.mark.parametrize("change, expected", [
    (lambda x: x.__setitem__(3, 150.0), "speed"),
    (lambda x: x.__setitem__(10, 300.0), "body rate"),
    (lambda x: x.__setitem__(0, 2000.0), "position beyond"),
])
def test_leaving_the_limits_terminates_with_the_loops_status(change, expected):
    env, hover = _hover_env(envelope=1e4)
    x = env.unwrapped.state
    change(x)
    env.unwrapped.set_state(x)
    _, _, terminated, _, info = env.step(hover)
    reason = check_state(info["t"], info["state"], SimConfig())
    assert terminated and reason is not None and expected in reason
    assert info["termination_reason"] == reason


def test_leaving_the_envelope_terminates_as_lost():
    env, hover = _hover_env(envelope=4.0)       # the start is 3.6 m from Eq. (45)'s first point
    x = env.unwrapped.state
    x[P] += (0.0, 0.0, -1.0)
    env.unwrapped.set_state(x)
    _, _, terminated, _, info = env.step(hover)
    error = np.linalg.norm(info["p"] - info["p_ref"])
    assert terminated and 4.0 < error
    assert info["termination_reason"] == f"lost at t=0.005 s: position error {error:.4g} m"
    assert check_state(info["t"], info["state"], SimConfig()) is None    # not diverged: lost


def test_the_end_of_the_reference_truncates():
    env = gymnasium.make(TRACK, options={"scenario": "lemniscate", "t_final": 0.05})
    expert = qg.ExpertPolicy(env, "pid-ff")
    obs, infos, rewards, status = _episode(env, expert)
    assert status == "ok" and len(rewards) == 10 and infos[-1]["t"] == pytest.approx(0.05)
    assert obs[-1][env.unwrapped.layout.time_remaining][0] == 0.0


# ---------------------------------------------------------------------------------------
# Observation, actions, reward, against independent computations
# ---------------------------------------------------------------------------------------
def test_the_observation_is_its_documented_layout():
    ref = HelixReference(radius=2.0, omega=1.0, climb=0.5, yaw_rate=0.5)
    env = gymnasium.make(TRACK, options={"reference": ref, "t_final": 3.0}, preview_points=10, preview_dt=0.1)
    lay = env.unwrapped.layout
    assert lay.size == env.observation_space.shape[0] == 3 + 3 + 4 + 3 + 4 + 40 + 1
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    for _ in range(37):
        obs, _, _, _, info = env.step(-0.26 + 0.05 * rng.uniform(-1, 1, 4).astype(np.float32))
    x, t = info["state"], info["t"]
    s = ref.sample(t)

    def close(got, want):   # one float32 rounding of the float64 value (and of its operands' difference)
        return np.all(np.abs(got - want) <= 2 * F32_RTOL * np.abs(want) + 1e-30)
    assert close(obs[lay.position_error], x[P] - s.p)
    assert close(obs[lay.velocity_error], x[V] - s.v)
    assert close(obs[lay.quaternion_wxyz], x[Q] * np.sign(x[Q][0]))      # noise-free: the true attitude, w >= 0
    assert close(obs[lay.body_rates], x[W])
    span = PAPER.omega_max - PAPER.omega_min
    assert close(obs[lay.motor_speeds], 2 * (x[RPM] - PAPER.omega_min) / span - 1)
    preview = obs[lay.preview].reshape(10, 4)
    ts = t + 0.1 * np.arange(1, 11)
    yaw = rot_to_euler_zxy(quat_to_rot(x[Q]))[2]
    want_yaw = (ref.yaws(ts) - yaw + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(preview[:, :3] - (ref.positions(ts) - x[P]))) < 1e-6
    assert np.max(np.abs(preview[:, 3] - want_yaw)) < 1e-6
    assert obs[lay.time_remaining][0] == pytest.approx(3.0 - t, rel=F32_RTOL)


def test_rot_to_quat_nb_is_so3_rot_to_quat_in_every_branch():
    from quadmpc.so3 import rot_to_quat_nb
    rng = np.random.default_rng(3)
    axes = [np.zeros(3)] + [np.pi * 0.999 * e for e in np.eye(3)] + list(rng.normal(size=(200, 3)))
    out = np.empty(4)
    for phi in axes:
        R = exp_so3(phi)
        rot_to_quat_nb(R, out, 0)
        assert np.max(np.abs(out - rot_to_quat(R))) <= 4e-16, phi   # the same operations, up to summation


def test_motor_actions_are_a_min_max_map_onto_the_motor_range():
    env = gymnasium.make(TRACK).unwrapped
    env.reset(seed=0)
    assert np.array_equal(env.denormalize_action([-1, 1, 0, 2]),
                          [PAPER.omega_min, PAPER.omega_max, (PAPER.omega_min + PAPER.omega_max) / 2, PAPER.omega_max])
    rpm = np.array([1500.0, 20000.0, 30000.0, 41000.0])
    assert np.allclose(env.denormalize_action(env.normalize_action(rpm, dtype=np.float64)), rpm, rtol=1e-15)
    _, _, _, _, info = env.step(np.array([-1.0, 1.0, 0.0, 3.0], dtype=np.float32))
    assert np.array_equal(info["rpm_cmd"], [PAPER.omega_min, PAPER.omega_max, 21600.0, PAPER.omega_max])
    assert info["saturated"] and np.array_equal(info["action"], [-1.0, 1.0, 0.0, 1.0])


def test_ctbr_actions_span_the_thrust_range_and_the_rate_limits():
    env = gymnasium.make(TRACK, action_mode="ctbr", rate_limits=(3.0, 4.0, 5.0)).unwrapped
    env.reset(seed=0)
    lo, hi = env.denormalize_action(-np.ones(4)), env.denormalize_action(np.ones(4))
    assert np.allclose(lo, [PAPER.thrust_min, -3, -4, -5], rtol=1e-15)
    assert np.allclose(hi, [PAPER.thrust_max, 3, 4, 5], rtol=1e-15)


def test_the_ctbr_rate_loop_tracks_a_commanded_rate_with_its_time_constant():
    """From hover, a step to 1 rad/s of roll rate and 0.2 rad/s of yaw rate with the thrust of the
    weight: the loop aims at w' = k (w_cmd - w) per axis (k = 40, 40, 20 1/s) whatever the
    gyroscopic torque w x J w (here 4.6e-4 N m on the pitch axis, which uncompensated would leave
    a pitch rate of 4.4e-3 rad/s), continuous response 1 - exp(-k t). Sampled at 5 ms, the torque
    of a step reached by its end (the motor lead), each commanded rate crosses 1 - 1/e within a
    step of 1/k and is within 1e-3 of the command after 8/k; the pitch rate stays within 1e-3.
    (A 1 rad/s yaw step saturates the motors for 50 ms: the drag torque is weak; info says so.)"""
    env = gymnasium.make(TRACK, action_mode="ctbr", options={"scenario": "aggressive"}).unwrapped
    env.reset(seed=0)
    w_cmd = np.array([1.0, 0.0, 0.2])
    a = env.normalize_action([PAPER.mass * 9.81, *w_cmd], dtype=np.float64)
    w, ts = [], []
    for _ in range(90):
        _, _, terminated, _, info = env.step(a)
        w.append(info["state"][W])
        ts.append(info["t"])
    w, ts = np.array(w), np.array(ts)
    assert not terminated
    for axis in (0, 2):
        k, dt = qg.env.DEFAULT_RATE_GAIN[axis], env.dt
        t63 = ts[np.argmax(w[:, axis] >= (1 - np.exp(-1)) * w_cmd[axis])]
        assert abs(t63 - 1 / k) <= dt, (axis, t63)
        assert np.all(np.abs(w[ts >= 8 / k, axis] - w_cmd[axis]) < 1e-3), axis
    assert np.max(np.abs(w[:, 1])) < 1e-3


def test_the_default_reward_is_exp_of_minus_the_weighted_errors():
    weights = qg.RewardWeights(position=0.7, velocity=0.2, yaw=0.3, action=0.05)
    env = gymnasium.make(TRACK, options={"reference": HelixReference(), "t_final": 1.0}, reward_weights=weights)
    obs, info = env.reset(seed=0)
    prev = info["action"]
    rng = np.random.default_rng(5)
    for _ in range(20):
        obs, reward, _, _, info = env.step((-0.26 + 0.05 * rng.uniform(-1, 1, 4)).astype(np.float32))
        x = info["state"]
        yaw = rot_to_euler_zxy(quat_to_rot(x[Q]))[2]
        e_yaw = (yaw - info["yaw_ref"] + np.pi) % (2 * np.pi) - np.pi
        cost = (weights.position * np.sum((x[P] - info["p_ref"]) ** 2)
                + weights.velocity * np.sum((x[V] - info["v_ref"]) ** 2) + weights.yaw * e_yaw ** 2
                + weights.action * np.sum((info["action"] - prev) ** 2))
        assert reward == pytest.approx(math.exp(-cost), rel=1e-12)
        assert reward == pytest.approx(math.exp(-(info["reward_position"] + info["reward_velocity"]
                                                  + info["reward_yaw"] + info["reward_action"])), rel=1e-14)
        prev = info["action"]


def test_reward_fn_replaces_the_reward():
    env = gymnasium.make(TRACK, reward_fn=lambda info, terminated: info["t"] + (100.0 if terminated else 0.0))
    env.reset(seed=0)
    _, reward, *_ = env.step(env.unwrapped.normalize_action(np.full(4, PAPER.hover_rpm)))
    assert reward == pytest.approx(0.005)


# ---------------------------------------------------------------------------------------
# Tasks from reset(options=...)
# ---------------------------------------------------------------------------------------
def test_reset_options_name_the_task_like_the_command_line(tmp_path):
    env = gymnasium.make(TRACK)
    _, info = env.reset(options={"scenario": "lemniscate"})
    assert np.allclose(info["p"], SCENARIOS["lemniscate"].p0) and env.unwrapped.n_steps == 2400
    csv = tmp_path / "square.csv"
    csv.write_text("t,x,y,z\n0,0,0,1\n2,1,0,1\n4,1,1,1\n")
    _, info = env.reset(options={"waypoints": str(csv), "start": "0.5,0,1"})
    assert np.allclose(info["p"], [0.5, 0, 1]) and env.unwrapped.n_steps == 800
    assert np.allclose(info["p_ref"], [0, 0, 1])
    x0 = make_state(p=(1, 2, 3), vehicle=PAPER)
    _, info = env.reset(options={"reference": HelixReference(), "x0": x0, "t_final": 2.0})
    assert np.array_equal(info["state"], x0) and env.unwrapped.n_steps == 400
    toml = tmp_path / "heavy.toml"
    toml.write_text('preset = "paper"\nmass = 1.2\n')
    _, info = env.reset(options={"vehicle": str(toml)})     # as quadmpc run --vehicle FILE.toml
    assert env.unwrapped.task.vehicle.mass == 1.2 and env.unwrapped.task.name == "aggressive"
    assert np.allclose(info["rpm"], math.sqrt(1.2 * 9.81 / (4 * PAPER.k_f)), rtol=1e-12)
    assert env.unwrapped.denormalize_action([1, 1, 1, 1])[0] == PAPER.omega_max
    _, info = env.reset()          # back to the constructor's options
    assert env.unwrapped.task.name == "aggressive" and env.unwrapped.task.vehicle.mass == PAPER.mass


@pytest.mark.parametrize("options, message", [
    ({"scenaro": "aggressive"}, "unknown key 'scenaro'"),
    ({"scenario": "nope"}, "unknown scenario 'nope'"),
    ({"scenario": "attitude"}, "attitude test"),
    ({"scenario": "aggressive", "reference": HelixReference()}, "one of"),
    ({"faults": ["motor9:off@1"]}, r"options\['faults'\]: .*motor9"),
    ({"faults": ["rate:stuck@30"]}, r"options\['faults'\]: .*not before the flight's end"),
    ({"faults": [3]}, r"options\['faults'\]"),
    ({"t_final": -1.0}, "t_final"),
    ({"start": "1,2"}, "start"),
    ({"x0": [0, 0, 0]}, "x0"),
    ({"noise": 0.1}, "noise"),
    ({"sensor_seed": -3}, "sensor_seed"),
    ({"x0": [0.0] * 6 + [1.0, 0, 0, 0] + [0.0] * 3 + [2e4, 2e4, 2e4, np.inf]}, "x0"),
    ({"x0": [0.0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 500.0, 0, 0, 2e4, 2e4, 2e4, 2e4]},
     "initial state cannot be flown.*body rate"),
])
def test_bad_options_are_one_clear_error(options, message):
    env = gymnasium.make(TRACK)
    with pytest.raises(ValueError, match=message):
        env.reset(options=options)


def test_reset_options_pass_through_gymnasium_wrappers():
    from gymnasium.wrappers import ClipAction, NormalizeObservation, RecordEpisodeStatistics, TimeLimit
    env = RecordEpisodeStatistics(NormalizeObservation(ClipAction(TimeLimit(gymnasium.make(TRACK), 30))))
    expert = qg.ExpertPolicy(env, "pid-ff")
    for scenario in ("lemniscate", "aggressive"):
        obs, info = env.reset(seed=0, options={"scenario": scenario})
        assert env.unwrapped.task.name == scenario
        assert np.allclose(info["p"], SCENARIOS[scenario].p0)
        for k in range(30):
            action = expert(obs, info) if k % 2 else expert.predict(env.unwrapped.observation)[0]
            obs, _, terminated, truncated, info = env.step(action)
        assert truncated and not terminated and info["step"] == 30 and "episode" in info


def test_a_failed_reset_leaves_no_episode_to_step():
    env = gymnasium.make(TRACK).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="initial state cannot be flown"):
        env.reset(options={"x0": [0.0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 500.0, 0, 0, 2e4, 2e4, 2e4, 2e4]})
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(4, dtype=np.float32))


def test_noise_and_disturbance_options_act_on_the_flight():
    hover = np.full(4, -0.26, dtype=np.float32)
    push = Disturbance(force_W=lambda t: np.array([0.98, 0.0, 0.0]))   # 1 m/s^2 along x
    env = gymnasium.make(TRACK)
    _, quiet_info = env.reset(options={"scenario": "aggressive"})
    for _ in range(100):
        _, _, _, _, quiet = env.step(hover)
    env.reset(options={"scenario": "aggressive", "disturbance": push})
    for _ in range(100):
        _, _, _, _, pushed = env.step(hover)
    dx = pushed["p"][0] - quiet["p"][0]
    assert dx == pytest.approx(0.5 * 1.0 * 0.5 ** 2, rel=1e-3)          # x = a t^2 / 2 after 0.5 s
    obs_quiet, _ = env.reset(seed=1, options={"scenario": "aggressive"})
    obs_noisy, _ = env.reset(seed=1, options={"scenario": "aggressive", "noise": TABLE6})
    err = obs_noisy[:3] - obs_quiet[:3]
    assert np.all(np.abs(err) <= TABLE6.position * (1 + 1e-6)) and np.any(err != 0)


def test_sensor_seed_takes_the_uniforms_of_simulates_stream():
    from quadmpc.sensors import rng_streams
    env = gymnasium.make(TRACK).unwrapped
    options = {"scenario": "aggressive-disturbed", "sensor_seed": 9}
    env.reset(seed=0, options=options)
    m0 = env.measurement
    env.reset(seed=1, options=options)
    m1 = env.measurement
    env.reset(seed=0, options={"scenario": "aggressive-disturbed"})
    m_own = env.measurement
    e = rng_streams(9, 1)[0].uniform(-1, 1, size=15)              # simulate(seed=9)'s first step
    assert np.array_equal(m0.p_W, m1.p_W) and np.array_equal(m0.R_WB, m1.R_WB)   # not np_random's
    assert np.allclose(m0.p_W, SCENARIOS["aggressive-disturbed"].p0 + TABLE6.position * e[0:3], rtol=0, atol=1e-15)
    assert np.allclose(m0.w_B, TABLE6.rate * e[12:15], rtol=0, atol=1e-15)
    assert not np.array_equal(m_own.p_W, m0.p_W)


# ---------------------------------------------------------------------------------------
# The example
# ---------------------------------------------------------------------------------------
def test_the_expert_dataset_example_writes_its_npz(tmp_path):
    out = tmp_path / "out" / "expert.npz"
    run = subprocess.run([sys.executable, str(ROOT / "examples" / "gym_expert_dataset.py"), "--episodes", "2",
                          "--quick", "--out", str(out.parent)], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    data = np.load(out)
    n = 2 * 50
    assert data["obs"].shape == (n, 58) and data["obs"].dtype == np.float32
    assert data["action"].shape == (n, 4) and np.all(np.abs(data["action"]) <= 1)
    assert data["reward"].shape == (n,) and np.array_equal(data["episode"], np.repeat([0, 1], 50))
    returns = [data["reward"][data["episode"] == k].sum() for k in range(2)]
    assert np.allclose(data["returns"], returns)
    assert all(f"episode {k}: return {r:.2f}" in run.stdout for k, r in enumerate(returns))
