"""Collect expert episodes from quadmpc's gymnasium environment into an .npz (trains nothing).

    python examples/gym_expert_dataset.py [--quick] [--out DIR] [--episodes 10] [--controller proposed]
        [--env quadmpc/Hover-v0] [--action-mode motors]

Each episode is flown by ``quadmpc.gym.ExpertPolicy`` from its own seed (0, 1, ...); the file
holds the concatenated ``obs`` (N, obs_dim) float32, ``action`` (N, 4) float32, ``reward`` (N,),
``episode`` (N,) the episode of each row, and ``returns`` (episodes,). Row i is the observation
the expert saw, the action it took and the reward that followed; it is written to
``DIR/expert.npz``. ``--quick`` (or ``QUADMPC_EXAMPLES_QUICK=1``, as CI runs it) cuts every
episode to its first 0.25 s.
"""
import gymnasium
import numpy as np
from _common import example_args

import quadmpc.gym


def collect(env_id, controller, episodes, action_mode, t_final):
    env = gymnasium.make(env_id, action_mode=action_mode)
    expert = quadmpc.gym.ExpertPolicy(env, controller=controller)
    options = {} if t_final is None else {"t_final": t_final}
    obs_rows, actions, rewards, episode_of, returns = [], [], [], [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=ep, options=options)
        total, done = 0.0, False
        while not done:
            action = expert(obs, info)
            next_obs, reward, terminated, truncated, info = env.step(action)
            obs_rows.append(obs)
            actions.append(action)
            rewards.append(reward)
            episode_of.append(ep)
            total += reward
            obs, done = next_obs, terminated or truncated
        returns.append(total)
        print(f"episode {ep}: return {total:.2f} over {info['step']} steps ({info['termination_reason']})")
    env.close()
    return (np.array(obs_rows, dtype=np.float32), np.array(actions, dtype=np.float32), np.array(rewards),
            np.array(episode_of), np.array(returns))


QUICK_T_FINAL = 0.25
"""s: the length of an episode with ``--quick``."""


def _options(p):
    p.add_argument("--episodes", type=int, default=10, help="episodes to collect (default 10)")
    p.add_argument("--controller", default="proposed", help="the expert: a registered controller (default proposed)")
    p.add_argument("--env", default="quadmpc/Hover-v0", help="the environment (default quadmpc/Hover-v0)")
    p.add_argument("--action-mode", default="motors", choices=quadmpc.gym.ACTION_MODES,
                   help="motors (default) or ctbr")


def main():
    a = example_args(__doc__.splitlines()[0], "examples-out", _options)
    a.out.mkdir(parents=True, exist_ok=True)
    t_final = QUICK_T_FINAL if a.quick else None
    obs, action, reward, episode, returns = collect(a.env, a.controller, a.episodes, a.action_mode, t_final)
    path = a.out / "expert.npz"
    np.savez(path, obs=obs, action=action, reward=reward, episode=episode, returns=returns)
    print(f"{len(obs)} steps of {a.episodes} episodes in {path}; mean return {returns.mean():.2f}")


if __name__ == "__main__":
    main()
