"""PyTorch peer for the planning benchmark with DARMDN(10).

Measures the wall-clock seconds of ONE planning step. Random shooting (the
default): 100 random action sequences of length 10, each rolled out with 5
particles (a batch of 500 rows) through a DARMDN(10) Acrobot model, sampling
each of the 4 next-observation dimensions autoregressively from its mixture,
then scoring sequences by the particle-mean of summed rewards and returning
the first action of the best one. --planner icem and --planner mppi run the
same rollouts inside iCEM (coloured noise through torch.fft, 3 iterations of
a population 100, 80, 64, 10 elites, 30 % kept and shifted) and MPPI (one
weighted update of 100 samples around a shifted nominal plan, lambda 0.1,
sigma 1.0), both searching the continuous relaxation [-1, 1] of Acrobot's
torque and taking the nearest of its three values, with mbrl's defaults.

Why: in model-based RL this step runs once per real environment step, so
its latency (not training throughput) bounds how fast an agent can act.
The Rust binary times its own planner and then runs this script in the same
run; this is the "plain PyTorch, eager mode, no_grad" reference point, kept
idiomatic on purpose (4 separate nn.Modules, Python loops over horizon and
target dimensions, no torch.compile).

The model is trained briefly first (untimed) only so that its weights, and
therefore the sampled trajectories and the softmax/exp values, are realistic
rather than random-init. Timing reports the median over --repeats steps
after 2 untimed warm-up steps, because single steps are short and noisy.

Prints exactly one JSON line on stdout; everything else goes to stderr.
"""
import argparse
import json
import math
import statistics
import sys
import time

from pathlib import Path

# The project sits beside shared/ (see the README); --csv overrides.
DEFAULT_CSV = str(Path(__file__).resolve().parents[2] / "shared/reference-data/acrobot/linear/X_train.csv")
BATCH = 50
N_SEQ, PARTICLES, HORIZON, N_ACTIONS = 100, 5, 10, 3


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--csv", default=DEFAULT_CSV)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--train-epochs", type=int, default=1)
    p.add_argument("--planner", choices=["rs", "icem", "mppi"], default="rs")
    return p.parse_args()


ARGS = parse_args()
import torch  # noqa: E402

# Before any tensor work, so the intra-op pool matches the Rust side's threads.
torch.set_num_threads(ARGS.threads)

import numpy as np  # noqa: E402
import polars as pl  # noqa: E402
from torch import nn  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def features(th1, th2, d1, d2, a):
    # Raw angles plus sin/cos; shared by training and planning so the model
    # sees identical inputs in both places. Works for numpy and torch.
    lib = torch if isinstance(th1, torch.Tensor) else np
    return lib.stack([th1, lib.sin(th1), lib.cos(th1), th2, lib.sin(th2),
                      lib.cos(th2), d1, d2, a], 1)


def load(path):
    """Return (features [N,9], targets [N,4], first observation [4])."""
    df = pl.read_csv(path)
    obs = df.select(["theta_1", "theta_2", "theta_dot_1", "theta_dot_2"]).to_numpy()
    torque, restart = df["torque"].to_numpy(), df["restart"].to_numpy()
    # Pair t -> t+1 only inside an episode: t must carry an action (the
    # terminal-observation rows have none) and t+1 must not be a restart.
    t = np.arange(len(df) - 1)
    keep = t[~np.isnan(torque[:-1]) & (restart[1:] != 1)]
    o = obs[keep]
    f = features(o[:, 0], o[:, 1], o[:, 2], o[:, 3], torque[keep])
    return f.astype(np.float32), obs[keep + 1].astype(np.float32), obs[0].astype(np.float32)


from darmdn_peer import MDN, mdn_nll  # noqa: E402


