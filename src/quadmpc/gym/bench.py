"""How fast the environment steps, and where the time of a step goes (``quadmpc bench``).

Everything is measured in one process against the compiled loop of
:func:`quadmpc.sim.simulate` on the same flight (``aggressive``, Eq. 45, paper's vehicle):

* ``kernel_compute_us``: the step's arithmetic (command, RK4 substeps, checks, sensor,
  observation, info numbers), the compiled step called from a compiled loop;
* ``kernel_call_us``: the same called once from Python (adds numba's boxing of the arguments);
* ``env_step_us``: ``QuadrotorEnv.step`` (adds the action's conversion, the observation copy and
  the ``info`` dict);
* ``make_step_us``: the environment of ``gymnasium.make`` (adds its wrappers: the order
  enforcer and the passive checker);
* ``vector_env_steps_per_s``: ``gymnasium.make_vec(..., num_envs=2, vectorization_mode="sync")``,
  environment steps (2 per vector step) per second;
* ``loop_step_us``: the compiled loop's wall time per attitude step for each controller
  (the plant, the sensor and the controller, the MPC's plans included).

The actions hold the start's motor speeds (hover), so every step is a full step.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from .._nbvec import NB
from . import _kernel as K

__all__ = ["env_steps_per_second", "format_env_bench"]


@njit(**NB)
def _repeat(action, n, n_steps, h):
    """``n`` compiled steps through the handle (step index wrapping at the episode's end)."""
    for i in range(n):
        K.step_handle(action, i % n_steps, h)


def _per_step(run, n, repeats):
    """Fastest of ``repeats`` timings of ``run(n)``, s per step (a time slice the OS gives
    another process lands on one repeat)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(n)
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def env_steps_per_second(quick=False, controllers=("pid-ff", "proposed")):
    """The environment's speed and its breakdown (see the module docstring); a JSON-ready dict."""
    import gymnasium

    from ..plant import make_state
    from ..references import AggressiveReference
    from ..sim import SimConfig, simulate
    from ..vehicle import PAPER
    from . import ENV_IDS

    n, repeats = (2000, 3) if quick else (4000, 5)
    env = gymnasium.make(ENV_IDS[0])
    raw = env.unwrapped
    raw.reset(seed=0)
    hover = raw.normalize_action(raw.state[13:17])

    def episode_steps(e):
        def run(m):
            e.reset(seed=0)
            for i in range(m):
                e.step(hover)
        return run

    steps = min(n, raw.n_steps)
    make_s = _per_step(episode_steps(env), steps, repeats)
    env_s = _per_step(episode_steps(raw), steps, repeats)
    raw.reset(seed=0)
    a = np.asarray(hover, dtype=np.float64)
    call, handle = raw.compiled_step

    def calls(m):
        for i in range(m):
            call(a, i % raw.n_steps, handle)
    call_s = _per_step(calls, steps, repeats)
    _repeat(a, 10, raw.n_steps, handle)          # compiles
    compute_s = _per_step(lambda m: _repeat(a, m, raw.n_steps, handle), 10 * steps, repeats)
    raw.reset(seed=0)
    info_s = _per_step(lambda m: [raw._info(K.OK) for _ in range(m)], steps, repeats)   # the dict step builds

    vec = gymnasium.make_vec(ENV_IDS[0], num_envs=2, vectorization_mode="sync")
    actions = np.stack([hover, hover])

    def vector_steps(m):
        vec.reset(seed=0)
        for i in range(m):
            vec.step(actions)
    vec_s = _per_step(vector_steps, steps, repeats)
    vec.close()
    env.close()

    loop = {}
    ref = AggressiveReference()
    x0 = make_state(p=(0.0, 0.0, 0.0), vehicle=PAPER)
    t_final = steps * 5e-3
    for name in controllers:
        simulate(PAPER, name, ref, x0, SimConfig(t_final=0.5))   # compiles
        wall = min(simulate(PAPER, name, ref, x0, SimConfig(t_final=t_final)).wall_time for _ in range(repeats))
        loop[name] = 1e6 * wall / steps
    us = lambda s: 1e6 * s  # noqa: E731
    return {"steps_per_s": 1.0 / make_s, "raw_steps_per_s": 1.0 / env_s, "vector_env_steps_per_s": 2.0 / vec_s,
            "kernel_compute_us": us(compute_s), "kernel_call_us": us(call_s), "info_us": us(info_s),
            "env_step_us": us(env_s), "make_step_us": us(make_s), "vector_step_us": us(vec_s),
            "loop_step_us": loop}


def format_env_bench(g):
    """Lines for ``quadmpc bench``'s table."""
    if g is None:
        return ["gymnasium environment: gymnasium not installed (pip install 'quadmpc[gym]')"]
    loop = ", ".join(f"{k} {v:.1f}" for k, v in g["loop_step_us"].items())
    call = g["kernel_call_us"] - g["kernel_compute_us"]
    wrapper = g["env_step_us"] - g["kernel_call_us"]
    checks = g["make_step_us"] - g["env_step_us"]
    return [f"gymnasium env: {g['steps_per_s']:.0f} steps/s (gymnasium.make), {g['raw_steps_per_s']:.0f} unwrapped, "
            f"{g['vector_env_steps_per_s']:.0f} with make_vec(2, sync)",
            f"  one step (us): {g['make_step_us']:.1f} = compiled step {g['kernel_compute_us']:.1f} + numba call "
            f"{call:.1f} + Python step and info {wrapper:.1f} (of which info {g['info_us']:.1f}) + gymnasium "
            f"wrappers {checks:.1f}; compiled loop per attitude step (us): {loop}"]
