"""The vector environment: N worlds stepped in one compiled call, each world a single environment.

Skipped only when gymnasium is not installed. What must hold: world i of
``make_vec(..., vectorization_mode="vector_entry_point")`` is, bit for bit, world i of gymnasium's
own ``SyncVectorEnv`` over single environments (seeded ``seed + i``, NEXT_STEP autoreset, its info
dict of arrays and ``_key`` masks), through terminations and autoresets, whatever the number of
threads; the VectorEnv contract (spaces, shapes, dtypes, metadata, errors) holds.
"""
import importlib.util

import numpy as np
import pytest

if importlib.util.find_spec("gymnasium") is None:  # any other import problem is a failure
    pytest.skip("gymnasium is not installed: pip install 'quadmpc[gym]'", allow_module_level=True)

import gymnasium  # noqa: E402
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402
from gymnasium.vector.utils import batch_space  # noqa: E402

import quadmpc.gym as qg  # noqa: E402
from quadmpc.sensors import TABLE6  # noqa: E402

TRACK, HOVER = qg.ENV_IDS
N = 4
KW = dict(max_rate=100.0, start_spread=qg.StartSpread(0.1, 0.1, 0.1, 0.1), options={"t_final": 0.2, "noise": TABLE6})
"""Short episodes (40 steps) from a random start (12 draws per reset) with Table 6's observation
errors (the pre-drawn sensor uniforms come from each world's generator too), and a rate limit the
rolling action of world 0 exceeds within them."""
STEPS = 90


def _actions(vec, k):
    """World 0 rolling (in ``motors`` two motors full, two off: it spins up past the rate limit and
    terminates), world 1 a non-finite action at steps 15 and 55 (it terminates at once), the others
    near hover with a per-world, per-step wobble (they truncate at t_final); float32 like the
    action space."""
    a = np.full((vec.num_envs, 4), -0.257, np.float32)
    a[1:] += (0.01 * np.sin(k + np.arange(1, vec.num_envs)))[:, None].astype(np.float32)
    a[0] = (1.0, 1.0, -1.0, -1.0)
    if k in (15, 55):
        a[1, 2] = np.nan
    return a


def _same(x, y):
    """Bit for bit: same dtype and shape, equal entries (NaN equal to NaN)."""
    x, y = np.asarray(x), np.asarray(y)
    assert x.dtype == y.dtype and x.shape == y.shape, (x.dtype, y.dtype, x.shape, y.shape)
    if x.dtype == object:
        return all(a == b for a, b in zip(x.tolist(), y.tolist()))
    return np.array_equal(x, y, equal_nan=x.dtype.kind == "f")


