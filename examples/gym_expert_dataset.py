"""Collect expert episodes from quadmpc's gymnasium environment into an .npz (trains nothing).

    python examples/gym_expert_dataset.py [--episodes 10] [--controller proposed]
        [--env quadmpc/Hover-v0] [--action-mode motors] [--t-final SECONDS] [--out expert.npz]

Each episode is flown by ``quadmpc.gym.ExpertPolicy`` from its own seed (0, 1, ...); the file
holds the concatenated ``obs`` (N, obs_dim) float32, ``action`` (N, 4) float32, ``reward`` (N,),
``episode`` (N,) the episode of each row, and ``returns`` (episodes,). Row i is the observation
the expert saw, the action it took and the reward that followed. ``--t-final`` shortens every
episode (CI runs it that way; so does ``QUADMPC_EXAMPLE_T_FINAL``).
"""
import argparse
import os

import gymnasium
import numpy as np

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


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--controller", default="proposed")
    p.add_argument("--env", default="quadmpc/Hover-v0")
    p.add_argument("--action-mode", default="motors", choices=quadmpc.gym.ACTION_MODES)
    p.add_argument("--t-final", type=float, default=os.environ.get("QUADMPC_EXAMPLE_T_FINAL"),
                   help="seconds per episode (default: the task's)")
    p.add_argument("--out", default="expert.npz")
    a = p.parse_args()
    t_final = None if a.t_final is None else float(a.t_final)
    obs, action, reward, episode, returns = collect(a.env, a.controller, a.episodes, a.action_mode, t_final)
    np.savez(a.out, obs=obs, action=action, reward=reward, episode=episode, returns=returns)
    print(f"{len(obs)} steps of {a.episodes} episodes in {a.out}; mean return {returns.mean():.2f}")


if __name__ == "__main__":
    main()
