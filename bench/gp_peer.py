"""The authors' GP, as their gpytorch code fits it, on the folds `mbrl eval` uses: the peer of
`gp@reference` (issue "The GP on sincos is short").

The model is ramp-kits/rl_simulator's
`benchmark/acrobot_sincos/submissions/gpytorch/generative_regressor.py` (commit 4d4681a),
written again here from its description, not copied: per target dimension j one
`ExactGP` with a `ConstantMean` and `InducingPointKernel(ScaleKernel(RBFKernel(ard)))` over
up to 1,000 random training inputs (trained with the rest), a `GaussianLikelihood` whose
noise is bounded below by its starting value, float64, the inputs (the 7 features, then
targets 0..j) and the target standardised by their training mean and standard deviation,
50 full-batch Adam steps at lr 5e-2 on the exact marginal likelihood, started from the
file's hand-set noise, outputscale and lengthscales.

Scoring follows `mbrl eval`'s definitions, computed here with numpy: R2 of the
teacher-forced predictive mean on the test file, per dimension and averaged; R2(10) of the
mean of F sampled 10-step futures (each dimension drawn from its predictive Gaussian, noise
included, the drawn values fed to the later dimensions, the recorded actions followed) at S
seeded starts. The starts are this script's own draw, so R2(10) agrees with mbrl's in
distribution, not start for start.

With `--starts-from FUTURES.mcap` (what `mbrl eval` wrote for the same test file), each fold's
R2(L) is scored on mbrl's own starts for that fold instead, and mbrl's R2(L) is recomputed
here from its logged futures, so that the two compare start for start: with 100 starts, the
draw of starts alone moves one fold's R2(L) by ~0.08 (measured on fold 0: the same fitted
peer scored 0.957 on its own starts, 0.880 on mbrl's). mbrl's starts depend only on its seed, the fold
and the test file, so the futures of a 10-second `mbrl eval --models arlin --folds 10` on the
same files give the same starts as a GP run (the mbrl_* fields are then ARLin's).

`--inducing-seed S` fits with another random choice of the 1,000 inducing points (the authors
draw them at random), on the same starts and with the same futures' normals: the spread of
R2(L) between equally valid fits.

`--redraws K` scores R2(L) K more times on the same fitted model and the same starts, each
with futures drawn from a generator of its own: the spread of R2(L) that the futures' draw
alone makes. `--exact-variance` scores each redraw a second time with the exact predictive
variance. For this model the two are the same to the bit: with an `InducingPointKernel`,
gpytorch predicts through its SGPR prediction strategy, which `fast_pred_var` does not change.

Usage: python bench/gp_peer.py TRAIN.csv TEST.csv [--folds 2] [--starts 20] [--futures 20]
           [--only-folds 0,1,2] [--starts-from FUTURES.mcap [--check-only]]
           [--redraws 4 [--exact-variance]] [--inducing-seed 1]
       (reference-CSV files: the authors' X_train.csv, or `mbrl export TRACE --csv`)
Prints one JSON line per fold. Needs gpytorch (`pip install gpytorch==1.15.2`); not used by
the tests or the demo, so not in requirements.txt.
"""
import argparse
import json
import math
import time

import numpy as np
import polars as pl
import torch

import gpytorch

torch.set_num_threads(1)
torch.set_default_dtype(torch.float64)

OBS = ["cos_theta_1", "sin_theta_1", "cos_theta_2", "sin_theta_2", "theta_dot_1", "theta_dot_2"]
ACT = "torque"
# Per target dimension (OBS order): noise, outputscale, one lengthscale per input.
START = [
    (0.000004, 0.5, [2.78, 2.86, 21.48, 8.26, 4.1, 15.39, 5.01]),
    (0.0001, 1.0, [2.78, 2.86, 21.48, 8.26, 4.1, 15.39, 5.01, 11.13]),
    (0.0001, 2.5, [1.82, 11.3, 31.83, 6.89, 13.38, 4.23, 2.75, 12.53, 1.0]),
    (0.00005, 2.5, [1.67, 7.4, 30.73, 6.85, 11.84, 3.33, 2.75, 11.58, 1.0, 1.0]),
    (0.00005, 1.5, [1.69, 3.2, 36.56, 11.16, 16.88, 2.97, 4.82, 11.62, 1.0, 1.0, 1.0]),
    (0.00005, 2.5, [2.27, 2.8, 39.75, 14.13, 14.15, 4.03, 4.68, 12.01, 1.0, 1.0, 1.0, 1.0]),
]


