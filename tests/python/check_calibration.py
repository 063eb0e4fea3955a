"""External check of calibration.parquet with polars: sorted CDF values per group, in [0, 1]."""
import json
import sys

import polars as pl


def main(path: str) -> None:
    df = pl.read_parquet(path)
    groups = df.group_by(["model", "fold", "split", "dimension"]).agg(
        pl.len().alias("n"),
        (pl.col("cdf").diff().drop_nulls() >= 0).all().alias("sorted"),
        pl.col("cdf").min().alias("lo"),
        pl.col("cdf").max().alias("hi"),
        (pl.col("cdf") - pl.col("uniform")).abs().max().alias("ks"),
    )
    print(json.dumps({
        "rows": df.height,
        "columns": df.columns,
        "groups": groups.height,
        "all_sorted": bool(groups["sorted"].all()),
        "in_unit_interval": bool((groups["lo"] >= 0).all() and (groups["hi"] <= 1).all()),
        "splits": sorted(df["split"].unique().to_list()),
    }))


if __name__ == "__main__":
    main(sys.argv[1])
