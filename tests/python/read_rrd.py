"""Reads a Rerun recording with the rerun SDK's own reader (rerun.experimental.RrdReader, the
same version as the crate that wrote it) and prints, as JSON, what each entity holds:

    {"/observation/theta": {"timelines": ["step"], "static": false, "rows": 12,
                            "components": ["Scalars:scalars"],
                            "series": {"step": [[0, 0.1], [1, 0.2], ...]}}, ...}

`series` gives, per timeline other than `log_time` (which is wall-clock, so no two
recordings share it), each row's time and its first scalar, sorted by time, for entities
that hold `Scalars:scalars`. Chunks of one entity are merged, so the output does not depend on
how the writer batched its rows (one `log` per row or one `send_columns` per series).

Usage: read_rrd.py FILE.rrd
"""

import json
import sys

from rerun.experimental import RrdReader


def main() -> None:
    entities: dict[str, dict] = {}
    for chunk in RrdReader(sys.argv[1]).stream().to_chunks():
        path = chunk.entity_path
        if path.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        e = entities.setdefault(
            path,
            {"timelines": set(), "static": False, "rows": 0, "components": set(), "series": {}},
        )
        e["static"] = e["static"] or chunk.is_static
        e["rows"] += chunk.num_rows
        e["timelines"].update(chunk.timeline_names)
        names = batch.schema.names
        e["components"].update(n for n in names if ":" in n)
        if "Scalars:scalars" not in names:
            continue
        scalars = batch.column("Scalars:scalars").to_pylist()
        for timeline in chunk.timeline_names:
            if timeline == "log_time":
                continue
            times = batch.column(timeline).cast("int64").to_pylist()
            series = e["series"].setdefault(timeline, [])
            for t, v in zip(times, scalars):
                series.append([t, v[0] if v else None])
    for e in entities.values():
        e["timelines"] = sorted(e["timelines"])
        e["components"] = sorted(e["components"])
        for series in e["series"].values():
            series.sort(key=lambda tv: tv[0])
    print(json.dumps(entities))


if __name__ == "__main__":
    main()
