"""Fitting, loading, predicting, sampling, densities and futures, against the CLI (the same
seed gives the CLI's weights byte for byte) and an independent numpy least squares (ARLin
has a closed form)."""
import json

import numpy as np
import polars as pl
import pytest

import microbrl
from conftest import mbrl


@pytest.fixture(scope="session")
def pendulum_models(work, traces):
    """DARMDN(3) and PETS trained by the CLI, three epochs each."""
    out = {}
    for name in ["darmdn:3", "pets"]:
        base = work / f"cli_{name.replace(':', '_')}"
        mbrl("train", "--model", name, "--trace", f"{traces['pendulum']}.parquet", "--set", "epochs=3", "--seed", "5", "--out", base)
        out[name] = base
    return out


def transitions(frame: pl.DataFrame, system: microbrl.System):
    """(observations, actions, next observations) of every step, never across episodes."""
    names = system.observation_names
    action = system.spec["action"]
    action_names = action["names"] if action["type"] == "box" else [action["name"]]
    o, a, x = [], [], []
    for _, rows in frame.group_by(["episode"], maintain_order=True):
        rows = rows.sort("step")
        obs = rows.select(names).to_numpy()
        acts = rows.select(action_names).to_numpy()
        o.append(obs[:-1])
        a.append(acts[:-1])
        x.append(obs[1:])
    return np.vstack(o), np.vstack(a), np.vstack(x)


def test_fit_gives_the_clis_weights_byte_for_byte(work, traces, pendulum_models):
    for name, cli_base in pendulum_models.items():
        model = microbrl.fit(name, f"{traces['pendulum']}.parquet", set={"epochs": 3}, seed=5)
        assert model.name == name and model.system.name == "pendulum"
        ours = work / f"py_{name.replace(':', '_')}"
        model.save(ours)
        assert ours.with_suffix(".safetensors").read_bytes() == cli_base.with_suffix(".safetensors").read_bytes(), name
        sidecar = json.loads(cli_base.with_suffix(".json").read_text())
        assert model.sidecar["model"] == sidecar["model"]
        timeless = lambda t: {k: v for k, v in t.items() if k != "train_seconds"}
        assert timeless(model.sidecar["training"]) == timeless(sidecar["training"])


def test_a_loaded_model_predicts_and_samples_as_the_fitted_one(traces, pendulum_models):
    system = microbrl.System("pendulum")
    o, a, x = transitions(pl.read_parquet(f"{traces['pendulum']}.parquet"), system)
    for name, base in pendulum_models.items():
        loaded = microbrl.load_model(base)
        fitted = microbrl.fit(name, f"{traces['pendulum']}.parquet", set={"epochs": 3}, seed=5)
        assert loaded.sidecar["system"] == "pendulum" and loaded.density == "exact"
        mean = loaded.predict_mean(o, a)
        assert mean.shape == x.shape and np.array_equal(mean, fitted.predict_mean(o, a))
        s1 = loaded.sample(o, a, seed=3)
        assert np.array_equal(s1, fitted.sample(o, a, seed=3))
        assert not np.array_equal(s1, loaded.sample(o, a, seed=4))
        rng = microbrl.models.Rng(3)
        assert np.array_equal(loaded.sample(o, a, rng=rng), s1)
        assert not np.array_equal(loaded.sample(o, a, rng=rng), s1), "the generator advances"
        # The model learned something: the true next steps are far likelier than shuffled ones.
        here = loaded.log_density(o, a, x)
        shuffled = loaded.log_density(o, a, x[np.random.default_rng(0).permutation(len(x))])
        assert np.isfinite(here).all() and here.mean() > shuffled.mean() + 5
        assert np.array_equal(here, fitted.log_density(o, a, x))


def test_fits_from_arrays_and_frames_are_the_clis_fit_of_the_same_rows(work, traces, pendulum_models):
    system = microbrl.System("pendulum")
    frame = pl.read_parquet(f"{traces['pendulum']}.parquet")
    o, a, x = transitions(frame, system)
    episodes = np.repeat(sorted(set(frame["episode"].to_list())), 60)
    cli = pendulum_models["darmdn:3"]
    for model in (
        microbrl.fit_arrays("darmdn:3", "pendulum", o, a, x, episodes, set={"epochs": 3}, seed=5),
        microbrl.fit("darmdn:3", frame, system="pendulum", set={"epochs": 3}, seed=5),
    ):
        path = work / "from_memory"
        model.save(path)
        assert path.with_suffix(".safetensors").read_bytes() == cli.with_suffix(".safetensors").read_bytes()
    with pytest.raises(ValueError, match="system="):
        microbrl.fit("darmdn:3", frame, set={"epochs": 1})
    with pytest.raises(ValueError, match="episodes has 5 rows"):
        microbrl.fit_arrays("darmdn:3", "pendulum", o, a, x, episodes[:5])