def _same_infos(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        assert _same(a[k], b[k]), k


def _run(vec, steps, seed=7):
    """[(obs, reward, terminated, truncated, info)] of a reset and ``steps`` steps."""
    obs, info = vec.reset(seed=seed)
    out = [(obs, None, None, None, info)]
    for k in range(steps):
        out.append(vec.step(_actions(vec, k)))
    return out


@pytest.mark.parametrize("mode", ["motors", "ctbr"])
def test_each_world_is_a_single_environment_seeded_seed_plus_i_through_termination_and_autoreset(mode):
    vec = gymnasium.make_vec(HOVER, num_envs=N, vectorization_mode="vector_entry_point", action_mode=mode,
                             parallel=mode == "motors", **KW)    # the parallel and the one-thread loop
    ref = gymnasium.make_vec(HOVER, num_envs=N, vectorization_mode="sync", action_mode=mode, **KW)
    assert isinstance(vec.unwrapped, qg.QuadrotorVectorEnv) and isinstance(ref, SyncVectorEnv)
    ours, theirs = _run(vec, STEPS), _run(ref, STEPS)
    for (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) in zip(ours, theirs):
        assert _same(o1, o2)
        if r1 is not None:
            assert _same(r1, r2) and _same(te1, te2) and _same(tr1, tr2)
        _same_infos(i1, i2)
    # the episode had what it must cover: world 0 terminated, the others truncated, both autoreset
    terminated = np.array([s[2] for s in ours[1:]])
    truncated = np.array([s[3] for s in ours[1:]])
    assert terminated[:, 1].sum() == 2 and truncated[:, 2:].sum() >= 2 * (N - 2)
    assert not terminated[:, 2:].any()
    reasons = [s[4]["termination_reason"] for s in ours[1:]]
    assert any(r[1].endswith("non-finite motor command") for r in reasons)
    if mode == "motors":
        assert terminated[:, 0].sum() >= 2 and any(r[0].startswith("diverged at") for r in reasons)
    # and world 2 is literally gymnasium.make's single environment reset with seed 7 + 2
    single = gymnasium.make(HOVER, action_mode=mode, **KW)
    obs, info = single.reset(seed=9)
    assert _same(obs, ours[0][0][2])
    for k in range(STEPS):
        if k and (ours[k][2][2] or ours[k][3][2]):
            obs, info = single.reset()
            reward = 0.0
        else:
            obs, reward, _, _, info = single.step(_actions(vec, k)[2])
        assert _same(obs, ours[k + 1][0][2]) and reward == ours[k + 1][1][2]
        assert _same(info["state"], ours[k + 1][4]["state"][2])
    vec.close()
    ref.close()
    single.close()


def test_worlds_do_not_depend_on_the_number_of_threads():
    numba = pytest.importorskip("numba")
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread only: nothing to compare")
    before = numba.get_num_threads()
    runs = []
    try:
        for threads in (1, 2):
            numba.set_num_threads(threads)
            vec = gymnasium.make_vec(HOVER, num_envs=8, vectorization_mode="vector_entry_point", parallel=True, **KW)
            runs.append(_run(vec, 16))
    finally:
        numba.set_num_threads(before)
    for a, b in zip(*runs):
        assert _same(a[0], b[0])
        _same_infos(a[4], b[4])


def test_the_vector_env_keeps_gymnasiums_vector_contract():
    vec = gymnasium.make_vec(TRACK, num_envs=3, vectorization_mode="vector_entry_point", options={"t_final": 0.05})
    raw = vec.unwrapped
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.num_envs == 3
    assert vec.observation_space == batch_space(vec.single_observation_space, 3)
    assert vec.action_space == batch_space(vec.single_action_space, 3)
    single = gymnasium.make(TRACK)
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((3, 4), np.float32))
    obs, info = vec.reset(seed=0)
    assert obs in vec.observation_space and obs.dtype == np.float32
    for k, v in info.items():
        if not k.startswith("_"):
            assert len(v) == 3 and info["_" + k].dtype == np.bool_ and info["_" + k].all(), k
    obs2, reward, terminated, truncated, info = vec.step(vec.action_space.sample())
    assert obs2.shape == (3, vec.single_observation_space.shape[0]) and obs2.dtype == np.float32
    assert reward.shape == (3,) and reward.dtype == np.float64
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_ and terminated.shape == (3,)
    obs3 = vec.step(vec.action_space.sample())[0]
    assert not np.shares_memory(obs, obs2) and not np.shares_memory(obs2, obs3)   # returned data not reused
    with pytest.raises(ValueError, match=r"actions: expected shape \(3, 4\)"):
        vec.step(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2])
    # a partial reset: only the masked world starts again, as SyncVectorEnv does
    ref = gymnasium.make_vec(TRACK, num_envs=3, vectorization_mode="sync", options={"t_final": 0.05})
    mask = np.array([False, True, False])
    for v in (raw, ref):
        v.reset(seed=4)
        a = np.full((3, 4), -0.25, np.float32)
        v.step(a)
        v.step(a)
    o1, i1 = raw.reset(seed=[None, 11, None], options={"reset_mask": mask})
    o2, i2 = ref.reset(seed=[None, 11, None], options={"reset_mask": mask})
    assert _same(o1, o2)
    _same_infos(i1, i2)
    s1, s2 = raw.step(a), ref.step(a)
    for x, y in zip(s1[:4], s2[:4]):
        assert _same(x, y)
    _same_infos(s1[4], s2[4])
    vec.close()
    ref.close()


