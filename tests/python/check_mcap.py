"""External check of an mbrl MCAP trace with the official Python `mcap` reader.

Reads every message, validates it against the JSON Schema embedded in the file and checks that
the embedded schema is the one in schemas/. Prints a JSON summary; exits 1 on any problem.
"""
import json
import struct
import sys
import zlib
from pathlib import Path

import jsonschema
from mcap.reader import make_reader


def check_summary_crc(data: bytes) -> None:
    """The footer's summary CRC covers the summary section through summary_offset_start."""
    footer = len(data) - 8 - 29
    assert data[footer] == 0x02, "no footer record before the end magic"
    summary_start, _offset_start, crc = struct.unpack_from("<QQI", data, footer + 9)
    assert summary_start > 0, "no summary section"
    actual = zlib.crc32(data[summary_start:footer + 25])
    assert crc == actual, f"summary CRC {crc:#x} != {actual:#x}"


def main(trace: str, schemas_dir: str) -> None:
    with open(trace, "rb") as f:
        check_summary_crc(f.read())
    on_disk = {}
    for p in Path(schemas_dir).glob("*.json"):
        schema = json.loads(p.read_text())
        on_disk[schema["title"]] = schema
    counts: dict[str, int] = {}
    validators = {}
    episodes = set()
    steps = 0
    with open(trace, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        assert summary.statistics is not None, "no statistics"
        assert len(summary.chunk_indexes) >= 1, "not chunked"
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in validators:
                embedded = json.loads(schema.data)
                assert schema.encoding == "jsonschema", schema.encoding
                assert embedded == on_disk[schema.name], f"embedded schema {schema.name} differs from schemas/"
                jsonschema.Draft202012Validator.check_schema(embedded)
                validators[schema.id] = jsonschema.Draft202012Validator(embedded)
            body = json.loads(message.data)
            validators[schema.id].validate(body)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic.endswith("/future"):
                futures = counts.setdefault("futures_by_split", {})
                futures[body["split"]] = futures.get(body["split"], 0) + 1
                assert len(body["actions"]) == body["horizon"], "horizon and actions disagree"
            if channel.topic.endswith("/step"):
                steps += 1
                episodes.add(body["episode"])
                assert message.log_time == body["time_ns"], "log time differs from time_ns"
    print(json.dumps({
        "messages": sum(v for v in counts.values() if isinstance(v, int)),
        "topics": counts,
        "episodes": len(episodes),
        "step_messages": steps,
        "metadata": metadata,
        "statistics_message_count": summary.statistics.message_count,
    }))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
