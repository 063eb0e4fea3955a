"""Prints, from an A/B's `episodes.parquet` read by polars, the summary cells `mbrl bench
loop-ab` must print: per (candidate, epoch) the mean episode reward and the paired difference
to the baseline, each with its 90 % Student-t half-width over the fits' means (over the
episodes when there is one fit), computed here independently.

Usage: loop_ab_cells.py episodes.parquet BASELINE. Only 2 or 3 values per CI: their t
quantiles have closed forms (1 degree of freedom: tan(0.45 pi); 2: 0.9 / sqrt(2 * 0.95 * 0.05)).
"""
import json
import math
import sys

import polars as pl

path, base = sys.argv[1:3]
T95 = {1: math.tan(0.45 * math.pi), 2: 0.9 / math.sqrt(2 * 0.95 * 0.05)}

df = pl.read_parquet(path).filter(pl.col("episode") >= 0)


def mean_ci(values):
    n = len(values)
    m = sum(values) / n
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    return m, T95[n - 1] * sd / math.sqrt(n)


def estimate(frame, column):
    """Over the fits' means when there are two or more fits, else over the rows."""
    fits = frame.group_by("fit").agg(pl.col(column).mean()).sort("fit")[column].to_list()
    values = fits if len(fits) >= 2 else frame[column].to_list()
    m, ci = mean_ci(values)
    return f"{m:.3f} ± {ci:.3f}" + ("" if len(fits) >= 2 else " *ep.*")


cells = {}
baseline = df.filter(pl.col("candidate") == base).select(["epoch", "fit", "episode", pl.col("mean_reward").alias("base")])
for (candidate, epoch), g in df.group_by(["candidate", "epoch"], maintain_order=True):
    cell = {"mean": estimate(g, "mean_reward")}
    if candidate != base:
        paired = g.join(baseline, on=["epoch", "fit", "episode"], how="inner").with_columns((pl.col("mean_reward") - pl.col("base")).alias("d"))
        assert paired.height == g.height
        cell["paired"] = estimate(paired, "d")
    cells[f"{candidate}|{epoch}"] = cell
print(json.dumps(cells))
