"""What `mbrl report static` aggregates, computed by polars from the metric tables: per
(model, dimension, metric) of one split (times and fit health from every split), the mean,
the sample standard deviation, the number of values and of positive values, the largest
horizon, and the first row's density and data set.

Usage: report_cells.py SPLIT metrics.parquet [...]; prints JSON {"MODEL|DIM|METRIC": {...}}.
"""
import json
import sys

import polars as pl

split, paths = sys.argv[1], sys.argv[2:]
once_per_fold = ["train_s", "test_s", "fit_retries", "fit_unhealthy"]
frame = (
    pl.concat([pl.read_parquet(p) for p in paths])
    .filter((pl.col("split") == split) | pl.col("metric").is_in(once_per_fold))
    .group_by(["model", "dimension", "metric"], maintain_order=True)
    .agg(
        pl.col("value").mean().alias("mean"),
        pl.col("value").std(ddof=1).alias("sd"),
        pl.col("value").count().alias("n"),
        (pl.col("value") > 0).sum().alias("positive"),
        pl.col("horizon").max().alias("horizon"),
        pl.col("density").first().alias("density"),
        pl.col("dataset").first().alias("dataset"),
    )
)
print(json.dumps({f"{r['model']}|{r['dimension']}|{r['metric']}": r for r in frame.to_dicts()}))
