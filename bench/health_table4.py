"""How many of the committed Table 4 fits the health check would retry (docs/health.md).

Every committed metric table scores each fold's model on its own training rows (split
`train`), which are exactly the rows the check scores; ARLin's fold on the same data set
(the folds of a data set are the same episodes in every table) is the bar. The R2 and LR
checks are applied here to those rows, independently of mbrl (the σ check needs the
predictive distributions, which the tables do not keep).

    python bench/health_table4.py [reports]
"""
import sys
from pathlib import Path

import polars as pl

R2_SHORTFALL, MIN_LR = 0.25, 1.2


def main(root: str = "reports") -> None:
    frames = []
    for path in sorted(Path(root).glob("**/metrics.parquet")):
        df = pl.read_parquet(path).filter(
            (pl.col("split") == "train") & (pl.col("dimension") == "all") & pl.col("metric").is_in(["r2", "lr"])
        )
        df = df.select("dataset", "model", "fold", "metric", "value")
        frames.append(df.with_columns(pl.lit(str(path.parent.relative_to(root))).alias("report")))
    rows = pl.concat(frames).pivot(on="metric", index=["report", "dataset", "model", "fold"], values="value")
    arlin = (
        rows.filter(pl.col("model") == "arlin")
        .group_by("dataset", "fold")
        .agg(pl.col("r2").first().alias("arlin_r2"), pl.col("lr").first().alias("arlin_lr"))
    )
    checked = rows.filter(pl.col("model") != "arlin").join(arlin, on=["dataset", "fold"], how="left")
    checked = checked.with_columns(
        (
            (pl.col("r2") < pl.col("arlin_r2") - R2_SHORTFALL)
            | (pl.col("lr") < pl.min_horizontal(pl.lit(MIN_LR), pl.col("arlin_lr")))
        ).alias("fails")
    )
    summary = (
        checked.group_by("report", "model")
        .agg(
            pl.col("fails").sum().alias("would_retry"),
            pl.len().alias("folds"),
            (pl.col("r2") - pl.col("arlin_r2")).min().round(3).alias("worst_r2_minus_arlin"),
            pl.col("lr").min().round(1).alias("lowest_lr"),
        )
        .sort("report", "model")
    )
    pl.Config.set_tbl_rows(100)
    pl.Config.set_tbl_width_chars(160)
    pl.Config.set_fmt_str_lengths(60)
    print(summary)
    print(checked.filter(pl.col("fails")).select("report", "model", "fold", "r2", "arlin_r2", "lr"))
    total, failing = checked.height, int(checked["fails"].sum())
    print(f"{failing} of {total} committed fits would be retried")


if __name__ == "__main__":
    main(*sys.argv[1:])
