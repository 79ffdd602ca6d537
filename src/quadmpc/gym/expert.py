"""A registered controller as the environment's expert: state-action data from a known controller.

:class:`ExpertPolicy` drives any controller of :data:`quadmpc.control.registry.CONTROLLER_NAMES`
through the :class:`~quadmpc.interfaces.Controller` protocol exactly as
:func:`quadmpc.sim.simulate` does: ``reset`` at the start of an episode, ``plan`` at every
``plan_period`` (the MPC at 20 Hz; never for a controller without one), ``update`` at every
step, each with the :class:`~quadmpc.interfaces.Measurement` the environment produced and the
episode's tabulated reference. Its :class:`~quadmpc.interfaces.Command` becomes the action:
the motor speeds (``motors``), or the thrust and the desired body rates (``ctbr``).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import numba
from numba import njit, prange, typed, typeof, types

from .._nbvec import NB, NB_LOOP, npclip
from ..control.registry import controller_spec, make_controller
from ..interfaces import FAULT_SINCE, KERNEL_OK, ReferenceRow, command_buffers, kernel_status
from ..sim.loop import SimConfig
from ..sim.schedule import plan_every
from ..so3 import log_so3
from . import _kernel as K
from .env import _refill

__all__ = ["ExpertPolicy", "VectorExpertPolicy", "CTBR_ATTITUDE_GAIN", "collect"]

CTBR_ATTITUDE_GAIN = 10.0
"""1/s: in ``ctbr`` mode the expert commands w_des + k log(R^T R_des) (docs/design/gymnasium.md "Expert": the body rates alone leave the attitude error uncorrected)."""


class ExpertPolicy:
    """A registered controller as a policy for a :class:`~quadmpc.gym.QuadrotorEnv`.

    Parameters
    ----------
    env : gymnasium.Env
        A ``quadmpc/...`` environment, wrapped or not (one environment, not a vector of them).
    controller : str
        A name of :data:`~quadmpc.control.registry.CONTROLLER_NAMES`, built for the episode's
        vehicle with the task's MPC overrides (the acrobatic loop's inverted flight).
    dtype : numpy dtype
        Of the actions returned: float32 (the action space's) by default; float64 keeps the
        controller's motor commands to round-off (the environment flies float64 actions as given).
    attitude_gain : float, 1/s
        ``ctbr``: the gain k of the commanded rates w_des + k log(R^T R_des), R measured. In
        ``ctbr`` the controller's measurement guard runs without its motor check (the
        environment's rate loop, not the controller, sets the motor speeds).
    **options
        Passed on to :func:`~quadmpc.control.registry.make_controller`.

    Call it once per step, in order: ``expert(obs, info)`` with what ``reset`` or ``step``
    returned, or ``expert.predict(obs)`` (stable-baselines3's signature). Either acts on the
    environment's latest measurement (``env.unwrapped.measurement``), what a controller in
    :func:`quadmpc.sim.simulate` sees; ``info`` (or ``obs``) must be the one the environment
    returned last (checked).
    """

    def __init__(self, env, controller="proposed", dtype=np.float32, attitude_gain=CTBR_ATTITUDE_GAIN, **options):
        controller_spec(controller)  # an unknown name: ValueError listing the known ones
        self.env, self.base = env, env.unwrapped
        self.name, self.dtype, self.options = controller, np.dtype(dtype), options
        self.attitude_gain = float(attitude_gain)
        self.controller, self.last_command = None, None
        self._key, self._episode, self._next = None, None, 0

    def __new__(cls, env, *args, **kwargs):
        if cls is ExpertPolicy and _is_vector(env):
            cls = VectorExpertPolicy          # the batched expert of a vector environment
        return super().__new__(cls)

    def _start_episode(self):
        """The controller for this episode's vehicle and overrides (rebuilt only when they change), reset."""
        key = _task_key(self.base)
        if key != self._key:
            self.controller, self._n_plan = _build_controller(self.name, self.base, self.options)
            self._key = key
        self.controller.reset()
        self._episode, self._next = self.base.episode, 0

    def act(self, meas, k):
        """The action at step ``k`` for the measurement ``meas``."""
        if self.base.episode != self._episode:
            self._start_episode()
        if k != self._next:
            raise ValueError(f"ExpertPolicy: called at step {k}, expected step {self._next} (once per step, in order)")
        reference = self.base.reference
        if self._n_plan and k % self._n_plan == 0:
            self.controller.plan(meas.t, meas, reference)
        cmd = self.controller.update(meas.t, meas, reference)
        self.last_command, self._next = cmd, k + 1
        if self.base.action_mode == "motors":
            return self.base.normalize_action(cmd.rpm, dtype=self.dtype)
        w = cmd.w_B_des + self.attitude_gain * log_so3(meas.R_WB.T @ cmd.R_WB_des)   # Eq. (28)'s log(R_e)
        return self.base.normalize_action(np.array([cmd.thrust, *w]), dtype=self.dtype)

    def __call__(self, obs, info):
        """The action for the step whose ``obs`` and ``info`` the environment just returned
        (``info["step"]`` is checked, so observation wrappers may change ``obs``)."""
        if info.get("step") != self.base.step_index:
            raise ValueError("ExpertPolicy: info is not the environment's latest "
                             "(the expert acts on the environment's latest measurement)")
        return self.act(self.base.measurement, self.base.step_index)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        """stable-baselines3's ``predict``: ``(action, None)`` for the environment's current step;
        ``obs`` must be its latest observation as the environment made it (checked; behind an
        observation wrapper pass ``env.unwrapped.observation``)."""
        if not np.array_equal(np.asarray(obs), self.base.observation):
            raise ValueError("ExpertPolicy: obs is not the environment's latest "
                             "(the expert acts on the environment's latest measurement)")
        return self.act(self.base.measurement, self.base.step_index), None


def _is_vector(env):
    from gymnasium.vector import VectorEnv
    return isinstance(env, VectorEnv)


def _task_key(env):
    """What an expert's controller is built for: the task's vehicle and MPC overrides."""
    task = env.task
    return (task.vehicle, tuple(sorted(task.mpc_overrides.items())))


def _build_controller(name, env, options):
    """(controller, attitude steps between two plans) of ``name`` for ``env``'s task (one world)."""
    task = env.task
    controller = make_controller(name, task.vehicle, mpc_overrides=task.mpc_overrides, dt_attitude=env.dt,
                                 **options)
    guard = controller.guard.settings
    if env.action_mode != "motors" and guard.motor_gain > 0.0 and "guard" not in options:
        # in ctbr the environment's rate loop, not the controller, sets the motor speeds: the
        # torque residual of the controller's motor model would name a healthy motor as failed
        controller = make_controller(name, task.vehicle, mpc_overrides=task.mpc_overrides, dt_attitude=env.dt,
                                     guard=replace(guard, motor_gain=0.0), **options)
    n_plan = plan_every(controller, SimConfig(t_final=None, dt_attitude=env.dt, dt_physics=env.dt_physics))
    return controller, n_plan


@njit(**NB_LOOP)
def _expert_range(lo, hi, kernel, consts, CS, OUT, REF, MB, D, Y, ks, active, dt, a_lo, a_hi, ACT, codes):
    """:func:`expert_worlds` of worlds ``lo .. hi - 1``."""
    consts, D, Y = K._borrowed(consts), K._borrowed(D), K._borrowed(Y)
    for i in range(lo, hi):
        if not active[i]:
            continue
        k, ref, out = ks[i], K._rows(REF, i), K._rows(OUT, i)
        for a in range(5):
            for j in range(3):
                ref.D[a, j] = D[a, k, j]
        for j in range(3):
            ref.Y[j] = Y[j, k]
            ref.Y_lead[j] = Y[j, k]
        codes[i] = kernel(k * dt, K._rows(MB, i), ref, consts, K._rows(CS, i), out)
        for j in range(4):
            ACT[i, j] = npclip(2.0 * (out.rpm[j] - a_lo[j]) / (a_hi[j] - a_lo[j]) - 1.0, -1.0, 1.0)


@njit(parallel=True, **NB)
def expert_worlds(kernel, box, env_box, ks, active, dt, a_lo, a_hi, ACT, codes, n_chunks):
    """Each active world's controller step (``kernel``, the controller's compiled step) on its
    environment's latest measurement and its reference row at step ``ks[i]``, in ``n_chunks``
    ranges of worlds in parallel over the cores; the motor command's action into ``ACT[i]``
    (``normalize_action``'s map), the kernel's code into ``codes[i]``. ``box`` is a typed list of
    one ``(consts, CS, OUT, REF)``: the controller's constants and, with a leading world axis, its
    state, its command buffers and its reference rows; ``env_box`` the environment's batch
    (:attr:`~quadmpc.gym.QuadrotorVectorEnv.kernel_box`), whose reference table at step k gives
    the floats the single expert's ``TabulatedReference.sample`` returns."""
    n = len(ks)
    for ch in prange(n_chunks):
        lo, hi = (ch * n) // n_chunks, ((ch + 1) * n) // n_chunks
        consts, CS, OUT, REF = box[0]
        S, tab = env_box[0][1], env_box[0][2]
        _expert_range(lo, hi, kernel, consts, CS, OUT, REF, S.mb, tab.D, tab.Y, ks, active, dt, a_lo, a_hi, ACT,
                      codes)


@njit(**NB)
def expert_worlds_serial(kernel, box, env_box, ks, active, dt, a_lo, a_hi, ACT, codes, n_chunks):
    """:func:`expert_worlds` on one thread (for a vector environment that steps on one)."""
    consts, CS, OUT, REF = box[0]
    S, tab = env_box[0][1], env_box[0][2]
    _expert_range(0, len(ks), kernel, consts, CS, OUT, REF, S.mb, tab.D, tab.Y, ks, active, dt, a_lo, a_hi, ACT,
                  codes)


class VectorExpertPolicy(ExpertPolicy):
    """A registered controller per world of a :class:`~quadmpc.gym.QuadrotorVectorEnv`, stepped in
    one compiled call (``ExpertPolicy(vector_env, controller=NAME)`` builds one).

    World ``i``'s actions are those :class:`ExpertPolicy` gives on a single environment seeded
    ``seed + i``, bit for bit: the same controller, reset at each of the world's episodes, its
    compiled step on the same measurement and reference row. The controllers' state is one batch
    (each field with a leading world axis, row ``i`` world ``i``'s), as the environment's. A
    controller with a slow-rate ``plan`` (the MPC) has it called in Python, per world, at its plan
    period (on its own arrays, copied from and back to its rows); those without one (``pid-ff``,
    ``indi``) run in compiled code alone. ``motors`` mode only (``ctbr``'s attitude correction is
    Python).

    A world whose controller stops (a kernel error code: a fault it will not fly through) gets a
    NaN action, which ends its episode as the loops end a flight with a non-finite command;
    :attr:`stops` holds the controller's status per world until the world's next episode.
    Worlds whose episode ended at the last step (they reset at the next ``step``, which ignores
    their action) get zeros, and their controller does not step.
    """

    def __init__(self, env, controller="pid-ff", dtype=np.float32, attitude_gain=CTBR_ATTITUDE_GAIN, **options):
        controller_spec(controller)
        self.env, self.base = env, env.unwrapped
        if self.base.action_mode != "motors":
            raise ValueError(f"ExpertPolicy over a vector environment: action_mode 'motors' only, "
                             f"got {self.base.action_mode!r} (use one ExpertPolicy per single environment)")
        self.name, self.dtype, self.options = controller, np.dtype(dtype), options
        self.attitude_gain = float(attitude_gain)
        n = self.base.num_envs
        self._episodes = np.full(n, -1)
        self._key = None
        self.controllers = [None] * n
        self._batch = None
        self._codes = np.zeros(n, np.int64)
        self.stops = [None] * n

    def _start_worlds(self, idx):
        """New episodes of the worlds ``idx``: their controllers reset, their states into their rows.
        Every world flies one task (the vector environment's rule), so one controller is built for
        it; one without a slow part carries everything in its compiled state, and its reset state
        is copied into the rows of every world that starts, in one numpy operation per field. One
        with a plan keeps a controller per world (the plan's solver warm-starts from the world's
        last plan), reset and copied per world."""
        base = self.base
        world = base.worlds[idx[0]]
        key = _task_key(world)
        if key != self._key:
            c, n_plan = _build_controller(self.name, world, self.options)
            step = c.compiled_step()
            if step.lead_time:
                raise ValueError(f"ExpertPolicy over a vector environment: controller {self.name!r} reads the "
                                 f"reference's yaw {step.lead_time:g} s ahead, which the batched step does not tabulate")
            n = base.num_envs
            self._kernel, self._consts, self._n_plan, self._proto = step.kernel, step.consts, n_plan, (c, step)
            self._batch = (step.consts, K.batched(step.state, n), K.batched(command_buffers(), n),
                           K.batched(_ref_row(), n))
            _set_rows(self._batch[2], np.arange(n), command_buffers())
            self._box = typed.List([self._batch])
            self._key = key
            self.controllers = [None] * n
        if self._n_plan:
            for i in idx:
                if self.controllers[i] is None:
                    self.controllers[i] = _build_controller(self.name, base.worlds[i], self.options)[0]
                c = self.controllers[i]
                c.reset()
                self._store(i)
        else:
            c, step = self._proto
            c.reset()
            _set_rows(self._batch[1], idx, step.state)
        self._episodes[idx] = base.episode_counts[idx]
        for i in idx:
            self.stops[i] = None

    def _store(self, i):
        """World ``i``'s controller state (its own arrays) into its rows of the batch."""
        if not _refill(K.world_row(self._batch[1], i), self.controllers[i].compiled_step().state):
            raise ValueError("ExpertPolicy over a vector environment: every world's controller must have "
                             "the same state layout (one vehicle model for all worlds)")

    def _load(self, i):
        """World ``i``'s rows of the batch into its controller's own arrays (before Python reads them)."""
        _refill(self.controllers[i].compiled_step().state, K.world_row(self._batch[1], i))

    def act_all(self, ks):
        """The actions (num_envs, 4) at each world's step ``ks``."""
        base = self.base
        worlds = base.worlds
        starting = np.flatnonzero(base.episode_counts != self._episodes)
        if len(starting):
            self._start_worlds(starting)
        active = ~base.episodes_over
        if self._n_plan:
            for i in np.flatnonzero(active & (ks % self._n_plan == 0)):
                meas = base.measurement(i)
                self._load(i)
                self.controllers[i].plan(meas.t, meas, worlds[i].reference)
                self._store(i)
        w0 = worlds[0]
        lo, hi = w0.action_bounds
        act = np.zeros((base.num_envs, 4), np.float64)
        run, pointer = self._compiled(base.parallel)
        run(pointer, self._box, base.kernel_box, ks, active, w0.dt, lo, hi, act, self._codes,
            numba.get_num_threads() if base.parallel else 1)
        for i in np.flatnonzero(active & (self._codes != KERNEL_OK)):
            self.stops[i] = kernel_status(int(self._codes[i]), ks[i] * w0.dt, self._batch[2].scalars[i, FAULT_SINCE])
            act[i] = np.nan
        return act.astype(self.dtype)

    def _compiled(self, parallel):
        """(entry point of the batched step for these argument types, the controller kernel's pointer):
        the kernel goes in as a function pointer of its signature, so the batched step is compiled
        once per signature and cached on disk whatever the controller (as the compiled loop's)."""
        base = self.base
        n = base.num_envs
        args = (self._box, base.kernel_box, base.step_indices, np.ones(n, bool), 0.0, np.zeros(4), np.zeros(4),
                np.zeros((n, 4)), self._codes, 1)
        key = (self._kernel, bool(parallel), typeof(self._box), typeof(base.kernel_box))
        found = _POINTERS.get(key)
        if found is None:
            arg_types = [typeof(a) for a in args]
            row = lambda tree: typeof(K.world_row(tree, 0))  # noqa: E731  (numpy row views: C-contiguous)
            S = base.batch[1]
            ksig = types.int64(types.float64, row(S.mb), row(self._batch[3]), typeof(self._consts),
                               row(self._batch[1]), row(self._batch[2]))
            fn = expert_worlds if parallel else expert_worlds_serial
            sig = (types.FunctionType(ksig), *arg_types)
            fn.compile(sig)
            found = _POINTERS[key] = (fn.overloads[sig].entry_point, _KernelPointer(self._kernel, ksig))
        return found

    def __call__(self, obs, info):
        """The actions for the vector step whose ``obs`` and ``info`` the environment just returned."""
        ks = self.base.step_indices
        if not np.array_equal(np.asarray(info.get("step")), ks):
            raise ValueError("ExpertPolicy: info is not the environment's latest "
                             "(the expert acts on the environment's latest measurements)")
        return self.act_all(ks)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        """stable-baselines3's ``predict`` over the vector environment: ``(actions, None)``."""
        if not np.array_equal(np.asarray(obs), self.base.observations):
            raise ValueError("ExpertPolicy: obs is not the environment's latest "
                             "(the expert acts on the environment's latest measurements)")
        return self.act_all(self.base.step_indices), None


_POINTERS = {}


class _KernelPointer:
    """A controller kernel's compiled address for one signature (numba's wrapper-address protocol)."""

    def __init__(self, kernel, sig):
        from numba.experimental.function_type import _get_wrapper_address
        self.kernel, self.address = kernel, _get_wrapper_address(kernel, sig)

    def __wrapper_address__(self):
        return self.address


def _set_rows(batch, idx, proto):
    """Rows ``idx`` of ``batch`` (:func:`quadmpc.gym._kernel.batched`) set to ``proto``'s arrays."""
    if isinstance(batch, np.ndarray):
        if batch.shape[1:] != np.shape(proto):
            raise ValueError("ExpertPolicy over a vector environment: every world's controller must have "
                             "the same state layout (one vehicle model for all worlds)")
        batch[idx] = proto
        return
    for b, p in zip(batch, proto):
        _set_rows(b, idx, p)


def _ref_row():
    return ReferenceRow(np.zeros((5, 3)), np.zeros(3), np.zeros(3))


def collect(vec_env, expert, steps, seed=None, options=None):
    """An imitation data set: ``steps`` vector steps of ``vec_env`` flown by ``expert`` (reset
    first with ``seed`` and ``options``). Returns a dict of arrays with shape (steps, num_envs, ...):
    ``obs`` (the observation the action was chosen on), ``action``, ``reward``, ``terminated``,
    ``truncated``, and ``valid`` (False where the step was an autoreset, whose action is ignored)."""
    n = vec_env.num_envs
    obs, info = vec_env.reset(seed=seed, options=options)
    base = vec_env.unwrapped
    out = {"obs": np.empty((steps, n, obs.shape[1]), np.float32), "action": np.empty((steps, n, 4), expert.dtype),
           "reward": np.empty((steps, n)), "terminated": np.empty((steps, n), bool),
           "truncated": np.empty((steps, n), bool), "valid": np.empty((steps, n), bool)}
    for k in range(steps):
        a = expert(obs, info)
        out["obs"][k], out["action"][k], out["valid"][k] = obs, a, ~base.episodes_over
        obs, out["reward"][k], out["terminated"][k], out["truncated"][k], info = vec_env.step(a)
    return out
