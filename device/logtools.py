"""`phenorig info LOG` and `phenorig recover IN OUT`: summarise a log, rescue a truncated or damaged one.

Both read the file record by record from the start through protocol/mcapscan.py: each record's
length is checked against the bytes that are there and each chunk against its CRC, and reading
resumes at the next intact chunk after any damage. The recorder closes a chunk at least every half
second (device/acquisition/recorder.py), so a killed recording loses at most that, and a damaged chunk loses
only its own messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from protocol import topics
from protocol.errors import UserError
from protocol.mcapscan import NotMcapError, ScanState, json_fields, read_records
from protocol.outpath import check_output, commit, temp_beside

MAX_FAULTS_SHOWN = 5
MAX_DAMAGES_SHOWN = 5

__all__ = ["NotMcapError", "ScanState", "read_records", "summarise", "recover"]


class LogToolError(UserError):
    """A file the log tools cannot work on; the one-line message names it."""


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
    unsynchronised_pairs: int = 0  # pair records matched by arrival time, not by one trigger edge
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
                record = json_fields(rec.data)
                summary.pair_records += 1
                if "sync" in record and not record.get("dropped"):
                    summary.unsynchronised_pairs += 1
                if record.get("dropped"):
                    summary.pairs_dropped += 1
                else:
                    pairs.append(rec.sequence)
            elif topic == topics.FAULT:
                record = json_fields(rec.data)
                summary.fault_count += 1
                if record.get("device") == "recorder" and "queue full" in str(record.get("reason", "")):
                    summary.recorder_drops += 1
                if len(summary.faults) < MAX_FAULTS_SHOWN:
                    summary.faults.append(f"{record.get('device', '?')}: {record.get('reason', '?')}")
    summary.complete_pairs = sum(1 for s in pairs if s in images["left"] and s in images["right"])
    return summary



def describe_state(state: ScanState) -> str:
    """complete, or TRUNCATED / DAMAGED with what and how much."""
    if state.intact:
        return "complete"
    shown = [d.reason for d in state.damages if d.end > d.offset or d.reason.startswith("truncated")]
    shown = shown or [d.reason for d in state.damages]
    more = f"; and {len(shown) - MAX_DAMAGES_SHOWN} more" if len(shown) > MAX_DAMAGES_SHOWN else ""
    lost = [d.lost_messages for d in state.damages if d.end > d.offset]
    counted = f", {sum(lost)} messages lost" if lost and None not in lost else ""
    return (f"{'DAMAGED' if state.complete else 'TRUNCATED'} ({'; '.join(shown[:MAX_DAMAGES_SHOWN])}{more}; "
            f"{state.good_bytes} of {state.size} bytes readable{counted})")


def format_summary(s: LogSummary) -> str:
    lines = [f"{s.path}: {s.state.size / 1e6:.1f} MB, {describe_state(s.state)}"]
    lines.append(f"duration {s.duration_s:.2f} s, {s.messages} messages")
    lines.append(f"pairs: {s.complete_pairs} complete, {s.pairs_dropped} dropped by the rig, "
                 f"{s.recorder_drops} messages dropped by the recorder")
    if s.unsynchronised_pairs:
        lines.append(f"  {s.unsynchronised_pairs} pairs not synchronised: free cameras paired by arrival time")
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
    """`phenorig info LOG`: prints the summary; exit code 0 for a complete log, 1 for a truncated or damaged one."""
    s = summarise(args.log)
    print(format_summary(s))
    return 0 if s.state.intact else 1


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

    orphans: int = 0  # intact messages whose channel record was lost with a damaged chunk

    @property
    def bytes_dropped(self) -> int:
        return self.state.size - self.state.good_bytes

    def describe(self) -> str:
        span = 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9
        how = "was complete" if self.state.intact else f"was {describe_state(self.state)}"
        orphans = f", {self.orphans} messages whose channel record was lost" if self.orphans else ""
        return (f"{self.input} {how}; wrote {self.output}: kept {self.messages} messages, {self.pairs} pairs, "
                f"{span:.2f} s, {self.metadata} metadata and {self.attachments} attachments; "
                f"dropped {self.bytes_dropped} damaged bytes{orphans}")


def recover(input: str | Path, output: str | Path, force: bool = False) -> RecoverResult:
    """Copy every intact message, schema, channel, metadata and attachment of `input` into a new,
    complete MCAP `output` (LZ4 chunks), dropping what is damaged. `output` is never `input`, never
    a folder, FIFO or device, and an existing file only with `force`; it appears only when complete."""
    check_output(output, inputs=[input], force=force)
    input, output = Path(input), Path(output)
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
    tmp = temp_beside(output)
    try:
        with open(tmp, "xb") as f:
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
                        result.orphans += 1
                        continue
                    writer.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                       rec.sequence)
                    result.messages += 1
                    result.start_ns = rec.log_time if result.start_ns is None else min(result.start_ns, rec.log_time)
                    result.end_ns = rec.log_time if result.end_ns is None else max(result.end_ns, rec.log_time)
                    topic = topic_of[rec.channel_id]
                    if topic in image_topics:
                        image_seqs[image_topics[topic]].add(rec.sequence)
                    elif topic == topics.PAIR and not json_fields(rec.data).get("dropped"):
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
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    commit(tmp, output, inputs=[input], force=force)
    result.pairs = sum(1 for s in pair_seqs if s in image_seqs["left"] and s in image_seqs["right"])
    return result


def _chain(first, rest):
    if first is not None:
        yield first
    yield from rest


def recover_main(args) -> int:
    """`phenorig recover IN OUT`: prints what was kept; exit code 0."""
    result = recover(args.input, args.output, force=getattr(args, "force", False))
    print(result.describe())
    return 0