def episodes(csv):
    """Per episode: observations [T+1, 6] and actions [T] (the reference CSV's layout)."""
    df = pl.read_csv(csv)
    obs, act, restart = df.select(OBS).to_numpy(), df[ACT].to_numpy(), df["restart"].fill_null(0).to_numpy()
    starts = [i for i in range(len(df)) if restart[i] == 1] + [len(df)]
    out = []
    for a, b in zip(starts, starts[1:]):
        out.append((obs[a:b], act[a : b - 1]))
    return out


def transitions(eps):
    x = np.concatenate([np.column_stack([o[:-1], a]) for o, a in eps])
    y = np.concatenate([o[1:] for o, _ in eps])
    return x, y


class AuthorsGP(gpytorch.models.ExactGP):
    def __init__(self, x, y, likelihood, inducing, zero_mean=False):
        super().__init__(x, y, likelihood)
        # The authors' prior mean is a constant that Adam fits with the rest; `--zero-mean`
        # holds it at 0, the training mean of the standardised target, as mbrl's GP does.
        self.mean_module = gpytorch.means.ZeroMean() if zero_mean else gpytorch.means.ConstantMean()
        self.base = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=x.shape[1]))
        self.covar_module = gpytorch.kernels.InducingPointKernel(self.base, inducing_points=x[inducing].clone(), likelihood=likelihood)

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class Dimension:
    """One target dimension's GP with its scalers."""

    def __init__(self, j, x, y, rng, iterations, lr, inducing_rng=None, zero_mean=False):
        noise, scale, lengthscales = START[j]
        self.x_mean, self.x_std = x.mean(0), x.std(0)
        self.y_mean, self.y_std = y.mean(), y.std()
        xs = torch.tensor((x - self.x_mean) / self.x_std)
        ys = torch.tensor((y - self.y_mean) / self.y_std)
        inducing = rng.choice(len(xs), min(len(xs), 1000), replace=False)
        if inducing_rng is not None:
            # Another equally valid fit: other inducing points, while `rng` moves on as in
            # the default run, so that the starts and the futures' normals stay the same.
            inducing = inducing_rng.choice(len(xs), min(len(xs), 1000), replace=False)
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(noise_constraint=gpytorch.constraints.GreaterThan(noise))
        self.model = AuthorsGP(xs, ys, self.likelihood, torch.tensor(inducing), zero_mean)
        self.model.initialize(**{
            "likelihood.noise_covar.noise": noise,
            "base.outputscale": scale,
            "base.base_kernel.lengthscale": torch.tensor(lengthscales),
        })
        self.model.train()
        self.likelihood.train()
        optimiser = torch.optim.Adam(self.model.parameters(), lr=lr)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(self.likelihood, self.model)
        for _ in range(iterations):
            optimiser.zero_grad()
            loss = -mll(self.model(xs), ys).sum()
            loss.backward()
            optimiser.step()
        self.model.eval()
        self.likelihood.eval()

    def predict(self, x, fast_variance=True):
        # The authors predict under `fast_pred_var` (LOVE: a low-rank approximation of the
        # predictive covariance); `fast_variance=False` computes it exactly, as mbrl does.
        with torch.no_grad(), gpytorch.settings.fast_pred_var(fast_variance):
            p = self.likelihood(self.model(torch.tensor((x - self.x_mean) / self.x_std)))
            mean, var = p.mean.numpy(), p.variance.numpy()
        return mean * self.y_std + self.y_mean, np.sqrt(np.abs(var)) * self.y_std

    def hyper(self):
        constant = getattr(self.model.mean_module, "constant", None)
        return {
            "constant": None if constant is None else round(float(constant.item()), 6),
            "noise": float(self.likelihood.noise.item()),
            "outputscale": float(self.model.base.outputscale.item()),
            "lengthscales": [round(float(v), 4) for v in self.model.base.base_kernel.lengthscale.flatten()],
        }


