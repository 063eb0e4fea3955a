"""Checks that a cos/sin linear data set is its raw-angle twin's episodes observed as
cos/sin, from the Parquet files alone: argv = raw.parquet sincos.parquet."""
import json
import sys

import numpy as np
import polars as pl

raw = pl.read_parquet(sys.argv[1])
sincos = pl.read_parquet(sys.argv[2])
assert raw.height == sincos.height, (raw.height, sincos.height)
t1 = raw["theta_1"].to_numpy()
t2 = raw["theta_2"].to_numpy()
expected = {
    "cos_theta_1": np.cos(t1),
    "sin_theta_1": np.sin(t1),
    "cos_theta_2": np.cos(t2),
    "sin_theta_2": np.sin(t2),
}
observation_error = max(
    float(np.max(np.abs(sincos[name].to_numpy() - values))) for name, values in expected.items()
)
identical = [
    "episode", "step", "theta_dot_1", "theta_dot_2", "state_theta_1", "state_theta_2",
    "state_theta_dot_1", "state_theta_dot_2", "torque", "reset_seed", "policy",
]
same = {name: raw[name].equals(sincos[name]) for name in identical}
# Row t's reward is the paper's, 2 − cos θ1 − cos(θ1 + θ2), at the episode's next row.
next_angles = raw.select(
    pl.col("theta_1").shift(-1).over("episode").alias("n1"),
    pl.col("theta_2").shift(-1).over("episode").alias("n2"),
)
n1 = next_angles["n1"].fill_null(np.nan).to_numpy()
n2 = next_angles["n2"].fill_null(np.nan).to_numpy()
logged = sincos["reward"].fill_null(np.nan).to_numpy()
assert np.array_equal(np.isnan(logged), np.isnan(n1)), "rewards missing on the wrong rows"
reward_error = float(np.nanmax(np.abs((2.0 - np.cos(n1) - np.cos(n1 + n2)) - logged)))
print(json.dumps({
    "rows": raw.height,
    "observation_error": observation_error,
    "reward_error": reward_error,
    "identical": same,
    "theta_1_std": float(np.std(t1)),
}))
