"""Reads an exo recording with the standard MCAP readers (PyPI `mcap` and `mcap-ros2-support`)
and prints one JSON document about it on stdout.

    mcap_dump.py summary FILE   indexed reader with CRC validation: every message of every
                                channel decoded; counts per topic, statistics, metadata names
    mcap_dump.py values FILE    as summary, plus every decoded message as plain JSON values
    mcap_dump.py stream FILE    the streaming reader over a file that may be cut off: messages
                                read up to the break, per topic, and where it stopped

Exit status 0 when the file was read as the mode expects, 1 otherwise (the reason is in the
JSON's "error").
"""

import json
import sys

from mcap.reader import make_reader
from mcap.records import Message, Metadata, Channel
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory


def plain(value):
    """A decoded ROS 2 message as JSON values (nested messages as objects, arrays as lists)."""
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    slots = getattr(value, "__slots__", None)
    if slots:
        return {name: plain(getattr(value, name)) for name in slots}
    return value


def summary(path, with_values):
    out = {"topics": {}, "metadata": [], "values": [] if with_values else None}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        s = reader.get_summary()
        out["statistics_messages"] = s.statistics.message_count if s and s.statistics else None
        out["channels"] = sorted(c.topic for c in (s.channels.values() if s else []))
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out["topics"][channel.topic] = out["topics"].get(channel.topic, 0) + 1
            if with_values:
                out["values"].append({
                    "topic": channel.topic,
                    "sequence": message.sequence,
                    "log_time": message.log_time,
                    "publish_time": message.publish_time,
                    "fields": plain(decoded),
                })
        for m in reader.iter_metadata():
            out["metadata"].append({"name": m.name, "metadata": dict(m.metadata)})
    return out


def stream(path):
    out = {"topics": {}, "messages": 0, "metadata": [], "error": None}
    channels = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id, "?")
                    out["topics"][topic] = out["topics"].get(topic, 0) + 1
                    out["messages"] += 1
                elif isinstance(record, Metadata):
                    out["metadata"].append(record.name)
        except Exception as e:  # the break a killed writer left
            out["error"] = f"{type(e).__name__}: {e}"
    return out


def main():
    mode, path = sys.argv[1], sys.argv[2]
    try:
        if mode == "stream":
            result = stream(path)
        else:
            result = summary(path, with_values=(mode == "values"))
            result["error"] = None
    except Exception as e:
        print(json.dumps({"error": f"{type(e).__name__}: {e}"}))
        return 1
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
