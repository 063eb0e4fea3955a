"""Independent ARLin_σ reference: numpy least squares on the reference CSV.

Builds the paper's raw-angle features [θ1, sin θ1, cos θ1, θ2, sin θ2, cos θ2, θ̇1, θ̇2, a]
and, per target dimension j, regresses y^j on [1, features, y^1..y^{j−1}] with
numpy.linalg.lstsq. Prints {"coefficients": [[...] per j], "sigma": [...]} as JSON.
"""
import json
import sys

import numpy as np
import polars as pl


def main(csv: str) -> None:
    df = pl.read_csv(csv)
    obs = df.select(["theta_1", "theta_2", "theta_dot_1", "theta_dot_2"]).to_numpy()
    torque = df["torque"].to_numpy()
    restart = df["restart"].to_numpy()
    rows = [t for t in range(len(df) - 1) if not np.isnan(torque[t]) and restart[t + 1] != 1]
    s, y = obs[rows], obs[[t + 1 for t in rows]]
    a = torque[rows]
    feats = np.column_stack([s[:, 0], np.sin(s[:, 0]), np.cos(s[:, 0]), s[:, 1], np.sin(s[:, 1]),
                             np.cos(s[:, 1]), s[:, 2], s[:, 3], a])
    coefficients, sigma = [], []
    for j in range(4):
        x = np.column_stack([np.ones(len(rows)), feats, y[:, :j]])
        beta, *_ = np.linalg.lstsq(x, y[:, j], rcond=None)
        coefficients.append(beta.tolist())
        sigma.append(float(np.sqrt(np.mean((y[:, j] - x @ beta) ** 2))))
    print(json.dumps({"coefficients": coefficients, "sigma": sigma, "transitions": len(rows)}))


if __name__ == "__main__":
    main(sys.argv[1])
