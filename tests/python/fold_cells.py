"""Per (dimension, metric) of one model on one split of an eval table, read by polars: the
mean over folds and the half-width of its 90 % Student-t confidence interval.

Usage: fold_cells.py metrics.parquet MODEL SPLIT; prints JSON {"DIM/METRIC": {mean, ci90, folds}}.
"""
import json
import math
import sys

import polars as pl

# Two-sided 90 % quantiles t(0.95, df) of Student's t for df = 1..9; the normal's 1.645 beyond.
T95 = [6.314, 2.920, 2.353, 2.132, 2.015, 1.943, 1.895, 1.860, 1.833]

path, model, split = sys.argv[1:4]
df = (
    pl.read_parquet(path)
    .filter((pl.col("model") == model) & (pl.col("split") == split) & pl.col("value").is_not_null())
    .group_by(["dimension", "metric"])
    .agg(pl.col("value").mean().alias("mean"), pl.col("value").std(ddof=1).alias("sd"), pl.len().alias("n"))
)
if df.is_empty():
    sys.exit(f"{path}: no rows of {model} on {split}")
out = {}
for r in df.to_dicts():
    n = r["n"]
    t = T95[n - 2] if 2 <= n <= 10 else 1.645
    ci = t * (r["sd"] or 0.0) / math.sqrt(n) if n > 1 else float("nan")
    out[f"{r['dimension']}/{r['metric']}"] = {"mean": r["mean"], "ci90": ci, "folds": n}
print(json.dumps(out))
