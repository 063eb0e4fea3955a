"""Transitions per second of `microbrl.ModelVectorEnv.step` against a plain PyTorch model env
of the same nets, in one run.

The peers are what a PyTorch user writes, under `torch.no_grad()`, on Pendulum (3
observations, 1 action), each with the system's reward and a clip to the observation space:
DARMDN(10)'s per-dimension nets (bench/darmdn_peer.py) stepped autoregressively with
standardisation and the mixture draw; PETS's five members (3 × 200), each row's member
picked at random first and each member run only on its own rows (TS-1 particles, as mbrl-lib
propagates them).
Both envs step the same batch of random actions; the peer's nets have the same architecture
with random weights (speed does not depend on the values).

Usage: python bench/py_model_env.py TRACE.parquet [--steps N] [--repeats R]
Prints Markdown tables: num_envs, microbrl steps/s, peer steps/s, ratio, and microbrl's
per-call time; PETS against both the member-per-row peer and the all-members one; the env's
own Python per call, on ARLin.
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

import microbrl  # first: the CLI's kernel pins, then torch

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from darmdn_peer import MDN  # noqa: E402
from torch import nn  # noqa: E402

torch.set_num_threads(1)


class PetsMember(nn.Module):
    """One PETS member as the preset has it (`model/presets/pets.toml`): 3 hidden layers of
    200, a Gaussian head (mean and log σ) per output dimension."""

    def __init__(self, n_in, n_out, w=200, layers=3):
        super().__init__()
        dims = [n_in] + [w] * layers
        self.trunk = nn.Sequential(*[m for a, b in zip(dims, dims[1:]) for m in (nn.Linear(a, b), nn.Tanh())])
        self.mu = nn.Linear(w, n_out)
        self.log_sigma = nn.Linear(w, n_out)

    def forward(self, x):
        h = self.trunk(x)
        return self.mu(h), torch.exp(self.log_sigma(h))


class PetsPeerEnv:
    """A plain PyTorch vector model env of PETS (5 members) on Pendulum: each row's member
    picked at random, the rows sorted by member, each member run once on its own rows, and
    each row's draw from its member's Gaussian (TS-1 particles)."""

    def __init__(self, n, seed=0):
        torch.manual_seed(seed)
        self.n = n
        self.members = [PetsMember(4, 3).eval() for _ in range(5)]
        self.low = torch.tensor([-1.0, -1.0, -8.0])
        self.high = torch.tensor([1.0, 1.0, 8.0])
        self.gen = torch.Generator().manual_seed(seed)
        self.obs = torch.zeros(n, 3)
        self.obs[:, 0] = 1.0

    @torch.no_grad()
    def step(self, actions):
        a = torch.from_numpy(actions).float()
        x = torch.cat([self.obs, a], 1)
        pick = torch.randint(0, len(self.members), (self.n,), generator=self.gen)
        eps = torch.randn(self.n, 3, generator=self.gen)
        order = torch.argsort(pick)
        counts = torch.bincount(pick, minlength=len(self.members)).tolist()
        mu, sigma = torch.empty(self.n, 3), torch.empty(self.n, 3)
        for member, rows in zip(self.members, order.split(counts)):
            if len(rows):
                mu[rows], sigma[rows] = member(x[rows])
        nxt = torch.clamp(mu + sigma * eps, self.low, self.high)
        theta = torch.atan2(self.obs[:, 1], self.obs[:, 0])
        reward = -(theta**2 + 0.1 * self.obs[:, 2] ** 2 + 0.001 * a[:, 0] ** 2)
        self.obs = nxt
        return nxt.numpy(), reward.numpy()


class PetsAllMembersPeerEnv(PetsPeerEnv):
    """The PETS peer as it was before mbrl drew each row's member first: every member on
    every row, then each row's draw from a member picked at random. It measures what the
    member-per-row evaluation is worth, not an implementation."""

    @torch.no_grad()
    def step(self, actions):
        a = torch.from_numpy(actions).float()
        x = torch.cat([self.obs, a], 1)
        outs = [m(x) for m in self.members]
        mu = torch.stack([o[0] for o in outs])
        sigma = torch.stack([o[1] for o in outs])
        pick = torch.randint(0, len(self.members), (self.n,), generator=self.gen)
        rows = torch.arange(self.n)
        eps = torch.randn(self.n, 3, generator=self.gen)
        nxt = torch.clamp(mu[pick, rows] + sigma[pick, rows] * eps, self.low, self.high)
        theta = torch.atan2(self.obs[:, 1], self.obs[:, 0])
        reward = -(theta**2 + 0.1 * self.obs[:, 2] ** 2 + 0.001 * a[:, 0] ** 2)
        self.obs = nxt
        return nxt.numpy(), reward.numpy()


class PeerEnv:
    """A plain PyTorch vector model env of DARMDN(10) on Pendulum."""

    def __init__(self, n, seed=0):
        torch.manual_seed(seed)
        self.d, self.n = 3, n
        self.nets = [MDN(4 + j).eval() for j in range(self.d)]
        self.x_mean, self.x_std = torch.zeros(4), torch.ones(4)
        self.y_mean, self.y_std = torch.zeros(3), torch.ones(3)
        self.low = torch.tensor([-1.0, -1.0, -8.0])
        self.high = torch.tensor([1.0, 1.0, 8.0])
        self.gen = torch.Generator().manual_seed(seed)
        self.obs = torch.zeros(n, 3)
        self.obs[:, 0] = 1.0

    @torch.no_grad()
    def step(self, actions):
        a = torch.from_numpy(actions).float()
        x = (torch.cat([self.obs, a], 1) - self.x_mean) / self.x_std
        ys = []
        for m in self.nets:
            mu, sigma, w = m(torch.cat([x] + [y[:, None] for y in ys], 1))
            k = torch.multinomial(w, 1, generator=self.gen)
            eps = torch.randn(self.n, generator=self.gen)
            ys.append(mu.gather(1, k).squeeze(1) + sigma.gather(1, k).squeeze(1) * eps)
        nxt = torch.clamp(torch.stack(ys, 1) * self.y_std + self.y_mean, self.low, self.high)
        theta = torch.atan2(self.obs[:, 1], self.obs[:, 0])
        reward = -(theta**2 + 0.1 * self.obs[:, 2] ** 2 + 0.001 * a[:, 0] ** 2)
        self.obs = nxt
        return nxt.numpy(), reward.numpy()


def best_us(call, calls=20000, repeats=7):
    """Fastest of `repeats` timings, in µs per call: the least disturbed by other work."""
    out = []
    for _ in range(repeats):
        started = time.perf_counter()
        for _ in range(calls):
            call()
        out.append((time.perf_counter() - started) / calls * 1e6)
    return min(out)


def env_overhead(trace):
    """The env's own Python per step call, measured where it is not swamped by the model: on
    ARLin (a ~3 µs native step), as the difference of the fastest of 7 × 20,000 calls of the
    env's step and of the native transition it wraps."""
    model = microbrl.fit("arlin", trace)
    action = np.array([[0.5]])
    single = microbrl.ModelEnv(model, max_episode_steps=10**9)
    single.reset(seed=0)
    vector = microbrl.ModelVectorEnv(model, num_envs=1, max_episode_steps=10**9)
    vector.reset(seed=0)
    rng, rows = microbrl.models.Rng(0), np.ascontiguousarray(vector._obs)
    native = best_us(lambda: model._native.transition(rows, action, rng))
    print("\n| env (ARLin, num_envs 1) | µs per step call | native transition | the env's Python |")
    print("|---|---:|---:|---:|")
    for name, env, act in [("ModelEnv", single, action[0]), ("ModelVectorEnv", vector, action)]:
        step = best_us(lambda: env.step(act))
        print(f"| {name} | {step:.1f} | {native:.1f} | {step - native:.1f} |")


