"""A copy of an MCAP log without its simulator channels: what a real rig would have recorded.

``strip_sim(src, dst)`` copies every schema, channel, message (same log and
publish times, same sequence numbers), attachment and metadata record of
``src`` into ``dst``, except the channels whose topic starts with ``/sim/``.
The truth-free tests analyse both logs and compare the traits.
"""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

SIM_PREFIX = "/sim/"


def strip_sim(src: str | Path, dst: str | Path) -> dict[str, int]:
    """Write ``dst``: ``src`` without its /sim/* channels. Returns the number of messages dropped per topic."""
    dropped: dict[str, int] = {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        writer = Writer(fout, compression=CompressionType.LZ4)
        writer.start(profile="", library="phenorig")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic.startswith(SIM_PREFIX):
                dropped[channel.topic] = dropped.get(channel.topic, 0) + 1
                continue
            if channel.id not in channel_ids:
                schema_id = 0
                if schema is not None:
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    schema_id = schema_ids[schema.id]
                channel_ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                                  schema_id, dict(channel.metadata))
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        for att in reader.iter_attachments():
            writer.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
        for meta in reader.iter_metadata():
            writer.add_metadata(meta.name, dict(meta.metadata))
        writer.finish()
    return dropped


def topics_of(path: str | Path) -> set[str]:
    """The topics of a log's channels."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {c.topic for c in summary.channels.values()} if summary else set()
