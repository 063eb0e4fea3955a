"""External check that a trace's Parquet (read by polars and by pyarrow) equals its MCAP.

Rebuilds the per-row table from the MCAP messages with the Python `mcap` reader and compares
it value for value (floats exactly) with what polars and pyarrow read. Exits 1 on mismatch.
"""
import json
import sys

import polars as pl
import pyarrow.parquet as pq
from mcap.reader import make_reader


def system_spec(path):
    """The system specification the trace carries in its `mbrl.run` metadata."""
    with open(path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "mbrl.run":
                return json.loads(record.metadata["spec"])
    sys.exit(f"{path}: no mbrl.run metadata with a spec")


def action_columns(spec, m):
    """The Parquet action columns of one step message, after the spec's action space."""
    space = spec["action"]
    if space["type"] == "discrete":
        name = space["name"]
        applied = None if m["applied"] is None else m["applied"][name]
        return {name: m["action"], f"applied_{name}": applied}
    return {n: (None if m["action"] is None else m["action"][n]) for n in space["names"]}


def rows_from_mcap(path):
    spec = system_spec(path)
    rows = []
    reset_seeds = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/episode"):
                summary = json.loads(message.data)
                reset_seeds[summary["episode"]] = summary["reset_seed"]
            if not channel.topic.endswith("/step"):
                continue
            m = json.loads(message.data)
            row = {
                "episode": m["episode"], "epoch_id": m["epoch"], "step": m["step"],
                "time_ns": m["time_ns"], "restart": m["restart"], "reward": m["reward"],
                "terminated": m["terminated"], "truncated": m["truncated"],
                "policy": m["policy"], "source": m["source"],
            }
            row.update(action_columns(spec, m))
            row.update({k: float(v) for k, v in m["observation"].items()})
            row.update({f"state_{k}": float(v) for k, v in m["state"].items()})
            rows.append(row)
    for row in rows:  # the episode summary, written after the steps, holds the reset seed
        row["reset_seed"] = reset_seeds[row["episode"]]
    return rows


def main(mcap_path, parquet_path):
    expected = rows_from_mcap(mcap_path)
    by_polars = pl.read_parquet(parquet_path).to_dicts()
    table = pq.read_table(parquet_path)
    by_arrow = table.to_pylist()
    kv = {k.decode(): v.decode() for k, v in pq.read_metadata(parquet_path).metadata.items() if k.startswith(b"mbrl.")}
    by_polars_meta = {k: v for k, v in pl.read_parquet_metadata(parquet_path).items() if k.startswith("mbrl.")}
    if by_polars_meta != kv:
        sys.exit(f"polars sees metadata {by_polars_meta}, pyarrow {kv}")
    for name, got in (("polars", by_polars), ("pyarrow", by_arrow)):
        if len(got) != len(expected):
            sys.exit(f"{name}: {len(got)} rows, MCAP has {len(expected)}")
        for i, (g, e) in enumerate(zip(got, expected)):
            if set(g) != set(e):
                sys.exit(f"{name}: columns {sorted(g)} differ from MCAP fields {sorted(e)}")
            for k in e:
                gv, ev = g[k], e[k]
                if gv != ev and not (isinstance(gv, float) and isinstance(ev, (int, float)) and float(ev) == gv):
                    sys.exit(f"{name}: row {i} column {k}: {gv!r} != {ev!r}")
    print(json.dumps({"rows": len(expected), "columns": table.column_names, "metadata": kv}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