def rate(step, actions, steps, repeats):
    """Median over repeats of transitions per second."""
    n = actions.shape[1]
    out = []
    for _ in range(repeats):
        started = time.perf_counter()
        for t in range(steps):
            step(actions[t])
        out.append(steps * n / (time.perf_counter() - started))
    return statistics.median(out)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("trace")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    # One epoch: the benchmark times stepping, not the fit, which it keeps whatever its
    # health check says (checked once, as `mbrl bench` does).
    short = dict(set={"epochs": 1}, seed=0, fit_attempts=1, keep_unhealthy=True)
    models = {
        "darmdn:10": microbrl.fit("darmdn:10", a.trace, **short),
        "pets": microbrl.fit("pets", a.trace, **short),
    }
    print("| model | num_envs | microbrl steps/s | PyTorch peer steps/s | ratio | µs per step call | of which the env's Python |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, model in models.items():
        for n in [1, 16, 256]:
            actions = np.random.default_rng(0).uniform(-2, 2, (a.steps, n, 1))
            env = microbrl.ModelVectorEnv(model, num_envs=n, max_episode_steps=10**9)
            env.reset(seed=0)
            ours = rate(env.step, actions, a.steps, a.repeats)
            # The native batched step alone (model, reward, termination), without the env's
            # Python around it: what the env adds per call.
            rng = microbrl.models.Rng(0)
            rows = np.ascontiguousarray(env._obs)
            native = rate(lambda u: model._native.transition(rows, np.ascontiguousarray(u), rng), actions, a.steps, a.repeats)
            peer_env = PeerEnv(n) if name == "darmdn:10" else PetsPeerEnv(n)
            peer = rate(peer_env.step, actions, a.steps, a.repeats)
            peer_text, ratio = f"{peer:,.0f}", f"{ours / peer:.2f}×"
            per_call, native_call = 1e6 * n / ours, 1e6 * n / native
            print(f"| {name} | {n} | {ours:,.0f} | {peer_text} | {ratio} | {per_call:,.1f} | {per_call - native_call:,.1f} |")
    print("\n| PETS, num_envs | microbrl steps/s | member-per-row peer | all-members peer |")
    print("|---:|---:|---:|---:|")
    for n in [1, 16, 256]:
        actions = np.random.default_rng(0).uniform(-2, 2, (a.steps, n, 1))
        env = microbrl.ModelVectorEnv(models["pets"], num_envs=n, max_episode_steps=10**9)
        env.reset(seed=0)
        ours = rate(env.step, actions, a.steps, a.repeats)
        cells = [f"{p:,.0f} ({ours / p:.2f}×)" for p in (rate(cls(n).step, actions, a.steps, a.repeats) for cls in (PetsPeerEnv, PetsAllMembersPeerEnv))]
        print(f"| {n} | {ours:,.0f} | {cells[0]} | {cells[1]} |")
    env_overhead(a.trace)


if __name__ == "__main__":
    main()