def test_a_fit_can_start_from_another_models_weights(traces, pendulum_models):
    system = microbrl.System("pendulum")
    o, a, x = transitions(pl.read_parquet(f"{traces['pendulum']}.parquet"), system)
    start = microbrl.load_model(pendulum_models["pets"])
    # One epoch at a vanishing rate from the start: the start's predictions, within rounding;
    # the same epoch from scratch is another model altogether. (PETS's members are plain
    # MLPs: a net with batch norm would move its running statistics even at rate 0.)
    tiny = {"epochs": 1, "lr": 1e-12}
    once = {"fit_attempts": 1, "keep_unhealthy": True}
    # The start's own seed: the same validation split, so the same standardisers.
    warm = microbrl.fit_arrays("pets", "pendulum", o, a, x, set=tiny, seed=5, start=start, **once)
    cold = microbrl.fit_arrays("pets", "pendulum", o, a, x, set=tiny, seed=5, **once)
    want = start.predict_mean(o, a)
    assert np.abs(warm.predict_mean(o, a) - want).max() < 1e-6
    assert np.abs(cold.predict_mean(o, a) - want).max() > 1e-2
    # From a trace file too (the fit then reads it as a frame).
    again = microbrl.fit("pets", f"{traces['pendulum']}.parquet", set=tiny, seed=5, start=start, **once)
    assert np.array_equal(again.predict_mean(o, a), warm.predict_mean(o, a))
    with pytest.raises(ValueError, match="same configuration|warm start"):
        microbrl.fit_arrays("pets", "pendulum", o, a, x, set={"epochs": 1, "width": 7}, start=start, **once)


def arlin_by_lstsq(o, a, x, features):
    """Per dimension j: y_j on [1, features, y_<j] by numpy least squares; σ_j the RMS residual."""
    f = features(o, a)
    betas, sigmas = [], []
    for j in range(x.shape[1]):
        design = np.column_stack([np.ones(len(o)), f, x[:, :j]])
        beta, *_ = np.linalg.lstsq(design, x[:, j], rcond=None)
        betas.append(beta)
        sigmas.append(np.sqrt(np.mean((x[:, j] - design @ beta) ** 2)))
    return betas, np.array(sigmas)


def test_arlin_matches_numpy_least_squares_on_the_authors_data(work, reference_data):
    base = work / "reference_acrobot_linear"
    mbrl("import", reference_data / "acrobot" / "linear" / "X_train.csv", "--system", "acrobot", "--policy", "linear", "--out", base)
    model = microbrl.fit("arlin", f"{base}.parquet")
    system = model.system
    frame = pl.read_parquet(f"{base}.parquet")
    o, a, x = transitions(frame, system)
    torque = np.array(system.spec["action"]["values"])[a[:, 0].astype(int)]

    def features(o, a):
        # The paper's raw-angle features: θ, sin θ, cos θ per angle, the velocities, the torque.
        t = np.array(system.spec["action"]["values"])[a[:, 0].astype(int)]
        return np.column_stack([o[:, 0], np.sin(o[:, 0]), np.cos(o[:, 0]), o[:, 1], np.sin(o[:, 1]), np.cos(o[:, 1]), o[:, 2], o[:, 3], t])

    assert torque.shape == (len(o),)
    betas, sigmas = arlin_by_lstsq(o, a, x, features)
    f = features(o, a)
    # The mean: each dimension's regression on the means of the earlier ones (linear, so exact).
    mean = np.zeros_like(x)
    for j, beta in enumerate(betas):
        mean[:, j] = np.column_stack([np.ones(len(o)), f, mean[:, :j]]) @ beta
    got = model.predict_mean(o, a)
    assert np.allclose(got, mean, rtol=1e-7, atol=1e-9)
    # The density: Gaussians at the true earlier dimensions.
    want = np.zeros(len(o))
    for j, beta in enumerate(betas):
        mu = np.column_stack([np.ones(len(o)), f, x[:, :j]]) @ beta
        want += -0.5 * np.log(2 * np.pi * sigmas[j] ** 2) - 0.5 * ((x[:, j] - mu) / sigmas[j]) ** 2
    assert np.allclose(model.log_density(o, a, x), want, rtol=1e-6, atol=1e-6)


