"""External check of the fits' health records, with polars and numpy.

`table METRICS`: the `fit_retries` / `fit_unhealthy` rows of a metric table.
`epochs EPOCHS`: the same columns of a loop run's epochs.parquet.
`baseline TRACE`: ARLin's R2 on a trace's own transitions, by numpy least squares of each
next-observation dimension on [1, observation, action, earlier next dimensions] (the
autoregressive least squares, computed here without mbrl), averaged over dimensions.
"""
import json
import sys

import numpy as np
import polars as pl


def table(path: str) -> dict:
    df = pl.read_parquet(path).filter(pl.col("metric").is_in(["fit_retries", "fit_unhealthy"]))
    rows = df.sort("model", "fold", "metric").select("model", "fold", "split", "dimension", "metric", "value", "note")
    return {"rows": rows.to_dicts()}


def epochs(path: str) -> dict:
    df = pl.read_parquet(path).sort("seed", "epoch")
    return {
        "columns": df.columns,
        "fit_retries": df["fit_retries"].to_list(),
        "fit_unhealthy": df["fit_unhealthy"].to_list(),
    }


def baseline(trace: str, observations: str, actions: str) -> dict:
    """Observation and action columns are named (comma-separated): a system without angle
    observables, whose ARLin features are its observations and actions as logged."""
    df = pl.read_parquet(trace).sort("episode", "step")
    obs_cols, act_cols = observations.split(","), actions.split(",")
    o, a, y = [], [], []
    for _, ep in df.group_by("episode", maintain_order=True):
        obs = ep.select(obs_cols).to_numpy()
        acts = ep.select(act_cols).to_numpy()
        # A row's action leads to the next row's observation; the last row has none.
        keep = ~np.isnan(acts[:-1]).any(axis=1)
        o.append(obs[:-1][keep])
        a.append(acts[:-1][keep])
        y.append(obs[1:][keep])
    o, a, y = np.vstack(o), np.vstack(a), np.vstack(y)
    r2 = []
    for j in range(y.shape[1]):
        x = np.column_stack([np.ones(len(o)), o, a, y[:, :j]])
        beta, *_ = np.linalg.lstsq(x, y[:, j], rcond=None)
        residual = y[:, j] - x @ beta
        r2.append(1.0 - np.mean(residual**2) / np.var(y[:, j]))
    return {"r2": float(np.mean(r2)), "rows": int(len(o))}


if __name__ == "__main__":
    kind, args = sys.argv[1], sys.argv[2:]
    print(json.dumps({"table": table, "epochs": epochs, "baseline": baseline}[kind](*args)))
