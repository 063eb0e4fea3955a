"""Replays the episodes of a trace of a bridged system in gymnasium itself.

Usage: gym_replay.py TRACE.parquet ENV_ID

For each episode: env.reset(seed=reset_seed), then the logged actions in order; every
observation, reward and the termination must equal what the trace logged, exactly.
Prints a JSON summary; exits 1 on the first difference.
"""
import json
import sys

import gymnasium as gym
import numpy as np
import polars as pl


def main(path, env_id):
    df = pl.read_parquet(path)
    env = gym.make(env_id)
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    obs_cols = [c for c in df.columns if c.startswith("obs_")]
    act_cols = ["action"] if discrete else [c for c in df.columns if c.startswith("action_")]
    episodes = steps = 0
    for (episode,), rows in df.group_by(["episode"], maintain_order=True):
        rows = rows.sort("step")
        seed = rows["reset_seed"][0]
        observation, _ = env.reset(seed=int(seed))
        for i, row in enumerate(rows.iter_rows(named=True)):
            logged = [row[c] for c in obs_cols]
            if [float(v) for v in observation] != logged:
                sys.exit(f"episode {episode} step {i}: gymnasium {list(observation)} != logged {logged}")
            if row[act_cols[0]] is None:
                break
            if discrete:
                action = int(row["action"])
            else:
                action = np.asarray([row[c] for c in act_cols], dtype=env.action_space.dtype)
            observation, reward, terminated, truncated, _ = env.step(action)
            if float(reward) != row["reward"] or bool(terminated) != row["terminated"]:
                sys.exit(f"episode {episode} step {i}: reward/terminated {reward}/{terminated} != {row['reward']}/{row['terminated']}")
            steps += 1
        episodes += 1
    print(json.dumps({"episodes": episodes, "steps": steps, "observables": len(obs_cols)}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
