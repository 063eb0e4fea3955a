"""Reads an eval's metric table (polars) and futures log (the Python `mcap` reader) for a
discrete observable and an angle one; prints a JSON summary for the test to assert on.

Usage: check_discrete.py metrics.parquet futures.mcap DISCRETE ANGLE

Per model on the `valid` split: the discrete dimension's mean LR, OR and R2 over folds, how
many of its one-step and L-step KS values are non-null and the notes on them, and whether the
angle's and the `all` rows' KS are defined. From the futures: the distinct values that the
discrete dimension takes, and the range of the angle.
"""
import json
import sys

import polars as pl
from mcap.reader import make_reader

metrics, futures, discrete, angle = sys.argv[1:5]
df = pl.read_parquet(metrics).filter(pl.col("split") == "valid")
out = {"models": {}}
for model in df["model"].unique().sort():
    m = df.filter(pl.col("model") == model)

    def rows(dim, metric):
        return m.filter((pl.col("dimension") == dim) & (pl.col("metric") == metric))

    ks = pl.concat([rows(discrete, "ks"), rows(discrete, "ks_L")])
    out["models"][model] = {
        "lr": rows(discrete, "lr")["value"].mean(),
        "or": rows(discrete, "or")["value"].mean(),
        "r2": rows(discrete, "r2")["value"].mean(),
        "ks_rows": ks.height,
        "ks_non_null": ks["value"].drop_nulls().len(),
        "ks_notes": sorted(set(ks["note"].drop_nulls().to_list())),
        "angle_ks_non_null": rows(angle, "ks")["value"].drop_nulls().len(),
        "all_ks_non_null": rows("all", "ks")["value"].drop_nulls().len(),
    }
values, lo, hi = set(), float("inf"), float("-inf")
with open(futures, "rb") as f:
    for _, channel, message in make_reader(f).iter_messages():
        if not channel.topic.endswith("/future"):
            continue
        body = json.loads(message.data)
        # h = 0 is the recorded start; the rest are the model's draws.
        values.update(body["observations"][discrete][1:])
        a = body["observations"][angle][1:]
        lo, hi = min(lo, *a), max(hi, *a)
out["future_values"] = sorted(values)
out["angle_range"] = [lo, hi]
print(json.dumps(out))
