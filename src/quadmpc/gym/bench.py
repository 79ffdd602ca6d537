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
