"""Prints the mean of one metric over folds and dimensions of an eval table, read by polars.

Usage: mean_metric.py metrics.parquet MODEL SPLIT METRIC (one-step rows: horizon 1 or null).
"""
import sys

import polars as pl

path, model, split, metric = sys.argv[1:5]
df = pl.read_parquet(path).filter(
    (pl.col("model") == model) & (pl.col("split") == split) & (pl.col("metric") == metric))
if df.is_empty():
    sys.exit(f"{path}: no {metric} rows of {model} on {split}")
print(df["value"].mean())
