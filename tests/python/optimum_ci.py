"""Mean reward ± 90 % CI over the episodes of a trace, computed with polars: the figures
`mbrl optimum` must print for the episodes it wrote. Prints one JSON line."""
import json
import math
import sys

import polars as pl

frame = pl.read_parquet(sys.argv[1])
per_episode = (
    frame.drop_nulls("reward")
    .group_by("episode")
    .agg(pl.col("reward").mean().alias("mr"))
    .sort("episode")["mr"]
)
n = per_episode.len()
std = per_episode.std(ddof=1)
print(json.dumps({
    "episodes": n,
    "mean_reward": per_episode.mean(),
    "ci90": 1.645 * std / math.sqrt(n),
}))
