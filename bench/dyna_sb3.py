"""Dyna with microbrl: a Stable-Baselines3 SAC agent trained only inside a learned model of
Pendulum, evaluated on gymnasium's real Pendulum-v1, against SAC trained on the real
environment for (a) the same number of real steps and (b) to convergence.

Per seed:
- Dyna: 2,000 real steps of the random policy (`mbrl record`, 10 × 200), then R rounds of:
  fit DARMDN(10) on every real step so far (`microbrl.fit`, the paper's preset unless
  --epochs), train the same SAC agent for --model-steps steps inside `ModelEnv` (episodes
  start from the real episodes' first observations, so nothing of the simulator is used), then
  collect --collect real episodes with the agent on Pendulum-v1 and add them to the data
  (written as the reference CSV and brought in with `mbrl import`). Every real step counts.
- SAC on Pendulum-v1 for the Dyna run's real steps, and for --converge steps.
- Each agent's return: the mean over --eval episodes of Pendulum-v1 (deterministic actions,
  evaluation steps not counted as training data).

Usage: python bench/dyna_sb3.py --seeds 0 1 2 --out reports/dyna_pendulum
Writes OUT/results.csv (one row per seed and arm) and prints the rows as it goes.
Needs stable-baselines3 (`pip install 'microbrl[sb3]'`, or stable-baselines3==2.9.2).
"""
import argparse
import csv
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import microbrl  # first: the CLI's kernel pins, then torch

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC

torch.set_num_threads(1)


def mbrl(*args):
    done = subprocess.run([sys.executable, "-m", "microbrl", *map(str, args)], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"mbrl {args[0]} exited {done.returncode}: {done.stderr.strip() or done.stdout.strip()}")


def evaluate(agent, episodes, seed):
    env = gym.make("Pendulum-v1")
    total = []
    for e in range(episodes):
        obs, _ = env.reset(seed=10_000 + 100 * seed + e)
        ret, done = 0.0, False
        while not done:
            action, _ = agent.predict(obs, deterministic=True)
            obs, r, terminated, truncated, _ = env.step(action)
            ret += float(r)
            done = terminated or truncated
        total.append(ret)
    return float(np.mean(total))


def observe(env):
    """Pendulum-v1's observation in float64, from its state (gymnasium's are float32)."""
    theta, theta_dot = env.unwrapped.state
    return [math.cos(theta), math.sin(theta), float(theta_dot)]


def collect(agent, episodes, seed, csv_path, epoch):
    """Real episodes with the agent (stochastic actions, as in training), appended to the
    reference CSV; returns the steps taken."""
    env = gym.make("Pendulum-v1")
    steps = 0
    with open(csv_path, "a") as f:
        for e in range(episodes):
            obs, _ = env.reset(seed=seed * 1000 + epoch * 10 + e)
            row = observe(env)
            done, first = False, True
            while not done:
                action, _ = agent.predict(obs, deterministic=False)
                u = float(np.clip(action[0], -2.0, 2.0))
                obs, r, terminated, truncated, _ = env.step(np.array([u], dtype=np.float32))
                f.write(f"0,{row[0]!r},{row[1]!r},{row[2]!r},{u!r},{float(r)!r},{1.0 if first else 0.0},{float(epoch)}\n")
                row, first, steps = observe(env), False, steps + 1
                done = terminated or truncated
            f.write(f"0,{row[0]!r},{row[1]!r},{row[2]!r},,,0.0,{float(epoch)}\n")
    return steps


def dyna(seed, a, work):
    base = work / f"seed{seed}_real0"
    mbrl("record", "--system", "pendulum", "--policy", "random", "--episodes", 10, "--steps", 200, "--seed", seed, "--out", base)
    data_csv = work / f"seed{seed}_real.csv"
    mbrl("export", f"{base}.parquet", "--csv", data_csv)
    real_steps = 2000
    agent = None
    trace = base
    started = time.perf_counter()
    rows = []
    for r in range(a.rounds):
        settings = {} if a.epochs is None else {"epochs": a.epochs}
        model = microbrl.fit("darmdn:10", f"{trace}.parquet", set=settings, seed=seed + 100 * r)
        env = microbrl.ModelEnv(model, initial=trace, max_episode_steps=200)
        if agent is None:
            agent = SAC("MlpPolicy", env, seed=seed, verbose=0, device="cpu")
        else:
            agent.set_env(env)
        agent.learn(total_timesteps=a.model_steps, reset_num_timesteps=False)
        score = evaluate(agent, a.eval, seed)
        print(f"seed {seed} dyna round {r + 1}: {real_steps} real steps, return {score:.1f}", flush=True)
        # One row per round: the agent as it stands after r + 1 rounds, with every real step
        # collected so far (the agent's own episodes of earlier rounds included).
        rows.append({"arm": f"dyna_darmdn10_round{r + 1}", "real_steps": real_steps, "model_steps": a.model_steps * (r + 1), "return": score, "seconds": time.perf_counter() - started})
        if r + 1 < a.rounds:
            real_steps += collect(agent, a.collect, seed, data_csv, r + 1)
            trace = work / f"seed{seed}_real{r + 1}"
            mbrl("import", data_csv, "--system", "pendulum", "--policy", "sac", "--out", trace)
    return rows


def real(seed, steps, arm, a):
    started = time.perf_counter()
    agent = SAC("MlpPolicy", gym.make("Pendulum-v1"), seed=seed, verbose=0, device="cpu")
    agent.learn(total_timesteps=steps)
    score = evaluate(agent, a.eval, seed)
    return {"arm": arm, "real_steps": steps, "model_steps": 0, "return": score, "seconds": time.perf_counter() - started}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--model-steps", type=int, default=8000)
    p.add_argument("--collect", type=int, default=2)
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--converge", type=int, default=20000, help="0: skip the converged arm")
    p.add_argument("--eval", type=int, default=10)
    p.add_argument("--dyna-only", action="store_true", help="skip the two SAC-on-real arms")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    work.mkdir(exist_ok=True)
    rows = []
    for seed in a.seeds:
        arms = dyna(seed, a, work)
        if not a.dyna_only:
            arms.append(real(seed, arms[-1]["real_steps"], "sac_real_same_steps", a))
            if a.converge > 0:
                arms.append(real(seed, a.converge, "sac_real_converged", a))
        for row in arms:
            row["seed"] = seed
            rows.append(row)
            print(row, flush=True)
            with open(out / "results.csv", "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=["seed", "arm", "real_steps", "model_steps", "return", "seconds"])
                w.writeheader()
                w.writerows(rows)


if __name__ == "__main__":
    main()
