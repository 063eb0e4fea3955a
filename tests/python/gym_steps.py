"""Reference transitions from gymnasium's AcrobotEnv ("book" dynamics, no torque noise).

Prints CSV rows: theta_1,theta_2,theta_dot_1,theta_dot_2,action,next_theta_1,...,next_theta_dot_2
for random states set directly into the env (wide ranges, to exercise wrapping and clipping).
"""
import sys

import gymnasium as gym
import numpy as np


def main(n: int, seed: int) -> None:
    env = gym.make("Acrobot-v1").unwrapped
    assert env.book_or_nips == "book" and env.torque_noise_max == 0.0
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for i in range(n):
        state = np.array([
            rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi),
            rng.uniform(-4 * np.pi, 4 * np.pi), rng.uniform(-9 * np.pi, 9 * np.pi),
        ])
        if i % 4 == 0:  # also near the reset distribution, where most data lives
            state = rng.uniform(-0.1, 0.1, size=4)
        action = int(rng.integers(0, 3))
        env.state = state.copy()
        env.step(action)
        print(",".join(repr(float(v)) for v in state) + f",{action}," + ",".join(repr(float(v)) for v in env.state))


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