def train(nets, X, Y, epochs):
    # Only to get non-random weights; the planning timing is what matters, so
    # this trains on all transitions with no validation or LR schedule.
    opts = [torch.optim.Adam(m.parameters(), lr=1e-3, amsgrad=True) for m in nets]
    for m in nets:
        m.train()
    for e in range(epochs):
        order, total = torch.randperm(len(X)), 0.0
        for s in range(0, len(X), BATCH):
            xb, yb = X[order[s:s + BATCH]], Y[order[s:s + BATCH]]
            for j, (m, o) in enumerate(zip(nets, opts)):
                o.zero_grad(set_to_none=True)
                loss = mdn_nll(*m(torch.cat([xb, yb[:, :j]], 1)), yb[:, j])
                loss.backward()
                o.step()
                total += loss.item()
        log(f"train epoch {e}: mean summed loss {total / math.ceil(len(X) / BATCH):.4f}")


def returns(nets, obs0, seqs, x_mean, x_std, y_mean, y_std, gen):
    """Particle-mean summed rewards of action-index sequences [n, HORIZON]."""
    n = len(seqs)
    b = n * PARTICLES
    # Particles of a sequence are adjacent rows, so the final score is a
    # plain view(n, PARTICLES).mean(1) without any gather.
    acts = seqs.repeat_interleave(PARTICLES, dim=0).float()
    obs = obs0.expand(b, 4)
    ret = torch.zeros(b)
    for t in range(HORIZON):
        x = (features(obs[:, 0], obs[:, 1], obs[:, 2], obs[:, 3], acts[:, t]) - x_mean) / x_std
        ys = []
        for j, m in enumerate(nets):
            # Condition on the already sampled (standardised) y^1..y^{j-1},
            # exactly the inputs the network was trained with.
            mu, sigma, w = m(torch.cat([x] + [y[:, None] for y in ys], 1))
            k = torch.multinomial(w, 1, generator=gen)
            eps = torch.randn(b, generator=gen)
            ys.append(mu.gather(1, k).squeeze(1) + sigma.gather(1, k).squeeze(1) * eps)
        obs = torch.stack(ys, 1) * y_std + y_mean
        ret += 2.0 - torch.cos(obs[:, 0]) - torch.cos(obs[:, 0] + obs[:, 1])
    return ret.view(n, PARTICLES).mean(1)


def plan_step(nets, obs0, x_mean, x_std, y_mean, y_std, gen):
    """One random-shooting step; returns the chosen first action."""
    seqs = torch.randint(0, N_ACTIONS, (N_SEQ, HORIZON), generator=gen)
    score = returns(nets, obs0, seqs, x_mean, x_std, y_mean, y_std, gen)
    return int(seqs[score.argmax(), 0])


def to_indices(u):
    # Torque values -1, 0, 1 are the relaxation's points -1, 0, 1: the nearest
    # value's index is round(u) + 1.
    return (torch.round(u.clamp(-1, 1)) + 1).long()


def coloured(n, beta, gen):
    """n series of HORIZON values with a 1/f^beta spectrum (Timmer & Koenig)."""
    f = torch.fft.rfftfreq(HORIZON, dtype=torch.float64)
    scale = torch.clamp(f, min=1.0 / HORIZON) ** (-beta / 2)
    w = scale[1:].clone()
    w[-1] *= (1 + HORIZON % 2) / 2.0
    sigma = 2 * torch.sqrt((w ** 2).sum()) / HORIZON
    sr = torch.randn(n, len(f), generator=gen, dtype=torch.float64) * scale
    si = torch.randn(n, len(f), generator=gen, dtype=torch.float64) * scale
    if HORIZON % 2 == 0:
        si[:, -1] = 0
        sr[:, -1] *= math.sqrt(2)
    si[:, 0] = 0
    sr[:, 0] *= math.sqrt(2)
    return (torch.fft.irfft(torch.complex(sr, si), n=HORIZON) / sigma).float()


