"""External check of a loop run: epochs.parquet with polars, a seed's trace with Python mcap."""
import json
import sys

import polars as pl
from mcap.reader import make_reader


def main(epochs: str, trace: str, _schemas: str) -> None:
    df = pl.read_parquet(epochs)
    per_seed = df.group_by("seed").agg(pl.len().alias("n")).sort("seed")["n"].to_list()
    first = df.filter(pl.col("epoch") == 1)
    with open(trace, "rb") as f:
        eps = {json.loads(m.data)["episode"] for _, c, m in make_reader(f).iter_messages() if c.topic.endswith("/episode")}
    print(json.dumps({
        "rows": df.height,
        "columns": df.columns,
        "epochs_per_seed": per_seed,
        "epoch1_train_s_null": first["train_s"].null_count() == first.height,
        "epoch1_cpu_s_null": first["cpu_s"].null_count() == first.height,
        "trained_cpu_s": df.filter(pl.col("epoch") > 1)["cpu_s"].to_list(),
        "trace_episodes": len(eps),
    }))


if __name__ == "__main__":
    main(*sys.argv[1:4])
