"""quadmpc as a gymnasium environment, with its controllers as experts (``pip install 'quadmpc[gym]'``).

Importing this package registers two ids::

    import gymnasium, quadmpc.gym
    env = gymnasium.make("quadmpc/Track-v0", action_mode="ctbr")     # Eq. (45) by default
    obs, info = env.reset(seed=0, options={"scenario": "lemniscate"})
    expert = quadmpc.gym.ExpertPolicy(env, controller="proposed")
    obs, reward, terminated, truncated, info = env.step(expert(obs, info))

* ``quadmpc/Track-v0``: a reference to track, ``aggressive`` (Eq. 45) unless the options say
  otherwise (a scenario, a waypoint file, a reference object).
* ``quadmpc/Hover-v0``: hold (0, 0, 1) m for 5 s from a random start (:data:`tasks.HOVER_SPREAD`).

``gymnasium.make_vec(ID, num_envs=N, vectorization_mode="vector_entry_point")`` gives
:class:`~quadmpc.gym.QuadrotorVectorEnv`: N worlds stepped in one compiled call.

``env`` documents the observation, the actions, the episode's end and the reward;
``expert`` the expert; docs/design/gymnasium.md "Gymnasium environment" the decisions.
"""
from __future__ import annotations

import gymnasium

from .env import ACTION_MODES, ENVELOPE, ObservationLayout, QuadrotorEnv, RewardWeights, lost_status, observation_layout
from .expert import ExpertPolicy, VectorExpertPolicy, collect
from .tasks import HOVER_SPREAD, TASK_OPTIONS, HoverReference, StartSpread, Task, build_task
from .vector import QuadrotorVectorEnv

__all__ = ["QuadrotorEnv", "QuadrotorVectorEnv", "ExpertPolicy", "VectorExpertPolicy", "collect", "ACTION_MODES", "ENVELOPE", "RewardWeights", "ObservationLayout",
           "observation_layout", "lost_status", "StartSpread", "HoverReference", "Task",
           "TASK_OPTIONS", "build_task", "HOVER_SPREAD", "ENV_IDS"]

ENV_IDS = ("quadmpc/Track-v0", "quadmpc/Hover-v0")
"""The ids this package registers."""

_ENTRY = "quadmpc.gym.env:QuadrotorEnv"
_VECTOR_ENTRY = "quadmpc.gym.vector:QuadrotorVectorEnv"
if ENV_IDS[0] not in gymnasium.registry:
    gymnasium.register(ENV_IDS[0], entry_point=_ENTRY, vector_entry_point=_VECTOR_ENTRY,
                       kwargs={"options": {"scenario": "aggressive"}})
if ENV_IDS[1] not in gymnasium.registry:
    gymnasium.register(ENV_IDS[1], entry_point=_ENTRY, vector_entry_point=_VECTOR_ENTRY,
                       kwargs={"options": {}, "start_spread": HOVER_SPREAD})