def test_rollout_steps_the_model_through_the_actions(traces, pendulum_models):
    model = microbrl.load_model(pendulum_models["darmdn:3"])
    o, a, x = transitions(pl.read_parquet(f"{traces['pendulum']}.parquet"), model.system)
    starts = o[:5]
    actions = np.random.default_rng(1).uniform(-2, 2, (5, 7, 1))
    paths = model.rollout(starts, actions, seed=9)
    assert paths.shape == (5, 8, 3)
    assert np.array_equal(paths[:, 0], starts)
    assert np.array_equal(paths, model.rollout(starts, actions, seed=9))
    # Step by step with one generator: the same draws (the first step is one sample).
    rng = microbrl.models.Rng(9)
    current = starts
    for h in range(7):
        current = model.sample(current, actions[:, h], rng=rng)
        assert np.array_equal(current, paths[:, h + 1]), h


def test_bad_inputs_raise_python_errors_with_the_clis_lines(work, traces, pendulum_models):
    line = mbrl("train", "--model", "darmdn:3", "--trace", f"{traces['pendulum']}.parquet", "--set", "widht=3", "--out", work / "never", ok=False).stderr.strip()
    with pytest.raises(ValueError) as e:
        microbrl.fit("darmdn:3", f"{traces['pendulum']}.parquet", set={"widht": 3})
    assert line == f"error: {e.value}"
    with pytest.raises(ValueError, match="unknown model"):
        microbrl.fit("nosuch", f"{traces['pendulum']}.parquet")
    with pytest.raises(FileNotFoundError):
        microbrl.load_model(work / "absent")
    with pytest.raises(FileNotFoundError):
        microbrl.fit("arlin", work / "absent.parquet")
    model = microbrl.load_model(pendulum_models["darmdn:3"])
    obs, act = np.zeros((4, 3)), np.zeros((4, 1))
    with pytest.raises(ValueError, match="columns"):
        model.predict_mean(np.zeros((4, 2)), act)
    with pytest.raises(ValueError, match="3 actions for 4 observations"):
        model.predict_mean(obs, np.zeros((3, 1)))
    with pytest.raises(ValueError, match="non-finite"):
        model.predict_mean(np.full((4, 3), np.nan), act)
    with pytest.raises(ValueError, match="outside"):
        model.predict_mean(obs, np.full((4, 1), 5.0))
    with pytest.raises(ValueError):
        model.predict_mean(np.array([["a", "b", "c"]]), act[:1])
    with pytest.raises(ValueError, match="rng or seed"):
        model.sample(obs, act, rng=microbrl.models.Rng(0), seed=1)
    model.close()
    assert model.closed
    with pytest.raises(ValueError, match="closed"):
        model.predict_mean(obs, act)
    # One epoch is a smoke fit, not a healthy one: checked once and kept.
    deterministic = microbrl.fit("darmdn_det:3", f"{traces['pendulum']}.parquet", set={"epochs": 1}, fit_attempts=1, keep_unhealthy=True)
    with pytest.raises(ValueError, match="no density"):
        deterministic.log_density(obs, act, obs)


def test_fits_are_health_checked_and_a_fit_that_cannot_train_raises(traces):
    trace = f"{traces['pendulum']}.parquet"
    system = microbrl.System("pendulum")
    o, a, x = transitions(pl.read_parquet(trace), system)
    # A healthy fit: checked once, on its own rows, R2 as numpy computes it from its means
    # (DMDN(1): one Gaussian over all dimensions, so its teacher-forced mean, which the check
    # scores, is the mean `predict_mean` gives).
    model = microbrl.fit("dmdn:1", trace, set={"epochs": 3}, seed=5)
    health = model.health
    assert health["kept_unhealthy"] is False and len(health["attempts"]) == 1
    check = health["attempts"][0]
    assert check["failed"] is None and check["rows"] == len(o)
    mean = model.predict_mean(o, a)
    r2 = np.mean([1 - np.mean((mean[:, j] - x[:, j]) ** 2) / np.var(x[:, j]) for j in range(x.shape[1])])
    assert check["r2"] == pytest.approx(r2, abs=1e-9)
    # ARLin's R2 on the same rows: numpy's autoregressive least squares.
    baseline = []
    for j in range(x.shape[1]):
        features = np.column_stack([np.ones(len(o)), o, a, x[:, :j]])
        beta, *_ = np.linalg.lstsq(features, x[:, j], rcond=None)
        baseline.append(1 - np.mean((x[:, j] - features @ beta) ** 2) / np.var(x[:, j]))
    assert check["baseline_r2"] == pytest.approx(np.mean(baseline), abs=1e-9)

    # A learning rate that cannot move a weight: never healthy, so an error naming the check…
    frozen = {"lr": 1e-30, "min_lr": 1e-31, "epochs": 2}
    assert issubclass(microbrl.UnhealthyFitError, RuntimeError)
    with pytest.raises(microbrl.UnhealthyFitError, match=r"darmdn:3 failed its health check after 2 attempt\(s\): R2 .* below ARLin's"):
        microbrl.fit("darmdn:3", trace, set=frozen, fit_attempts=2)
    # …or, kept on request, a model that says so.
    kept = microbrl.fit("darmdn:3", trace, set=frozen, fit_attempts=2, keep_unhealthy=True)
    assert kept.health["kept_unhealthy"] is True
    assert [c["failed"] is not None for c in kept.health["attempts"]] == [True, True]
    assert microbrl.fit("arlin", trace).health is None


