"""`phenorig info LOG` and `phenorig recover IN OUT`: summarise a log, rescue a truncated one.

Both read the file record by record from the start (never through the summary at the end, which a
crash never wrote), check each record's length against the bytes that are there and each chunk's
CRC, and stop at the first damaged record: everything before it is trusted, the rest is the
damaged tail. The recorder closes a chunk at least every half second (device/recorder.py), so a
killed recording loses at most that.
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from protocol import topics
from protocol.errors import UserError

MAGIC = b"\x89MCAP0\r\n"
_READERS = {
    Opcode.HEADER: Header.read, Opcode.FOOTER: Footer.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read, Opcode.MESSAGE_INDEX: MessageIndex.read, Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT: Attachment.read, Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read, Opcode.METADATA: Metadata.read, Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read, Opcode.DATA_END: DataEnd.read,
}
MAX_FAULTS_SHOWN = 5


class LogToolError(UserError):
    """A file the log tools cannot work on; the one-line message names it."""


class NotMcapError(LogToolError):
    """The file is missing, empty or not an MCAP file."""


@dataclass
class ScanState:
    """How far a record-by-record read got."""
    size: int = 0
    good_bytes: int = 0  # bytes up to the end of the last intact record
    complete: bool = False  # footer and closing magic found
    damage: str = ""  # why reading stopped early ("" when complete)


def _open(path: Path):
    if not path.is_file():
        raise NotMcapError(f"{path}: no such log file")
    f = open(path, "rb")  # noqa: SIM115 - returned to the caller, who closes it
    if f.read(len(MAGIC)) != MAGIC:
        f.close()
        raise NotMcapError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    return f


def read_records(path: str | Path, state: ScanState) -> Iterator[object]:
    """Every intact record in file order, chunks opened into their schemas, channels and messages.

    Stops quietly at the first record that is cut short, fails to parse or whose chunk fails its
    CRC; `state` then says where and why.
    """
    path = Path(path)
    f = _open(path)
    with f:
        state.size = path.stat().st_size
        pos = state.good_bytes = len(MAGIC)
        while True:
            head = f.read(9)
            if len(head) < 9:
                state.damage = "the file ends inside a record header" if head else "the file ends without a footer"
                return
            opcode, length = struct.unpack("<BQ", head)
            if length > state.size - pos - 9:
                state.damage = f"a record at byte {pos} is cut short ({length} bytes announced)"
                return
            body = f.read(length)
            try:
                record = _parse(opcode, body, length)
                parts = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
            except Exception as e:  # noqa: BLE001 - mcap raises many types for one cause: damaged bytes
                state.damage = f"a damaged record at byte {pos} ({type(e).__name__}: {e})"
                return
            pos += 9 + length
            state.good_bytes = pos
            for part in parts:
                if part is not None:
                    yield part
            if isinstance(record, Footer):
                if f.read(len(MAGIC)) == MAGIC:
                    state.good_bytes = pos + len(MAGIC)
                    state.complete = True
                else:
                    state.damage = "the closing magic after the footer is missing"
                return


def _parse(opcode: int, body: bytes, length: int):
    reader = _READERS.get(opcode)
    if opcode == Opcode.MESSAGE:
        return Message.read(ReadDataStream(io.BytesIO(body)), length)
    if reader is None:
        if opcode == 0 or opcode > 0x7F:
            raise ValueError(f"invalid opcode {opcode:#x}")
        return None  # a record type from a newer format: skip it, as the spec says
    return reader(ReadDataStream(io.BytesIO(body)))


@dataclass
class TopicSummary:
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


@dataclass
class LogSummary:
    path: Path
    state: ScanState
    topics: dict[str, TopicSummary] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    pair_records: int = 0
    pairs_dropped: int = 0  # /rig/pair records with dropped=true
    complete_pairs: int = 0  # pair records (not dropped) whose two images are in the file
    recorder_drops: int = 0  # messages the recorder dropped on a full queue
    faults: list[str] = field(default_factory=list)
    fault_count: int = 0
    metadata: dict[str, list[str]] = field(default_factory=dict)  # name -> keys
    attachments: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9

    @property
    def messages(self) -> int:
        return sum(t.count for t in self.topics.values())


def summarise(path: str | Path) -> LogSummary:
    """Counts, times, pairs, drops and faults of a log, complete or truncated."""
    path = Path(path)
    summary = LogSummary(path, ScanState())
    channels: dict[int, str] = {}
    images: dict[str, set[int]] = {"left": set(), "right": set()}
    image_topics = {topics.image_topic(c): c for c in images}
    pairs: list[int] = []
    for rec in read_records(path, summary.state):
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Metadata):
            summary.metadata.setdefault(rec.name, [])
            summary.metadata[rec.name] = sorted(set(summary.metadata[rec.name]) | set(rec.metadata))
        elif isinstance(rec, Attachment):
            if rec.name not in summary.attachments:
                summary.attachments.append(rec.name)
        elif isinstance(rec, Message):
            topic = channels.get(rec.channel_id, f"<channel {rec.channel_id}>")
            t = summary.topics.setdefault(topic, TopicSummary())
            t.count += 1
            t.first_ns = rec.log_time if t.first_ns is None else min(t.first_ns, rec.log_time)
            t.last_ns = rec.log_time if t.last_ns is None else max(t.last_ns, rec.log_time)
            summary.start_ns = rec.log_time if summary.start_ns is None else min(summary.start_ns, rec.log_time)
            summary.end_ns = rec.log_time if summary.end_ns is None else max(summary.end_ns, rec.log_time)
            if topic in image_topics:
                images[image_topics[topic]].add(rec.sequence)
            elif topic == topics.PAIR:
                record = _json(rec.data)
                summary.pair_records += 1
                if record.get("dropped"):
                    summary.pairs_dropped += 1
                else:
                    pairs.append(rec.sequence)
            elif topic == topics.FAULT:
                record = _json(rec.data)
                summary.fault_count += 1
                if record.get("device") == "recorder" and "queue full" in str(record.get("reason", "")):
                    summary.recorder_drops += 1
                if len(summary.faults) < MAX_FAULTS_SHOWN:
                    summary.faults.append(f"{record.get('device', '?')}: {record.get('reason', '?')}")
    summary.complete_pairs = sum(1 for s in pairs if s in images["left"] and s in images["right"])
    return summary


def _json(data: bytes) -> dict:
    try:
        value = json.loads(data)
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def format_summary(s: LogSummary) -> str:
    lines = [f"{s.path}: {s.state.size / 1e6:.1f} MB, "
             + ("complete" if s.state.complete else
                f"TRUNCATED ({s.state.damage}; {s.state.good_bytes} of {s.state.size} bytes readable)")]
    lines.append(f"duration {s.duration_s:.2f} s, {s.messages} messages")
    lines.append(f"pairs: {s.complete_pairs} complete, {s.pairs_dropped} dropped by the rig, "
                 f"{s.recorder_drops} messages dropped by the recorder")
    lines.append("topics:")
    for name in sorted(s.topics):
        t = s.topics[name]
        span = (t.last_ns - t.first_ns) / 1e9
        rate = f"{(t.count - 1) / span:8.2f} Hz" if t.count > 1 and span > 0 else "       - Hz"
        lines.append(f"  {name:<28} {t.count:>8} {rate}")
    lines.append(f"faults: {s.fault_count}" + (" (first ones below)" if s.faults else ""))
    lines.extend(f"  {f}" for f in s.faults)
    for name, keys in s.metadata.items():
        lines.append(f"metadata {name}: {', '.join(keys)}")
    if s.attachments:
        lines.append(f"attachments: {', '.join(s.attachments)}")
    return "\n".join(lines)


def info_main(args) -> int:
    """`phenorig info LOG`: prints the summary; exit code 0 for a complete log, 1 for a truncated one."""
    s = summarise(args.log)
    print(format_summary(s))
    return 0 if s.state.complete else 1


@dataclass
class RecoverResult:
    input: Path
    output: Path
    state: ScanState
    messages: int = 0
    pairs: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    metadata: int = 0
    attachments: int = 0

    @property
    def bytes_dropped(self) -> int:
        return self.state.size - self.state.good_bytes

    def describe(self) -> str:
        span = 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9
        how = "was complete" if self.state.complete else f"was truncated: {self.state.damage}"
        return (f"{self.input} {how}; wrote {self.output}: kept {self.messages} messages, {self.pairs} pairs, "
                f"{span:.2f} s, {self.metadata} metadata and {self.attachments} attachments; "
                f"{self.bytes_dropped} bytes of damaged tail dropped")


def recover(input: str | Path, output: str | Path) -> RecoverResult:
    """Copy every intact message, schema, channel, metadata and attachment of `input` into a new,
    complete MCAP `output` (LZ4 chunks), dropping the damaged tail."""
    input, output = Path(input), Path(output)
    if output.exists() and input.exists() and output.resolve() == input.resolve():
        raise LogToolError(f"{output}: the output must be a new file, not the log being recovered")
    result = RecoverResult(input, output, ScanState())
    records = read_records(input, result.state)
    first = next(records, None)  # raises NotMcapError before the output is created
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    seen_meta: set = set()
    seen_attach: set = set()
    image_seqs: dict[str, set[int]] = {"left": set(), "right": set()}
    image_topics = {topics.image_topic(c): c for c in image_seqs}
    topic_of: dict[int, str] = {}
    pair_seqs: list[int] = []
    tmp = output.with_name(output.name + ".part")
    with open(tmp, "wb") as f:
        writer = Writer(f, chunk_size=8 * 1024 * 1024, compression=CompressionType.LZ4)
        writer.start(profile="", library="phenorig recover")
        for rec in _chain(first, records):
            if isinstance(rec, Schema):
                if rec.id not in schemas:
                    schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channels:
                    channels[rec.id] = writer.register_channel(rec.topic, rec.message_encoding,
                                                               schemas.get(rec.schema_id, 0), dict(rec.metadata))
                    topic_of[rec.id] = rec.topic
            elif isinstance(rec, Message):
                if rec.channel_id not in channels:
                    continue  # its channel record was in the damaged part
                writer.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                result.messages += 1
                result.start_ns = rec.log_time if result.start_ns is None else min(result.start_ns, rec.log_time)
                result.end_ns = rec.log_time if result.end_ns is None else max(result.end_ns, rec.log_time)
                topic = topic_of[rec.channel_id]
                if topic in image_topics:
                    image_seqs[image_topics[topic]].add(rec.sequence)
                elif topic == topics.PAIR and not _json(rec.data).get("dropped"):
                    pair_seqs.append(rec.sequence)
            elif isinstance(rec, Metadata):
                key = (rec.name, tuple(sorted(rec.metadata.items())))
                if key not in seen_meta:  # rotated files repeat it; a recovered file needs it once
                    seen_meta.add(key)
                    writer.add_metadata(rec.name, dict(rec.metadata))
                    result.metadata += 1
            elif isinstance(rec, Attachment):
                key = (rec.name, rec.data)
                if key not in seen_attach:
                    seen_attach.add(key)
                    writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                    result.attachments += 1
        writer.finish()
    tmp.replace(output)
    result.pairs = sum(1 for s in pair_seqs if s in image_seqs["left"] and s in image_seqs["right"])
    return result


def _chain(first, rest):
    if first is not None:
        yield first
    yield from rest


def recover_main(args) -> int:
    """`phenorig recover IN OUT`: prints what was kept; exit code 0."""
    result = recover(args.input, args.output)
    print(result.describe())
    return 0
