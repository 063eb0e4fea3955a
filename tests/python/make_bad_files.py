"""Writes deliberately wrong inputs for mbrl's error-handling tests.

usage: make_bad_files.py foreign-mcap OUT
       make_bad_files.py parquet IN OUT (drop|extra|rename|nan|empty-episode) COLUMN
"""
import sys

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from mcap.writer import Writer


def foreign_mcap(out):
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema(name="Other", encoding="jsonschema", data=b'{"type":"object"}')
        cid = w.register_channel(topic="/other", message_encoding="json", schema_id=sid)
        for i in range(3):
            w.add_message(channel_id=cid, log_time=i, publish_time=i, data=b'{"x": 1}')
        w.finish()


def bad_parquet(src, out, mode, column):
    table = pq.read_table(src)
    # mbrl keeps its run metadata in the file's key-value metadata; carry it over.
    meta = {k: v for k, v in pq.read_metadata(src).metadata.items() if k.startswith(b"mbrl.")}
    if mode == "drop":
        table = table.drop_columns([column])
    elif mode == "extra":
        table = table.append_column(column, pa.array([1.0] * table.num_rows))
    elif mode == "rename":
        table = table.rename_columns([c + "_x" if c == column else c for c in table.column_names])
    elif mode == "nan":
        col = table.column(column).to_pylist()
        col[3] = float("nan")
        table = table.set_column(table.column_names.index(column), column, pa.array(col, pa.float64()))
    elif mode == "empty-episode":
        # keep only the final row of episode 0: an episode with no steps
        keep = pc.or_(pc.not_equal(table.column("episode"), 0), pc.is_null(table.column("torque")))
        table = table.filter(keep)
        steps = table.column("step").to_pylist()
        eps = table.column("episode").to_pylist()
        restart = [s == 0 or e == 0 for s, e in zip(steps, eps)]
        steps = [0 if e == 0 else s for s, e in zip(steps, eps)]
        table = table.set_column(table.column_names.index("step"), "step", pa.array(steps, pa.uint32()))
        table = table.set_column(table.column_names.index("restart"), "restart", pa.array(restart))
    else:
        sys.exit(f"unknown mode {mode}")
    table = table.replace_schema_metadata(meta)
    pq.write_table(table, out)


if __name__ == "__main__":
    if sys.argv[1] == "foreign-mcap":
        foreign_mcap(sys.argv[2])
    else:
        bad_parquet(*sys.argv[2:6])
