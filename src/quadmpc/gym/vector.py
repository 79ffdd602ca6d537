"""N quadrotor worlds stepped in one compiled call: a ``gymnasium.vector.VectorEnv``.

``gymnasium.make_vec("quadmpc/Track-v0", num_envs=N, vectorization_mode="vector_entry_point")``
(or ``"quadmpc/Hover-v0"``) gives a :class:`QuadrotorVectorEnv`: world ``i`` is a
:class:`~quadmpc.gym.QuadrotorEnv` with the same arguments, reset with ``seed + i``. The worlds'
state is one batch: each field of ``_kernel.EnvState`` an array with a leading world axis
(``_kernel.batched``), and one ``step`` flies every world's attitude step in one call of
``_kernel.step_worlds``, the single environment's compiled step (``_kernel.env_step``) on row
``i`` of each field, in a ``prange`` over ranges of worlds. So world ``i``'s observations, rewards
and infos are those of a single environment seeded ``seed + i`` flown with the same actions, bit
for bit.

Autoreset: gymnasium's ``AutoresetMode.NEXT_STEP`` (``metadata["autoreset_mode"]``), as its
own vector environments by default: the ``step`` after a world's episode ends resets that
world (its action is ignored; reward 0, not terminated, not truncated, the reset's observation
and info). The reset is the single environment's, in Python, per world that ended (its own
generator, no new seed: the draws continue its stream).

``info`` is a dict of arrays with a leading world axis and a ``_key`` mask per key, the keys and
dtypes gymnasium's ``SyncVectorEnv`` builds from the single environment's infos.
"""
from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
import numba
from numba import typed

from ..interfaces import Measurement
from ..sim.check import flight_status
from . import _kernel as K
from .env import QuadrotorEnv, _entry_point

__all__ = ["QuadrotorVectorEnv", "PARALLEL_FROM", "THREADING_LAYER"]

PARALLEL_FROM = 256
"""Worlds from which :class:`QuadrotorVectorEnv` steps them in parallel by default
(docs/design/gymnasium.md "Vector environment")."""

THREADING_LAYER = "workqueue"
"""numba's threading layer a parallel vector environment selects when the process has not chosen
one (no ``NUMBA_THREADING_LAYER``, no parallel kernel run yet): on a loaded machine OpenMP's
waiting threads spin and took 3-4 times the CPU time of one thread for the same worlds
(docs/design/gymnasium.md "Vector environment: batched state"). It does not take parallel
kernels launched from two Python threads at once; set ``NUMBA_THREADING_LAYER`` to choose another."""


def _select_threading_layer():
    """:data:`THREADING_LAYER` unless the process chose a layer or already started one."""
    import os

    from numba.np.ufunc import parallel as P
    if "NUMBA_THREADING_LAYER" in os.environ or P._is_initialized or numba.config.THREADING_LAYER != "default":
        return
    numba.config.THREADING_LAYER = THREADING_LAYER


