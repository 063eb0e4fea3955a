"""Reference transitions of gymnasium's Pendulum-v1, CartPole-v1 and MountainCarContinuous-v0.

Usage: gym_systems.py ENV_ID N SEED

Sets N random states straight into the unwrapped environment (wide ranges, so that clipping,
wrapping and termination all happen), steps it with a random action and prints one CSV row
per step: state..., action..., next_state..., reward, terminated. States are printed from
`unwrapped.state` in float64 (gymnasium's observations are float32).
"""
import sys

import gymnasium as gym
import numpy as np


def draw(env_id, rng):
    if env_id == "Pendulum-v1":
        state = np.array([rng.uniform(-3 * np.pi, 3 * np.pi), rng.uniform(-8, 8)])
        action = np.array([rng.uniform(-2.5, 2.5)])  # outside the box too: gymnasium clips
        return state, action, [float(action[0])]
    if env_id == "CartPole-v1":
        state = np.array([
            rng.uniform(-2.6, 2.6), rng.uniform(-3, 3),
            rng.uniform(-0.25, 0.25), rng.uniform(-3, 3),
        ])
        action = int(rng.integers(0, 2))
        return state, action, [float(action)]
    if env_id == "MountainCarContinuous-v0":
        position = rng.uniform(-1.2, 0.6)
        velocity = rng.uniform(-0.07, 0.07)
        if rng.uniform() < 0.2:
            position = rng.uniform(0.40, 0.6)  # near the goal: terminations
        if rng.uniform() < 0.1:
            position, velocity = -1.2, -abs(velocity)  # at the wall, moving left
        # The environment keeps its state (and the box's actions) in float32.
        state = np.array([position, velocity], dtype=np.float32)
        action = np.array([rng.uniform(-1, 1)], dtype=np.float32)
        return state, action, [float(action[0])]
    raise SystemExit(f"unknown env {env_id}")


def main(env_id, n, seed):
    env = gym.make(env_id).unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        state, action, action_values = draw(env_id, rng)
        env.state = state.copy()
        if hasattr(env, "steps_beyond_terminated"):
            env.steps_beyond_terminated = None
        _, reward, terminated, _, _ = env.step(action)
        row = [float(v) for v in state] + action_values + [float(v) for v in env.state]
        row += [float(reward), 1.0 if terminated else 0.0]
        print(",".join(repr(v) for v in row))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
