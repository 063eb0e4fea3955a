"""External check of an mbrl metric table with Python polars (and pyarrow for the schema).

Prints a JSON summary: the schema, row count, the distinct folds/splits/models/metrics, and
the mean over folds of a few cells so the Rust test can compare them with its own numbers.
"""
import json
import sys

import polars as pl
import pyarrow.parquet as pq


def main(path: str) -> None:
    df = pl.read_parquet(path)
    schema = {name: str(dtype) for name, dtype in df.schema.items()}
    arrow_schema = {f.name: str(f.type) for f in pq.read_schema(path)}
    cells = (
        df.filter((pl.col("split") == "valid") & (pl.col("dimension") == "all"))
        .group_by(["model", "metric"])
        .agg(pl.col("value").mean().alias("mean"), pl.col("value").null_count().alias("nulls"), pl.len().alias("n"))
        .sort(["model", "metric"])
    )
    print(json.dumps({
        "schema": schema,
        "arrow_schema": arrow_schema,
        "rows": df.height,
        "folds": sorted(df["fold"].unique().to_list()),
        "splits": sorted(df["split"].unique().to_list()),
        "models": sorted(df["model"].unique().to_list()),
        "metrics": sorted(df["metric"].unique().to_list()),
        "dimensions": sorted(df["dimension"].unique().to_list()),
        "density": {r["model"]: r["density"] for r in df.filter(pl.col("metric") == "r2").select("model", "density").unique().to_dicts()},
        "cells": {f"{r['model']}/{r['metric']}": {"mean": r["mean"], "nulls": r["nulls"], "n": r["n"]} for r in cells.to_dicts()},
    }))


if __name__ == "__main__":
    main(sys.argv[1])
