"""The sparse GP's predictor against numpy: the model file's inducing inputs and
hyperparameters, the authors' sincos training data, and the SGPR predictive mean and variance
computed here from well-conditioned factors (GPflow's form: A = L_uu⁻¹ K_uf / σ,
B = I + A Aᵀ). With the authors' noise floor (σ² = 4e-6) the posterior precision
K_uu + K_uf K_fu / σ² is ill-conditioned past f64; factoring it directly, as mbrl once did,
put predictive means off by up to 8 standardised units (median 0.003–0.02)."""
import numpy as np
import polars as pl
from safetensors.numpy import load_file

import microbrl
from conftest import mbrl

OBS = ["cos_theta_1", "sin_theta_1", "cos_theta_2", "sin_theta_2", "theta_dot_1", "theta_dot_2"]


def reference_rows(csv):
    """(observations, actions, next observations) of the reference CSV, never across episodes."""
    df = pl.read_csv(csv)
    obs, act = df.select(OBS).to_numpy(), df["torque"].to_numpy()
    restart = df["restart"].fill_null(0).to_numpy()
    bounds = [i for i in range(len(df)) if restart[i] == 1] + [len(df)]
    o, a, x = [], [], []
    for s, e in zip(bounds, bounds[1:]):
        o.append(obs[s : e - 1])
        a.append(act[s : e - 1, None])
        x.append(obs[s + 1 : e])
    return np.vstack(o), np.vstack(a), np.vstack(x)


def rbf(a, b, lengthscales, scale):
    a, b = a / lengthscales, b / lengthscales
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2 * a @ b.T
    return scale * np.exp(-0.5 * np.maximum(d, 0))


def sgpr(tensors, j, inputs, targets, queries):
    """Dimension j's predictive mean and variance (standardised, noise included) at queries."""
    lengthscales = tensors[f"gp{j}_lengthscales"]
    scale, noise, sparse, *mean = tensors[f"gp{j}_hyper"]
    assert sparse == 1.0
    c0 = mean[0] if mean else 0.0
    z = tensors[f"gp{j}_support"].reshape(-1, len(lengthscales))
    l_uu = np.linalg.cholesky(rbf(z, z, lengthscales, scale) + np.eye(len(z)) * scale * 1e-6)
    a = np.linalg.solve(l_uu, rbf(z, inputs, lengthscales, scale)) / np.sqrt(noise)
    l_b = np.linalg.cholesky(np.eye(len(z)) + a @ a.T)
    c = np.linalg.solve(l_b, a @ (targets - c0)) / np.sqrt(noise)
    v = np.linalg.solve(l_uu, rbf(z, queries, lengthscales, scale))
    u = np.linalg.solve(l_b, v)
    return c0 + u.T @ c, scale - (v * v).sum(0) + (u * u).sum(0) + noise


def test_the_sparse_gp_predicts_as_numpy_does_under_the_authors_noise_floor(work, reference_data):
    csv = reference_data / "acrobot_sincos" / "random" / "X_train.csv"
    trace = work / "gp_sincos"
    mbrl("import", "--system", "acrobot_sincos", "--policy", "random", csv, "--out", trace)
    model = work / "gp_noise_floor"
    # The authors' settings (1,000 inducing inputs, their noise floors and starts); one
    # iteration is enough to be ill-conditioned.
    mbrl("train", "--model", "gp@reference", "--trace", f"{trace}.parquet", "--set", "epochs=1", "--out", model)
    tensors = load_file(f"{model}.safetensors")
    o, a, x = reference_rows(csv)
    features = (np.hstack([o, a]) - tensors["feature_mean"]) / tensors["feature_std"]
    targets = (x - tensors["target_mean"]) / tensors["target_std"]
    # Queries: every 7th transition, teacher-forced (dimension j sees the true earlier ones).
    q = slice(0, None, 7)
    means = []
    for j in range(len(OBS)):
        inputs = np.hstack([features, targets[:, :j]])
        mean, var = sgpr(tensors, j, inputs, targets[:, j], inputs[q])
        # The file's own predictor, mean = c + k(x, S) w, variance = s² − k M kᵀ + σ².
        lengthscales = tensors[f"gp{j}_lengthscales"]
        scale, noise, _, *c0 = tensors[f"gp{j}_hyper"]
        z = tensors[f"gp{j}_support"].reshape(-1, len(lengthscales))
        k = rbf(inputs[q], z, lengthscales, scale)
        w, m = tensors[f"gp{j}_weights"], tensors[f"gp{j}_cov"].reshape(len(z), len(z))
        file_mean = (c0[0] if c0 else 0.0) + k @ w
        file_var = np.maximum(scale - ((k @ m) * k).sum(1), 0) + noise
        assert np.abs(file_mean - mean).max() < 1e-5, (j, np.abs(file_mean - mean).max())
        assert np.abs(np.sqrt(file_var) - np.sqrt(var)).max() < 1e-5, j
        means.append(mean)
    # The package's predict_mean chains the dimensions on its own means, so compare the
    # first dimension (which sees no earlier target), in the file's units.
    loaded = microbrl.load_model(model)
    predicted = loaded.predict_mean(o[q], a[q])
    expected = means[0] * tensors["target_std"][0] + tensors["target_mean"][0]
    assert np.abs(predicted[:, 0] - expected).max() < 1e-5