@pytest.mark.parametrize("controller", ["pid-ff", "proposed"])
def test_the_batched_expert_gives_each_world_the_single_experts_actions(controller):
    """World i's batched expert actions are those of ExpertPolicy on a single environment seeded
    seed + i, bit for bit, through an autoreset (pid-ff: compiled alone; proposed: its MPC plan in
    Python per world at the plan period)."""
    kw = dict(start_spread=qg.StartSpread(0.1, 0.1, 0.1, 0.1), options={"t_final": 0.1, "noise": TABLE6})
    vec = gymnasium.make_vec(HOVER, num_envs=3, vectorization_mode="vector_entry_point", parallel=True, **kw)
    expert = qg.ExpertPolicy(vec, controller=controller)
    assert isinstance(expert, qg.VectorExpertPolicy)
    data = qg.collect(vec, expert, 30, seed=5)
    assert data["truncated"].sum() == 3 and data["valid"].sum() == 3 * 29
    for i in (0, 2):
        single = gymnasium.make(HOVER, **kw)
        one = qg.ExpertPolicy(single, controller=controller)
        obs, info = single.reset(seed=5 + i)
        for k in range(30):
            assert _same(obs, data["obs"][k, i])
            if not data["valid"][k, i]:
                obs, info = single.reset()
                continue
            a = one(obs, info)
            assert _same(a, data["action"][k, i]), (k, i)
            obs, reward, terminated, truncated, info = single.step(a)
            assert reward == data["reward"][k, i]
        single.close()
    vec.close()


def test_the_batched_expert_checks_what_it_is_given():
    vec = gymnasium.make_vec(HOVER, num_envs=2, vectorization_mode="vector_entry_point", action_mode="ctbr")
    with pytest.raises(ValueError, match="'motors' only"):
        qg.ExpertPolicy(vec, controller="pid-ff")
    vec = gymnasium.make_vec(HOVER, num_envs=2, vectorization_mode="vector_entry_point")
    expert = qg.ExpertPolicy(vec, controller="pid-ff")
    obs, info = vec.reset(seed=0)
    vec.step(expert(obs, info))
    with pytest.raises(ValueError, match="latest"):
        expert(obs, info)                  # the reset's info, one step behind
    with pytest.raises(ValueError, match="unknown|known"):
        qg.ExpertPolicy(vec, controller="no-such-controller")


def test_bad_arguments_name_what_is_wrong():
    with pytest.raises(ValueError, match="num_envs"):
        qg.QuadrotorVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="parallel"):
        qg.QuadrotorVectorEnv(num_envs=2, parallel="yes")
    vec = qg.QuadrotorVectorEnv(num_envs=2)
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(seed=0, options={"reset_mask": np.array([1, 0])})


def test_bench_gym_is_one_part_of_the_benchmark():
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-m", "quadmpc.cli", "bench", "--gym", "--aero"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "--gym" in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr


def _reward_t_plus_step(info, terminated):
    return info["t"] + info["step"] + (100.0 if terminated else 0.0)


def test_a_reward_function_sees_each_worlds_own_info():
    kw = dict(reward_fn=_reward_t_plus_step, options={"t_final": 0.02})
    vec = gymnasium.make_vec(TRACK, num_envs=2, vectorization_mode="vector_entry_point", **kw)
    ref = gymnasium.make_vec(TRACK, num_envs=2, vectorization_mode="sync", **kw)
    a = np.full((2, 4), -0.25, np.float32)
    a[1, 0] = np.nan                          # world 1 terminates at once
    for v in (vec, ref):
        v.reset(seed=3)
    for k in range(6):
        r1, r2 = vec.step(a)[1], ref.step(a)[1]
        assert _same(r1, r2), k
    vec.close()
    ref.close()