def test_branched_rollouts_from_real_states_are_the_models_steps_with_their_spread(traces, pendulum_models):
    model = microbrl.load_model(pendulum_models["darmdn:3"])
    o, a, x = transitions(pl.read_parquet(f"{traces['pendulum']}.parquet"), model.system)
    starts = o[::17][:9]  # real states, as a replay buffer's sample

    def policy(obs):
        return np.clip(-1.5 * obs[:, 2:3], -2, 2)

    out = model.branched_rollout(starts, policy, 6, seed=11)
    assert out["observations"].shape == (9, 7, 3) and out["std"].shape == (9, 6, 3)
    assert np.array_equal(out["observations"][:, 0], starts) and out["mask"].all()
    # By hand, one batched transition a step from the same stream, the spread of each step.
    rng, here = microbrl.Rng(11), starts
    for t in range(6):
        acts = policy(here)
        nxt, rewards, term = model.transition(here, acts, rng)
        assert np.array_equal(out["actions"][:, t], acts)
        assert np.array_equal(out["observations"][:, t + 1], nxt)
        assert np.array_equal(out["rewards"][:, t], rewards) and not term.any()
        assert np.array_equal(out["std"][:, t], model.predictive_std(here, acts, nxt))
        here = nxt
    assert (out["std"] > 0).all()


def test_the_spread_is_the_closed_form_sigma_for_arlin_and_zero_for_a_deterministic_model(traces):
    frame = pl.read_parquet(f"{traces['pendulum']}.parquet")
    system = microbrl.System("pendulum")
    o, a, x = transitions(frame, system)
    arlin = microbrl.fit("arlin", f"{traces['pendulum']}.parquet")

    def features(o, a):
        return np.column_stack([o, a])

    _, sigmas = arlin_by_lstsq(o, a, x, features)
    spread = arlin.predictive_std(o, a, x)
    # ARLin_σ: a Gaussian per dimension with its residual σ, whatever the row.
    assert spread.shape == x.shape
    assert np.allclose(spread, np.broadcast_to(sigmas, x.shape), rtol=1e-6, atol=1e-9), (spread[0], sigmas)
    det = microbrl.fit("darmdn_det:3", f"{traces['pendulum']}.parquet", set={"epochs": 2}, fit_attempts=1, keep_unhealthy=True)
    assert np.array_equal(det.predictive_std(o, a, x), np.zeros_like(x))


def test_a_branched_rollout_stops_each_row_at_its_termination(traces):
    model = microbrl.fit("arlin", f"{traces['cartpole']}.parquet")
    frame = pl.read_parquet(f"{traces['cartpole']}.parquet")
    starts = transitions(frame, model.system)[0][:12]
    out = model.branched_rollout(starts, lambda obs: np.ones(len(obs), dtype=int), 60, seed=2)
    ended = out["terminated"].any(axis=1)
    assert ended.any(), "pushing one way for 60 steps tips the pole"
    for i in np.flatnonzero(ended):
        t = int(np.argmax(out["terminated"][i]))
        assert out["mask"][i, : t + 1].all() and not out["mask"][i, t + 1 :].any()
        assert (out["observations"][i, t + 2 :] == out["observations"][i, t + 1]).all()
        assert (out["rewards"][i, t + 1 :] == 0).all() and (out["std"][i, t + 1 :] == 0).all()
    with pytest.raises(ValueError, match="horizon"):
        model.branched_rollout(starts, lambda obs: np.zeros(len(obs), dtype=int), 0)