def r2(prediction, truth):
    return 1.0 - float(np.sum((truth - prediction) ** 2) / np.sum((truth - truth.mean()) ** 2))


def mbrl_futures(path, split="test"):
    """Per fold, from a futures MCAP that `mbrl eval` wrote: its starts (episode, step) and
    its own R2(L) recomputed here from its logged futures (mean of the futures at the
    horizon against the recorded state), so that the peer can be scored on the same starts."""
    from mcap.reader import make_reader

    by_fold = {}
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages():
            d = json.loads(message.data)
            if d["split"] != split:
                continue
            start = (d["start_episode"], d["start_step"])
            path_ = np.array([d["observations"][name] for name in OBS]).T
            by_fold.setdefault(d["fold"], {}).setdefault(start, []).append(path_)
    return {fold: (sorted(starts), starts) for fold, starts in by_fold.items()}


def logged_r2(test, given, paths, horizon):
    """mbrl's R2(L) per dimension from its logged futures, after checking that each logged
    start is the recorded state of this test file."""
    for e, st in given:
        assert np.allclose(paths[(e, st)][0][0], test[e][0][st]), f"start {(e, st)} is not this test file's state"
    truth = np.array([test[e][0][st + horizon] for e, st in given])
    at_h = np.array([np.mean([p[horizon] for p in paths[start]], axis=0) for start in given])
    return [r2(at_h[:, j], truth[:, j]) for j in range(truth.shape[1])]


def teacher_forced_r2(dims, eps):
    x, y = transitions(eps)
    teacher = []
    for j, g in enumerate(dims):
        mean, _ = g.predict(np.column_stack([x, y[:, :j]]))
        teacher.append(r2(mean, y[:, j]))
    return teacher


def pick_starts(eps, starts, horizon, rng):
    candidates = [(e, s) for e, (o, _) in enumerate(eps) for s in range(len(o) - horizon)]
    return [candidates[i] for i in sorted(rng.choice(len(candidates), min(starts, len(candidates)), replace=False))]