def test_the_worlds_state_is_one_batch_and_compiled_rows_are_its_rows():
    """Each field of the worlds' state is one (num_envs, ...) array; world i's arrays are its rows,
    and the compiled row views (no reference count) address the same memory as numpy's."""
    from numba import njit

    from quadmpc.gym import _kernel as K

    vec = gymnasium.make_vec(TRACK, num_envs=3, vectorization_mode="vector_entry_point", options={"t_final": 0.05})
    raw = vec.unwrapped
    raw.reset(seed=0)
    c, S, tab = raw.batch
    leaves = [S.x, *S.mb, S.obs, S.info, S.rk4, *S.cmd, tab.E, *tab.fault_work]
    assert all(a.shape[0] == 3 and a.flags.c_contiguous for a in leaves)
    for i, w in enumerate(raw.worlds):
        assert np.shares_memory(w._state.x, S.x[i]) and np.array_equal(w.state, S.x[i])

    @njit
    def mark(tree, i, value):
        r = K.world_row(tree, i)
        r.mb.R_WB[2, 1] = value                 # a 2-d row of a 3-d field
        r.info[K.I_REWARD] = value
        b = K._borrowed(tree)
        b.x[i, 16] = value
        return r.x[5]

    got = mark(S, 2, 7.5)
    assert got == S.x[2, 5]
    assert S.mb.R_WB[2, 2, 1] == 7.5 and S.info[2, K.I_REWARD] == 7.5 and S.x[2, 16] == 7.5
    assert S.mb.R_WB[1, 2, 1] != 7.5 and S.info[1, K.I_REWARD] != 7.5 and S.x[1, 16] != 7.5
    vec.close()


def test_every_world_flies_one_task():
    vec = gymnasium.make_vec(TRACK, num_envs=2, vectorization_mode="vector_entry_point", options={"t_final": 0.05})
    with pytest.raises(ValueError, match="first reset starts every world"):
        vec.reset(seed=0, options={"reset_mask": np.array([True, False])})
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="one task"):
        vec.reset(options={"reset_mask": np.array([True, False]), "t_final": 0.1})
    obs, _ = vec.reset(options={"t_final": 0.1})        # every world at once: a new task
    assert obs.shape == (2, vec.single_observation_space.shape[0])
    raw = vec.unwrapped
    # the new task's reference table: 20 steps of 5 ms, their end and 10 preview points 0.1 s apart
    assert raw.worlds[1].n_steps == 20 and raw.batch[2].D.shape[1] == 20 + 1 + 10 * 20
    # an autoreset flies the constructor's options (t_final 0.05 s), not the reset's: refused, naming the fix
    a = np.full((2, 4), -0.25, np.float32)
    for _ in range(20):
        vec.step(a)
    with pytest.raises(ValueError, match=r"make_vec\(\.\.\., options=\.\.\.\)"):
        vec.step(a)
    vec.close()


_LAYER = """
import numpy as np, quadmpc.gym as qg, numba
vec = qg.QuadrotorVectorEnv(num_envs=2, parallel=True, options={"t_final": 0.02})
vec.reset(seed=0)
vec.step(np.full((2, 4), -0.25))
print(numba.threading_layer())
"""


@pytest.mark.parametrize("chosen", [None, "omp"])
def test_a_parallel_vector_env_selects_workqueue_unless_the_process_chose_a_layer(chosen):
    """OpenMP's spinning threads cost several times the CPU of the work on a shared machine: the
    vector env selects workqueue, and leaves a layer the user set alone."""
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if chosen:
        env["NUMBA_THREADING_LAYER"] = chosen
    done = subprocess.run([sys.executable, "-c", _LAYER], capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-1] == (chosen or qg.vector.THREADING_LAYER)
