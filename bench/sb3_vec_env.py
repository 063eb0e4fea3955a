"""Steps per second of `microbrl.sb3.ModelVecEnv` (one native batched call per step for all
N episodes) against what an SB3 user has without it, `DummyVecEnv` of N `microbrl.ModelEnv`s
(N native calls a step), in one run, on the same model and the same random actions, with
SB3's same-step autoreset on both.

Usage: python bench/sb3_vec_env.py TRACE.parquet [--model darmdn:10] [--steps N] [--repeats R]
Prints a Markdown table: num_envs, both sides' env steps per second (num_envs × step calls
per second), the ratio, and each side's µs per step call; medians of R runs.
"""
import argparse
import statistics
import time

import microbrl  # first: the CLI's kernel pins, then torch

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from microbrl.sb3 import ModelVecEnv


def seconds_per_call(vec, n, steps, rng):
    actions = rng.uniform(vec.action_space.low, vec.action_space.high, size=(steps, n) + vec.action_space.shape)
    vec.seed(0)
    vec.reset()
    started = time.perf_counter()
    for a in actions:
        vec.step(a)
    return (time.perf_counter() - started) / steps


def main():
    p = argparse.ArgumentParser()
    p.add_argument("trace")
    p.add_argument("--model", default="darmdn:10")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    model = microbrl.fit(a.model, a.trace, set={"epochs": 1}, fit_attempts=1, keep_unhealthy=True)
    print(f"| model | num_envs | ModelVecEnv steps/s | DummyVecEnv(ModelEnv) steps/s | ratio | µs per call: ModelVecEnv | DummyVecEnv |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for n in (1, 16, 256):
        ours, theirs = [], []
        for r in range(a.repeats):
            rng = np.random.default_rng(r)
            batched = ModelVecEnv(model, n, max_episode_steps=50)
            dummy = DummyVecEnv([lambda: microbrl.ModelEnv(model, max_episode_steps=50) for _ in range(n)])
            # Interleaved, so that the machine's other load falls on both alike.
            ours.append(seconds_per_call(batched, n, a.steps, rng))
            theirs.append(seconds_per_call(dummy, n, a.steps, np.random.default_rng(r)))
        o, t = statistics.median(ours), statistics.median(theirs)
        print(f"| {a.model} | {n} | {n / o:,.0f} | {n / t:,.0f} | {t / o:.2f}× | {o * 1e6:,.1f} | {t * 1e6:,.1f} |")


if __name__ == "__main__":
    main()