def futures_r2(dims, eps, picked, futures, horizon, rng, fast_variance=True):
    """R2(L) per dimension of the mean of `futures` sampled futures at each start."""
    state = np.repeat(np.array([eps[e][0][s] for e, s in picked]), futures, axis=0)
    for h in range(horizon):
        action = np.repeat(np.array([eps[e][1][s + h] for e, s in picked]), futures)
        features = np.column_stack([state, action])
        drawn = np.zeros_like(state)
        for j, g in enumerate(dims):
            mean, sd = g.predict(np.column_stack([features, drawn[:, :j]]), fast_variance)
            drawn[:, j] = mean + sd * rng.standard_normal(len(mean))
        state = drawn
    at_horizon = state.reshape(len(picked), futures, -1).mean(1)
    truth = np.array([eps[e][0][s + horizon] for e, s in picked])
    return [r2(at_horizon[:, j], truth[:, j]) for j in range(truth.shape[1])]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("train")
    p.add_argument("test")
    p.add_argument("--folds", type=int, default=10)
    p.add_argument("--starts", type=int, default=100)
    p.add_argument("--futures", type=int, default=100)
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--lr", type=float, default=5e-2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only-folds", help="comma-separated folds to run (default: all)")
    p.add_argument("--starts-from", help="mbrl eval's futures.mcap: score R2(L) on its starts, and recompute its R2(L)")
    p.add_argument("--check-only", action="store_true", help="with --starts-from: only recompute mbrl's R2(L) per fold")
    p.add_argument("--redraws", type=int, default=0,
                   help="score R2(L) again on the same starts with this many other futures seeds (the draw's own spread)")
    p.add_argument("--inducing-seed", type=int,
                   help="draw the inducing points from this seed instead (the same starts and futures' draws)")
    p.add_argument("--zero-mean", action="store_true",
                   help="a prior mean held at 0 (mbrl's GP) instead of the authors' fitted constant")
    p.add_argument("--exact-variance", action="store_true",
                   help="also score every draw with the exact predictive variance instead of fast_pred_var")
    a = p.parse_args()
    train, test = episodes(a.train), episodes(a.test)
    logged = mbrl_futures(a.starts_from) if a.starts_from else {}
    only = {int(f) for f in a.only_folds.split(",")} if a.only_folds else None
    if a.check_only:
        for fold, (given, paths) in sorted(logged.items()):
            print(json.dumps({"fold": fold, "starts": len(given), f"mbrl_r2_{a.horizon}_recomputed": float(np.mean(logged_r2(test, given, paths, a.horizon)))}))
        return
    # mbrl's folds: contiguous groups of episodes, sizes differing by at most one.
    bounds = [round(k * len(train) / a.folds) for k in range(a.folds + 1)]
    for fold in range(a.folds):
        if only is not None and fold not in only:
            continue
        held = set(range(bounds[fold], bounds[fold + 1]))
        x, y = transitions([e for i, e in enumerate(train) if i not in held])
        rng = np.random.default_rng([a.seed, fold])
        torch.manual_seed(7)
        started = time.process_time()
        inducing_rng = None if a.inducing_seed is None else np.random.default_rng([a.inducing_seed, fold, 2000])
        dims = [Dimension(j, np.column_stack([x, y[:, :j]]), y[:, j], rng, a.iterations, a.lr, inducing_rng, a.zero_mean)
                for j in range(y.shape[1])]
        train_s = time.process_time() - started
        started = time.process_time()
        extra = {}
        given = None
        if fold in logged:
            given, paths = logged[fold]
            mbrl_long = logged_r2(test, given, paths, a.horizon)
            extra = {"starts": "mbrl's", f"mbrl_r2_{a.horizon}_recomputed": float(np.mean(mbrl_long)),
                     f"mbrl_r2_{a.horizon}_recomputed_by_dimension": mbrl_long}
        teacher = teacher_forced_r2(dims, test)
        picked = given if given is not None else pick_starts(test, a.starts, a.horizon, rng)
        # Draw 0 continues the fold's generator (the figures of runs without --redraws); the
        # redraws and the exact-variance draws each start a generator of their own, so that
        # the fast and the exact variance see the same normals.
        draw_seed = lambda k: np.random.default_rng([a.seed, fold, 1000 + k])
        long = futures_r2(dims, test, picked, a.futures, a.horizon, rng)
        draws = []
        for k in range(1, a.redraws + 1):
            for fast in [True, False] if a.exact_variance else [True]:
                started_draw = time.process_time()
                by_dim = futures_r2(dims, test, picked, a.futures, a.horizon, draw_seed(k), fast)
                draws.append({"draw": k, "variance": "fast_pred_var" if fast else "exact",
                              f"r2_{a.horizon}": float(np.mean(by_dim)), f"r2_{a.horizon}_by_dimension": by_dim,
                              "cpu_s": round(time.process_time() - started_draw, 1)})
        if draws:
            extra["redraws"] = draws
        print(json.dumps({**extra,
            "fold": fold,
            "inducing_seed": a.inducing_seed,
            "prior_mean": "zero" if a.zero_mean else "constant",
            "train_transitions": len(x),
            "r2": float(np.mean(teacher)),
            "r2_by_dimension": teacher,
            f"r2_{a.horizon}": float(np.mean(long)),
            f"r2_{a.horizon}_by_dimension": long,
            "train_cpu_s": round(train_s, 1),
            "score_cpu_s": round(time.process_time() - started, 1),
            "hyper": [g.hyper() for g in dims],
        }), flush=True)


if __name__ == "__main__":
    main()