class ICem:
    ELITES, DECAY, KEEP, MOMENTUM, STD, ITERS, BETA = 10, 1.25, 0.3, 0.1, 0.5, 3, 2.0

    def __init__(self):
        self.mean, self.kept = torch.zeros(HORIZON), torch.zeros(0, HORIZON)

    def step(self, nets, obs0, stats, gen):
        mean, std = self.mean, torch.full((HORIZON,), self.STD)
        keep = round(self.KEEP * self.ELITES)
        best, best_u, elites = -math.inf, None, self.kept
        for i in range(self.ITERS):
            n = max(round(N_SEQ / self.DECAY ** i), 2 * self.ELITES)
            pop = (mean + std * coloured(n, self.BETA, gen)).clamp(-1, 1)
            pop = torch.cat([pop, elites[:keep] if i else self.kept])
            if i == self.ITERS - 1:
                pop = torch.cat([pop, mean[None]])
            score = returns(nets, obs0, to_indices(pop), *stats, gen)
            order = score.argsort(descending=True)
            if score[order[0]] > best:
                best, best_u = float(score[order[0]]), pop[order[0]]
            elites = pop[order[:self.ELITES]]
            mean = self.MOMENTUM * mean + (1 - self.MOMENTUM) * elites.mean(0)
            std = self.MOMENTUM * std + (1 - self.MOMENTUM) * elites.std(0, unbiased=False)
        self.mean = torch.cat([mean[1:], torch.zeros(1)])
        last = (self.STD * torch.randn(keep, 1, generator=gen)).clamp(-1, 1)
        self.kept = torch.cat([elites[:keep, 1:], last], 1)
        return int(to_indices(best_u)[0])


class Mppi:
    LAMBDA, SIGMA = 0.1, 1.0

    def __init__(self):
        self.nominal = torch.zeros(HORIZON)

    def step(self, nets, obs0, stats, gen):
        eps = self.SIGMA * torch.randn(N_SEQ, HORIZON, generator=gen)
        eps[0] = 0  # the nominal plan itself is a sample
        u = (self.nominal + eps).clamp(-1, 1)
        r = returns(nets, obs0, to_indices(u), *stats, gen)
        w = torch.exp((r - r.max()) / self.LAMBDA)
        plan = (w[:, None] * u).sum(0) / w.sum()
        # mbrl scores the executed plan once more for its plan logs.
        returns(nets, obs0, to_indices(plan)[None], *stats, gen)
        self.nominal = torch.cat([plan[1:], torch.zeros(1)])
        return int(to_indices(plan)[0])


def main():
    torch.manual_seed(ARGS.seed)
    feats, targets, first_obs = load(ARGS.csv)
    log(f"loaded {len(feats)} transitions; start obs {first_obs.tolist()}")
    x_mean, x_std = feats.mean(0), feats.std(0) + 1e-8
    y_mean, y_std = targets.mean(0), targets.std(0) + 1e-8
    X = torch.from_numpy((feats - x_mean) / x_std)
    Y = torch.from_numpy((targets - y_mean) / y_std)
    nets = [MDN(X.shape[1] + j) for j in range(Y.shape[1])]
    train(nets, X, Y, ARGS.train_epochs)

    stats = [torch.from_numpy(a) for a in (x_mean, x_std, y_mean, y_std)]
    obs0 = torch.from_numpy(first_obs)
    gen = torch.Generator().manual_seed(ARGS.seed)
    for m in nets:
        m.eval()  # BN uses running stats, dropout off: deterministic network
    times, action = [], None
    planner = {"icem": ICem, "mppi": Mppi}.get(ARGS.planner)
    planner = planner() if planner else None
    with torch.no_grad():
        for i in range(2 + ARGS.repeats):
            t0 = time.perf_counter()
            if planner:
                action = planner.step(nets, obs0, stats, gen)
            else:
                action = plan_step(nets, obs0, *stats, gen)
            dt = time.perf_counter() - t0
            if i >= 2:  # first calls pay one-off allocation/dispatch costs
                times.append(dt)
    log(f"step times (s): {[round(t, 5) for t in times]}")

    print(json.dumps({
        "peer": "pytorch-python", "what": f"{ARGS.planner}_planning_step_darmdn10",
        "n": N_SEQ, "particles": PARTICLES, "horizon": HORIZON,
        "seconds_per_step": statistics.median(times) if times else None,
        "chosen_action": action,
    }))


if __name__ == "__main__":
    main()
