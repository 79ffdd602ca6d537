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

from ..control.registry import controller_spec, make_controller
from ..sim.loop import SimConfig
from ..sim.schedule import plan_every
from ..so3 import log_so3

__all__ = ["ExpertPolicy", "CTBR_ATTITUDE_GAIN"]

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

    def _start_episode(self):
        """The controller for this episode's vehicle and overrides (rebuilt only when they change), reset."""
        task = self.base.task
        key = (task.vehicle, tuple(sorted(task.mpc_overrides.items())))
        if key != self._key:
            self.controller = make_controller(self.name, task.vehicle, mpc_overrides=task.mpc_overrides,
                                              dt_attitude=self.base.dt, **self.options)
            guard = self.controller.guard.settings
            if self.base.action_mode != "motors" and guard.motor_gain > 0.0 and "guard" not in self.options:
                # in ctbr the environment's rate loop, not the controller, sets the motor speeds: the
                # torque residual of the controller's motor model would name a healthy motor as failed
                self.controller = make_controller(self.name, task.vehicle, mpc_overrides=task.mpc_overrides,
                                                  dt_attitude=self.base.dt, guard=replace(guard, motor_gain=0.0),
                                                  **self.options)
            self._n_plan = plan_every(self.controller, SimConfig(t_final=None, dt_attitude=self.base.dt,
                                                                 dt_physics=self.base.dt_physics))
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