class QuadrotorVectorEnv(VectorEnv):
    """``num_envs`` :class:`~quadmpc.gym.QuadrotorEnv` worlds, stepped together in compiled code.

    Parameters
    ----------
    num_envs : int
        Worlds (>= 1).
    parallel : bool or None
        Step the worlds in parallel over numba's threads; None: when there are at least
        :data:`PARALLEL_FROM` worlds (a parallel region's start costs more than a few worlds).
    **kwargs
        :class:`~quadmpc.gym.QuadrotorEnv`'s arguments, the same for every world.

    Every world flies the same task (``reset(options=...)`` sets it for every world reset); the
    task's tables (the reference, disturbance and wind at the RK4 stage times) are computed once
    and shared. Each world keeps its own state (its rows of the batch), its sensor uniforms and its
    generator.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs=1, parallel=None, **kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs: expected an integer >= 1, got {num_envs!r}")
        kwargs.pop("max_episode_steps", None)     # the episode's length is the task's (t_final)
        first = QuadrotorEnv(**kwargs)
        self.num_envs = int(num_envs)
        self._worlds = [first] + [first._twin() for _ in range(self.num_envs - 1)]
        self.render_mode = None
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.action_mode, self.dt, self.dt_physics = first.action_mode, first.dt, first.dt_physics
        self.layout, self.reward_weights, self.reward_fn = first.layout, first.reward_weights, first.reward_fn
        n = self.num_envs
        self._batch = None                        # (EnvConstants, EnvState, EnvTables) of the worlds
        self._box = None                          # the typed list of it the kernels open
        self._codes = np.zeros(n, np.int64)
        self._ks = np.zeros(n, np.int64)
        self._n_steps = np.zeros(n, np.int64)
        self._episode_counts = np.zeros(n, np.int64)
        self._ok = np.full(n, "ok", dtype=object)    # termination_reason while the episodes run
        self._ended = np.zeros(n, bool)           # episodes that ended at the last step (NEXT_STEP)
        self._started = False
        self._keys = first._info_keys
        if parallel not in (None, True, False):
            raise ValueError(f"parallel: expected True, False or None, got {parallel!r}")
        self.parallel = self.num_envs >= PARALLEL_FROM if parallel is None else bool(parallel)
        if self.parallel:
            _select_threading_layer()

    # ------------------------------------------------------------------------------
    # The VectorEnv API
    # ------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """Reset every world (or those of ``options["reset_mask"]``, a bool array (num_envs,)):
        world ``i`` as ``QuadrotorEnv.reset(seed=seed + i, options=options)`` (``seed`` an int; a
        list gives each world's seed; None continues each world's generator)."""
        n = self.num_envs
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
            raise ValueError(f"options['reset_mask']: expected a bool array of shape ({n},) with a True, got {mask!r}")
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed: expected an int, None or {n} seeds (one per world), got {len(seeds)}")
        if not self._started and not mask.all():
            raise ValueError("options['reset_mask']: the first reset starts every world")
        shared = None
        self._resetting_all, self._autoresetting = bool(mask.all()), False
        for i in np.flatnonzero(mask):
            w = self._worlds[i]
            if shared is not None:
                w._built = shared                  # the task's tables, computed once
            self._start_world(i, seeds[i], options or None)
            shared = w._built
        self._observe(mask)
        self._ended[mask] = False
        self._started = True
        return self._S.obs.copy(), self._infos(mask)

    def step(self, actions):
        """One attitude step of every world (``actions`` (num_envs, 4) in [-1, 1], clipped; float64
        flown as given); the worlds whose episode ended at the previous step are reset instead."""
        if not self._started:
            raise RuntimeError("step: call reset() first")
        a = np.ascontiguousarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 4):
            raise ValueError(f"actions: expected shape ({self.num_envs}, 4), got {a.shape}")
        restart = self._ended.copy()
        active = ~restart
        self._entry(a, self._ks, active, self._codes, self._box, numba.get_num_threads() if self.parallel else 1)
        if restart.any():
            self._resetting_all, self._autoresetting = False, True
            for i in np.flatnonzero(restart):
                self._start_world(i, None, None)
            self._observe(restart)
        info = self._S.info
        terminated = active & (self._codes != K.OK)
        truncated = active & ~terminated & (self._ks == self._n_steps)
        if self.reward_fn is None:
            rewards = np.where(terminated, -self.reward_weights.termination_penalty, info[:, K.I_REWARD])
        else:
            rewards = np.zeros(self.num_envs)
            for i in np.flatnonzero(active):
                w = self._worlds[i]
                rewards[i] = float(self.reward_fn(w._info(int(self._codes[i])), bool(terminated[i])))
        rewards[restart] = 0.0
        self._ended = terminated | truncated
        return self._S.obs.copy(), rewards, terminated, truncated, self._infos(np.ones(self.num_envs, bool))

    def close_extras(self, **kwargs):
        for w in self._worlds:
            w.close()

    # ------------------------------------------------------------------------------
    # Worlds
    # ------------------------------------------------------------------------------
    def _start_world(self, i, seed, options):
        """World ``i``'s reset (the single environment's draws and initial numbers), copied into its
        rows of the batch (allocated at the first reset, and again when a reset of every world
        changes the task's layout)."""
        w = self._worlds[i]
        state, tables, _ = w._episode(seed, options)
        new = K.leaves((state, tables.E, tables.fault_work))
        if self._batch is None or w._in_use is not self._task or _layout(new) != self._layout:
            self._allocate(w, state, tables)
        for row, a in zip(self._rows[i], new):
            row[...] = a
        self._ks[i] = 0
        self._n_steps[i] = w.n_steps
        self._episode_counts[i] = w.episode

    def _allocate(self, w, state, tables):
        """The batch of ``w``'s task: its state and its sensor and fault tables with a leading world
        axis, one allocation per field; every world's ``_state`` becomes its rows."""
        if self._batch is not None and not self._resetting_all:
            if self._autoresetting:
                raise ValueError("options: an autoreset flies the constructor's options (gymnasium resets without "
                                 "options), and they differ from the task reset(options=...) gave every world; "
                                 "a vector environment's worlds fly one task: give it to make_vec(..., options=...)")
            raise ValueError("options: every world of a vector environment flies one task "
                             "(the same reference, vehicle, disturbance and faults); reset them all together")
        n = self.num_envs
        S = K.batched(state, n)
        tab = tables._replace(E=K.batched(tables.E, n), fault_work=K.batched(tables.fault_work, n))
        self._task, self._S, self._batch = w._in_use, S, (w._consts, S, tab)
        self._box = typed.List([self._batch])
        self._rows = []                           # each world's rows, in K.leaves order
        for j, wj in enumerate(self._worlds):
            wj._state = K.world_row(S, j)
            self._rows.append(K.leaves((wj._state, tab.E[j], K.world_row(tab.fault_work, j))))
        self._layout = _layout(self._rows[0])
        self._entry = _entry_point(K.step_worlds if self.parallel else K.step_worlds_serial,
                                   (np.zeros((n, 4)), self._ks, self._ended, self._codes, self._box, 1))

    def _observe(self, mask):
        """The first observation of the worlds in ``mask`` (just reset), in one compiled call."""
        K.observe_worlds(0, mask, self._codes, self._box)
        bad = np.flatnonzero(mask & (self._codes != K.OK))
        if len(bad):
            raise self._worlds[bad[0]]._unflyable(int(self._codes[bad[0]]))

    def _infos(self, mask):
        """The info dict of the rows in ``mask`` (bool (num_envs,)): SyncVectorEnv's keys, dtypes
        and ``_key`` masks for the single environment's infos."""
        buf, rows = self._S.info, mask
        every = bool(rows.all())
        masks = iter(np.repeat(rows[None], len(self._keys) + 3, axis=0))   # one array per key, in one call
        out = {}
        for k, s, scalar in self._keys:
            col = buf[:, s]
            if k == "step":
                col = col.astype(int)
            elif k == "saturated":
                col = col != 0.0
            else:
                col = col.copy()
            if not every:
                col[~rows] = 0
            out[k], out["_" + k] = col, next(masks)
        state = out["state"]
        out["p"], out["_p"] = state[:, 0:3].copy(), next(masks)
        out["rpm"], out["_rpm"] = state[:, 13:17].copy(), next(masks)
        reasons = self._ok.copy()        # an object array filled element by element costs 20 us per 1024
        if not every:
            reasons[~rows] = None
        for i in np.flatnonzero(rows & (self._codes != K.OK)):
            reasons[i] = flight_status(int(self._codes[i]), float(buf[i, K.I_T]), self._S.value[i],
                                       self._worlds[i]._limits)
        out["termination_reason"], out["_termination_reason"] = reasons, next(masks)
        return out

    # ------------------------------------------------------------------------------
    # What an expert and a benchmark read
    # ------------------------------------------------------------------------------
    @property
    def worlds(self):
        """The worlds' :class:`~quadmpc.gym.QuadrotorEnv` objects (their tasks, references,
        ``normalize_action``); their step index is :attr:`step_indices`, not theirs."""
        return tuple(self._worlds)

    @property
    def step_indices(self):
        """Attitude steps flown in each world's episode (a copy)."""
        return self._ks.copy()

    @property
    def batch(self):
        """``(EnvConstants, EnvState, EnvTables)`` of the worlds: the state, the sensor's uniforms
        and the fault buffers with a leading world axis (``_kernel.batched``), the rest shared."""
        return self._batch

    @property
    def kernel_box(self):
        """The typed list of :attr:`batch` that ``_kernel.step_worlds`` opens (for benchmarks)."""
        return self._box

    def measurement(self, i):
        """World ``i``'s latest :class:`~quadmpc.interfaces.Measurement` (what a controller sees)."""
        w, k = self._worlds[i], int(self._ks[i])
        mb = w._state.mb          # the world's rows of the batch
        return Measurement(k * w.dt, mb.p_W.copy(), mb.v_W.copy(), mb.a_W.copy(), mb.R_WB.copy(), mb.w_B.copy(),
                           mb.valid.astype(bool))

    @property
    def episode_counts(self):
        """Episodes each world has started (its ``QuadrotorEnv.episode``; a copy)."""
        return self._episode_counts.copy()

    @property
    def episodes_over(self):
        """Worlds whose episode ended at the last step: the next ``step`` resets them (a copy)."""
        return self._ended.copy()

    @property
    def observations(self):
        """The latest observations (a copy)."""
        return self._S.obs.copy()


def _layout(arrays):
    """What a row must match to be copied into: each array's shape and dtype."""
    return tuple((a.shape, a.dtype.str) for a in arrays)
