"""Prints, from an A/B's `episodes.parquet` read by polars, the summary cells `mbrl bench
loop-ab` must print: per (candidate, epoch) the mean episode reward and the paired difference
to the baseline, each with its 90 % Student-t half-width, computed here independently.

Usage: loop_ab_cells.py episodes.parquet BASELINE. Only 2 or 3 episodes per cell: their t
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


cells = {}
baseline = df.filter(pl.col("candidate") == base)
for (candidate, epoch), g in df.group_by(["candidate", "epoch"], maintain_order=True):
    g = g.sort("episode")
    m, ci = mean_ci(g["mean_reward"].to_list())
    cell = {"mean": f"{m:.3f} ± {ci:.3f}"}
    if candidate != base:
        b = baseline.filter(pl.col("epoch") == epoch).sort("episode")
        assert b["episode"].to_list() == g["episode"].to_list()
        d = [x - y for x, y in zip(g["mean_reward"].to_list(), b["mean_reward"].to_list())]
        dm, dci = mean_ci(d)
        cell["paired"] = f"{dm:.3f} ± {dci:.3f}"
    cells[f"{candidate}|{epoch}"] = cell
print(json.dumps(cells))
