"""How fast the environment steps, and where the time of a step goes (``quadmpc bench``).

Everything is measured in one process against the compiled loop of
:func:`quadmpc.sim.simulate` on the same flight (``aggressive``, Eq. 45, paper's vehicle):

* ``kernel_compute_us``: the step's arithmetic (command, RK4 substeps, checks, sensor,
  observation, info numbers), the compiled step called from a compiled loop;
* ``kernel_call_us``: the same called once from Python through its handle (adds numba's call);
  ``named_tuples_dispatched_us`` and ``named_tuples_entry_point_us`` the same with the three
  named tuples as arguments, through the dispatcher and through the compiled entry point (the
  alternatives the handle replaces);
* ``env_step_us``: ``QuadrotorEnv.step`` (adds the action's conversion, the observation copy and
  the ``info`` dict);
* ``make_step_us``: the environment of ``gymnasium.make`` (adds its wrappers: the order
  enforcer and the passive checker);
* ``vector_env_steps_per_s``: ``gymnasium.make_vec(..., num_envs=2, vectorization_mode="sync")``,
  environment steps (2 per vector step) per second;
* ``loop_step_us``: the compiled loop's wall time per attitude step for each controller
  (the plant, the sensor and the controller, the MPC's plans included), and ``env_over_loop``
  the compiled step's time over it.

The actions hold the start's motor speeds (hover), so every step is a full step.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit, typeof

from .._nbvec import NB
from . import _kernel as K

__all__ = ["env_steps_per_second", "format_env_bench"]


@njit(**NB)
def _repeat(action, n, n_steps, h):
    """``n`` compiled steps through the handle (step index wrapping at the episode's end)."""
    for i in range(n):
        K.step_handle(action, i % n_steps, h)


def _fastest(runs, repeats):
    """{name: fastest of ``repeats`` timings of ``run()``, s per step} for ``runs`` = {name: (run,
    steps)}, the repeats interleaved: on a shared machine a time slice the OS gives another
    process, or a busy spell, lands on one repeat of each rather than on every repeat of one."""
    best = {name: np.inf for name in runs}
    for _ in range(repeats):
        for name, (run, n) in runs.items():
            t0 = time.perf_counter()
            run()
            best[name] = min(best[name], (time.perf_counter() - t0) / n)
    return best


def env_steps_per_second(quick=False, controllers=("pid-ff", "proposed")):
    """The environment's speed and its breakdown (see the module docstring); a JSON-ready dict."""
    import gymnasium

    from ..plant import make_state
    from ..references import AggressiveReference
    from .. import simulate   # the front door: controllers by name
    from ..sim import SimConfig
    from ..vehicle import PAPER
    from . import ENV_IDS

    steps, repeats = (1000, 5) if quick else (4000, 9)
    env = gymnasium.make(ENV_IDS[0])
    raw = env.unwrapped
    raw.reset(seed=0)
    hover = raw.normalize_action(raw.state[13:17])
    a = np.asarray(hover, dtype=np.float64)
    call, handle = raw.compiled_step
    vec = gymnasium.make_vec(ENV_IDS[0], num_envs=2, vectorization_mode="sync")
    actions = np.stack([hover, hover])
    ref = AggressiveReference()
    x0 = make_state(p=(0.0, 0.0, 0.0), vehicle=PAPER)
    t_final = steps * raw.dt

    def episode(e):
        def run():
            e.reset(seed=0)
            for _ in range(steps):
                e.step(hover)
        return run

    def calls():
        for i in range(steps):
            call(a, i, handle)

    consts, state, tables = raw.kernel_arguments
    K.env_step(a, 0, consts, state, tables)
    sig = tuple(typeof(v) for v in (a, 0, consts, state, tables))
    entry = K.env_step.overloads[sig].entry_point

    def tuples_dispatched():       # the alternatives the handle replaces (docs/design/gymnasium.md "A step is one attitude step, in one compiled call")
        for i in range(steps):
            K.env_step(a, i, consts, state, tables)

    def tuples_entry():
        for i in range(steps):
            entry(a, i, consts, state, tables)

    def infos():
        for _ in range(steps):
            raw._info(K.OK)        # the dict step builds

    def vector():
        vec.reset(seed=0)
        for _ in range(steps):
            vec.step(actions)

    def flight(name):
        return lambda: simulate(PAPER, name, ref, x0, SimConfig(t_final=t_final))

    _repeat(a, 10, raw.n_steps, handle)                       # compiles
    for name in controllers:
        simulate(PAPER, name, ref, x0, SimConfig(t_final=0.5))   # compiles
    runs = {"make": (episode(env), steps), "env": (episode(raw), steps), "call": (calls, steps),
            "compute": (lambda: _repeat(a, 10 * steps, raw.n_steps, handle), 10 * steps),
            "info": (infos, steps), "vector": (vector, steps), "tuples dispatched": (tuples_dispatched, steps),
            "tuples entry": (tuples_entry, steps)}
    runs.update({f"loop {name}": (flight(name), steps) for name in controllers})
    best = _fastest(runs, repeats)
    vec.close()
    env.close()
    us = {name: 1e6 * s for name, s in best.items()}
    return {"steps_per_s": 1e6 / us["make"], "raw_steps_per_s": 1e6 / us["env"],
            "vector_env_steps_per_s": 2e6 / us["vector"], "kernel_compute_us": us["compute"],
            "kernel_call_us": us["call"], "info_us": us["info"], "env_step_us": us["env"],
            "make_step_us": us["make"], "vector_step_us": us["vector"],
            "named_tuples_dispatched_us": us["tuples dispatched"], "named_tuples_entry_point_us": us["tuples entry"],
            "loop_step_us": {name: us[f"loop {name}"] for name in controllers},
            "env_over_loop": {name: us["compute"] / us[f"loop {name}"] for name in controllers}}


def format_env_bench(g):
    """Lines for ``quadmpc bench``'s table."""
    if g is None:
        return ["gymnasium environment: gymnasium not installed (pip install 'quadmpc[gym]')"]
    loop = ", ".join(f"{k} {v:.1f} ({g['env_over_loop'][k]:.2f} x)" for k, v in g["loop_step_us"].items())
    call = g["kernel_call_us"] - g["kernel_compute_us"]
    wrapper = g["env_step_us"] - g["kernel_call_us"]
    checks = g["make_step_us"] - g["env_step_us"]
    border = (f"  the step's arguments as named tuples instead of the handle (us): "
              f"{g['named_tuples_dispatched_us']:.1f} through the dispatcher, "
              f"{g['named_tuples_entry_point_us']:.1f} through the entry point")
    return [f"gymnasium env: {g['steps_per_s']:.0f} steps/s (gymnasium.make), {g['raw_steps_per_s']:.0f} unwrapped, "
            f"{g['vector_env_steps_per_s']:.0f} with make_vec(2, sync)",
            f"  one step (us): {g['make_step_us']:.1f} = compiled step {g['kernel_compute_us']:.1f} + numba call "
            f"{call:.1f} + Python step and info {wrapper:.1f} (of which info {g['info_us']:.1f}) + gymnasium "
            f"wrappers {checks:.1f}",
            f"  compiled loop per attitude step (us), and the compiled step's share of it: {loop}; "
            f"make_vec(2) step {g['vector_step_us']:.1f} us", border]


# ---------------------------------------------------------------------------------------
# Many worlds: the vector environment, the batched expert, crazyflow
# ---------------------------------------------------------------------------------------
VECTOR_SIZES = (1, 64, 1024)
"""``num_envs`` of the vector environment's benchmark."""


def vector_steps_per_second(quick=False, sizes=VECTOR_SIZES, expert_envs=1024, controller="pid-ff"):
    """Env-steps per second of :class:`~quadmpc.gym.QuadrotorVectorEnv` at each of ``sizes``
    (``quadmpc/Track-v0``, ``motors``, 200 Hz with RK4 at 1 kHz inside, hover actions), beside the
    single environment (``QuadrotorEnv.step``, unwrapped) in the same process, timings interleaved,
    the fastest of the repeats; the reset's cost per world; the batched expert's data set
    (:func:`quadmpc.gym.collect` of ``quadmpc/Hover-v0`` with ``expert_envs`` worlds, the initial
    reset excluded, autoresets included) in steps per second; and, when crazyflow is installed, its
    simulator on the same rates (:func:`crazyflow_steps_per_second`). A JSON-ready dict."""
    import os

    import gymnasium
    import numba

    from . import ENV_IDS, ExpertPolicy

    repeats = 3 if quick else 5
    vector_steps = 4 if quick else 20       # per repeat at the largest size; more for smaller ones
    single = gymnasium.make(ENV_IDS[0]).unwrapped
    single.reset(seed=0)
    hover = single.normalize_action(single.state[13:17])
    n_single = 2000 if quick else 4000
    runs, envs = {}, {}

    def single_run():
        single.reset(seed=0)
        for _ in range(n_single):
            single.step(hover)

    runs["single"] = (single_run, n_single)
    for n in sizes:
        vec = gymnasium.make_vec(ENV_IDS[0], num_envs=n, vectorization_mode="vector_entry_point")
        actions = np.tile(hover, (n, 1))
        steps = max(vector_steps, (vector_steps * max(sizes)) // n)
        vec.reset(seed=0)
        vec.step(actions)                    # compiles

        def run(vec=vec, actions=actions, steps=steps):
            for _ in range(steps):     # autoresets included (Track-v0 truncates after 4000 steps)
                vec.step(actions)

        runs[f"vector {n}"] = (run, n * steps)
        envs[n] = vec
    big = envs[max(sizes)].unwrapped
    calls = 10

    def kernel(parallel):
        fn = K.step_worlds if parallel else K.step_worlds_serial
        a = np.ascontiguousarray(np.tile(hover, (big.num_envs, 1)), dtype=np.float64)
        on = np.ones(big.num_envs, bool)
        codes = np.zeros(big.num_envs, np.int64)
        chunks = numba.get_num_threads() if parallel else 1
        fn(a, np.zeros(big.num_envs, np.int64), on, codes, big.kernel_box, chunks)   # compiles

        def run():
            ks = np.zeros(big.num_envs, np.int64)     # from step 0: the episode's tables are not left
            for _ in range(calls):
                fn(a, ks, on, codes, big.kernel_box, chunks)
        return run

    runs["kernel serial"] = (kernel(False), calls * big.num_envs)
    runs["kernel parallel"] = (kernel(True), calls * big.num_envs)
    best = _fastest(runs, repeats)
    cpu = {}                       # the process's CPU time of the same calls: what the threads did
    for name in ("kernel serial", "kernel parallel"):
        run, count = runs[name]
        cpu[name] = np.inf
        for _ in range(repeats):
            c0 = time.process_time()
            run()
            cpu[name] = min(cpu[name], (time.process_time() - c0) / count)
    out = {"single_env_steps_per_s": 1.0 / best["single"],
           "kernel_us_per_world": {"one_thread": 1e6 * best["kernel serial"],
                                   "parallel": 1e6 * best["kernel parallel"], "num_envs": big.num_envs,
                                   "one_thread_cpu": 1e6 * cpu["kernel serial"],
                                   "parallel_cpu": 1e6 * cpu["kernel parallel"]},
           "vector_env_steps_per_s": {str(n): 1.0 / best[f"vector {n}"] for n in sizes}}
    out["vector_over_single"] = {k: v / out["single_env_steps_per_s"] for k, v in out["vector_env_steps_per_s"].items()}
    big = envs[max(sizes)]
    big.reset(seed=0)
    t0 = time.perf_counter()
    big.reset(seed=1)
    out["reset_us_per_world"] = 1e6 * (time.perf_counter() - t0) / max(sizes)
    for vec in envs.values():
        vec.close()
    # the batched expert's data set
    vec = gymnasium.make_vec(ENV_IDS[1], num_envs=expert_envs, vectorization_mode="vector_entry_point")
    expert = ExpertPolicy(vec, controller=controller)
    from .expert import collect
    collect(vec, expert, 2, seed=0)          # compiles, builds the controllers
    steps = 10 if quick else 50
    best_rate = 0.0
    for r in range(repeats):
        obs, info = vec.reset(seed=r)
        t0 = time.perf_counter()
        for _ in range(steps):
            obs, _, _, _, info = vec.step(expert(obs, info))
        best_rate = max(best_rate, expert_envs * steps / (time.perf_counter() - t0))
    ks = vec.unwrapped.step_indices
    expert.act_all(ks)
    act_wall = act_cpu = np.inf           # the expert's step alone (no episode starts), wall and CPU
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(10):
            expert.act_all(ks)
        act_wall = min(act_wall, (time.perf_counter() - t0) / (10 * expert_envs))
        act_cpu = min(act_cpu, (time.process_time() - c0) / (10 * expert_envs))
    vec.close()
    out["expert"] = {"controller": controller, "num_envs": expert_envs, "steps_per_s": best_rate,
                     "act_us_per_world": 1e6 * act_wall, "act_cpu_us_per_world": 1e6 * act_cpu}
    out["crazyflow"] = crazyflow_steps_per_second(max(sizes), quick)
    if out["crazyflow"] is not None and "error" not in out["crazyflow"]:
        ours = out["vector_env_steps_per_s"][str(max(sizes))]
        out["crazyflow"]["ours_over_crazyflow"] = ours / out["crazyflow"]["steps_per_s"]
    out["threads"], out["threading_layer"] = numba.get_num_threads(), numba.threading_layer()
    out["load_average"] = list(os.getloadavg())
    return out


_CRAZYFLOW = r"""
import json, sys, time, warnings
import numpy as np
import jax, jax.numpy as jnp
from crazyflow.sim import Sim
n_worlds, steps, repeats = (int(v) for v in sys.argv[1:4])
with warnings.catch_warnings():
    warnings.simplefilter("ignore")            # MuJoCo's scene-spec warning
    sim = Sim(n_worlds=n_worlds, freq=1000, integrator="rk4", control="rotor_vel")
p = sim.data.params
c0, c1, c2 = (float(v) for v in np.asarray(p.rpm2thrust).reshape(-1)[:3])
weight = float(np.asarray(p.mass).reshape(-1)[0]) * 9.81 / 4.0
hover = (-c1 + np.sqrt(c1 * c1 - 4.0 * c2 * (c0 - weight))) / (2.0 * c2)   # c0 + c1 w + c2 w^2 = m g / 4
cmd = jnp.asarray(np.full((n_worlds, 1, 4), hover), dtype=jnp.float32)
sim.rotor_vel_control(cmd)
sim.step(5)
jax.block_until_ready(sim.data.states.pos)
best = 0.0
for _ in range(repeats):
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.rotor_vel_control(cmd)
        sim.step(5)
    jax.block_until_ready(sim.data.states.pos)
    best = max(best, n_worlds * steps / (time.perf_counter() - t0))
from importlib.metadata import version
print(json.dumps({"version": version("crazyflow"), "jax": jax.__version__, "device": str(jax.devices()[0]),
                  "n_worlds": n_worlds, "steps_per_s": best, "hover_rpm": float(hover)}))
"""


def crazyflow_steps_per_second(n_worlds, quick=False):
    """crazyflow's simulator (JAX, on the CPU) on the rates of the vector benchmark: ``n_worlds``
    worlds, rotor-speed commands held for one 200 Hz step of 5 RK4 steps at 1 kHz
    (``Sim(freq=1000, integrator="rk4", control="rotor_vel")``, ``step(5)`` per command, at its
    drone's hover speed), in env-steps (200 Hz steps) per second, the fastest of the repeats after
    compilation; None when crazyflow is not installed. Its step integrates the dynamics alone: no
    sensor, no checks, no observation or reward, so the ratio flatters it. It runs in a child
    process on this machine right after the quadmpc figures: crazyflow needs ``SCIPY_ARRAY_API=1``
    before scipy is first imported, and quadmpc has imported it."""
    import importlib.util
    import json
    import os
    import subprocess
    import sys
    if importlib.util.find_spec("crazyflow") is None:
        return None
    steps, repeats = (10, 3) if quick else (50, 5)
    env = dict(os.environ, SCIPY_ARRAY_API="1", JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", _CRAZYFLOW, str(n_worlds), str(steps), str(repeats)], env=env,
                          capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": tail}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _version(dist):
    from importlib.metadata import version
    return version(dist)


def format_vector_bench(v):
    """Lines for ``quadmpc bench --gym``'s vector part."""
    if v is None:
        return []
    sizes = ", ".join(f"{n}: {r:,.0f} ({v['vector_over_single'][n]:.1f} x)"
                      for n, r in v["vector_env_steps_per_s"].items())
    e = v["expert"]
    lines = [f"vector env (make_vec vector_entry_point, motors, 200 Hz, RK4 1 kHz), env-steps/s by num_envs: {sizes}; "
             f"single env {v['single_env_steps_per_s']:,.0f} steps/s",
             f"  step_worlds alone at {v['kernel_us_per_world']['num_envs']} worlds: "
             f"{v['kernel_us_per_world']['one_thread']:.2f} us per world on one thread, "
             f"{v['kernel_us_per_world']['parallel']:.2f} in parallel (process CPU time "
             f"{v['kernel_us_per_world']['one_thread_cpu']:.2f} / {v['kernel_us_per_world']['parallel_cpu']:.2f})",
             f"  reset {v['reset_us_per_world']:.0f} us per world; {v['threads']} threads ({v['threading_layer']}); "
             f"load average {v['load_average'][0]:.1f}",
             f"  batched expert ({e['controller']}, Hover-v0, {e['num_envs']} envs): {e['steps_per_s']:,.0f} steps/s; "
             f"its step alone {e['act_us_per_world']:.2f} us per world (process CPU time {e['act_cpu_us_per_world']:.2f})"]
    c = v["crazyflow"]
    lines.append("  crazyflow: not installed (pip install crazyflow)" if c is None else
                 f"  crazyflow: failed ({c['error']})" if "error" in c else
                 f"  crazyflow {c['version']} (jax {c['jax']}, {c['device']}, {c['n_worlds']} worlds, rotor_vel, "
                 f"RK4 1 kHz): {c['steps_per_s']:,.0f} env-steps/s; quadmpc / crazyflow {c['ours_over_crazyflow']:.2f}")
    return lines
