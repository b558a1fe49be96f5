"""Read an MCAP file record by record, checking every chunk's CRC, and carry on past damage.

`phenorig info`, `phenorig recover` and the analysis all read logs through `read_records`, so a
damaged log is seen alike everywhere. The file is read from the start (never trusting only the
summary at the end, which a crash never wrote); each record's length is checked against the bytes
that are there and each chunk is decompressed and checked against its CRC. A record that fails
is damage: reading resumes at the next record that proves intact. When the footer is readable its
summary says exactly where every chunk, attachment and metadata record starts; otherwise the bytes
are searched for the next chunk that passes its CRC (or the data end, or an attachment with a
valid CRC). The message index records after a damaged chunk, which lie outside it, say how many
messages it held and on which channels.
"""

from __future__ import annotations

import io
import json
import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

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

from .errors import UserError

MAGIC = b"\x89MCAP0\r\n"
_READERS = {
    Opcode.HEADER: Header.read, Opcode.FOOTER: Footer.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read, Opcode.MESSAGE_INDEX: MessageIndex.read, Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT: Attachment.read, Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read, Opcode.METADATA: Metadata.read, Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read, Opcode.DATA_END: DataEnd.read,
}
_FOOTER_BYTES = 9 + 20 + len(MAGIC)
_DATA_END_HEAD = struct.pack("<BQ", Opcode.DATA_END, 4)


class NotMcapError(UserError):
    """The file is missing, empty or not an MCAP file; the message names it."""


@dataclass
class Damage:
    """One damaged stretch of a file: bytes [offset, end) were skipped."""
    offset: int
    end: int
    reason: str
    start_ns: int | None = None  # the damaged chunk's message time range, where its index or header says
    end_ns: int | None = None
    lost: dict[int, list[int]] = field(default_factory=dict)  # channel id -> log times, from the message index

    @property
    def lost_messages(self) -> int | None:
        """Messages known to be lost (None: the chunk's message index is gone too)."""
        return sum(len(t) for t in self.lost.values()) if self.lost else None


@dataclass
class ScanState:
    """How a record-by-record read went."""
    size: int = 0
    complete: bool = False  # footer and closing magic found
    damages: list[Damage] = field(default_factory=list)
    # intact chunks (and top-level messages): offset, first and last log time, channel ids; for read_chunk
    chunks: list[tuple[int, int, int, frozenset]] = field(default_factory=list)
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)

    @property
    def intact(self) -> bool:
        return self.complete and not self.damages

    @property
    def good_bytes(self) -> int:
        return self.size - sum(d.end - d.offset for d in self.damages)

    @property
    def damage(self) -> str:
        """All damage in one line ("" when none)."""
        return "; ".join(d.reason for d in self.damages)


def open_mcap(path: str | Path):
    """The file open for reading, after checking it is an MCAP file; NotMcapError naming it if not."""
    path = Path(path)
    if path.is_dir():
        raise NotMcapError(f"{path}: is a folder, not a log file")
    if not path.exists():
        raise NotMcapError(f"{path}: no such log file")
    if not path.is_file():
        raise NotMcapError(f"{path}: not a regular file, not a log")
    f = open(path, "rb")  # noqa: SIM115 - returned to the caller, who closes it
    if f.read(len(MAGIC)) != MAGIC:
        f.close()
        raise NotMcapError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    return f


def read_records(path: str | Path, state: ScanState) -> Iterator[object]:
    """Every intact record in file order, chunks opened into their schemas, channels and messages.

    When the footer is readable, the summary's schemas and channels come first, so messages whose
    channel record was in a damaged chunk still have one. `state` collects the damage, the intact
    chunks and every schema and channel seen.
    """
    with open_mcap(path) as f:
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:  # the file as it is now, if still growing
            state.size = size = len(mm)
            known, summary = _summary(mm)
            for rec in summary:
                _note(state, rec)
                yield rec
            pos, after_damage = len(MAGIC), None
            while pos < size:
                record, nxt, why = _record_at(mm, pos)
                if why is not None:
                    after_damage = _damage(mm, pos, why, known, state)
                    if after_damage.end >= size:
                        return
                    pos = after_damage.end
                    continue
                if isinstance(record, MessageIndex) and after_damage is not None and after_damage.end == pos:
                    after_damage.lost[record.channel_id] = [t for t, _ in record.records]
                    after_damage.end = pos = nxt  # still the damaged chunk's: resume after its index
                    continue
                after_damage = None
                parts = record.parts if isinstance(record, OpenedChunk) else [record]
                if isinstance(record, OpenedChunk):
                    state.chunks.append((pos, record.chunk.message_start_time, record.chunk.message_end_time,
                                         frozenset(p.channel_id for p in parts if isinstance(p, Message))))
                elif isinstance(record, Message):  # an unchunked file: each message is its own block
                    state.chunks.append((pos, record.log_time, record.log_time, frozenset([record.channel_id])))
                for part in parts:
                    if part is not None:
                        _note(state, part)
                        yield part
                pos = nxt
                if isinstance(record, Footer):
                    if mm[pos:pos + len(MAGIC)] == MAGIC:
                        state.complete = True
                    else:
                        state.damages.append(Damage(pos, size, "the closing magic after the footer is missing"))
                    return
            state.damages.append(Damage(size, size, "truncated: the file ends without a footer"))


def json_fields(data: bytes) -> dict:
    """A message's JSON object, or {} where the bytes are not one (a damaged record reads as empty)."""
    try:
        value = json.loads(data)
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def read_chunk(f, offset: int) -> list:
    """The records of the intact chunk (or the top-level message) at `offset` of an open file, CRC checked."""
    f.seek(offset)
    opcode, length = struct.unpack("<BQ", f.read(9))
    body = ReadDataStream(io.BytesIO(f.read(length)))
    if opcode == Opcode.MESSAGE:
        return [Message.read(body, length)]
    return breakup_chunk(Chunk.read(body), validate_crc=True)


def _note(state: ScanState, rec) -> None:
    if isinstance(rec, Channel):
        state.channels.setdefault(rec.id, rec)
    elif isinstance(rec, Schema):
        state.schemas.setdefault(rec.id, rec)


class OpenedChunk(NamedTuple):
    chunk: Chunk
    parts: list  # its schemas, channels and messages, CRC checked


def _record_at(mm, pos: int, crc_required: bool = False):
    """(record, next position, None) for an intact record at pos, else (None, pos, why not); a chunk
    comes as an OpenedChunk."""
    if len(mm) - pos < 9:
        return None, pos, f"the file ends inside a record header at byte {pos}"
    opcode, length = struct.unpack_from("<BQ", mm, pos)
    if opcode == 0 or opcode > 0x7F:
        return None, pos, f"an invalid record type {opcode:#04x} at byte {pos}"
    if length > len(mm) - pos - 9:
        return None, pos, f"a record at byte {pos} is cut short ({length} bytes announced, {len(mm) - pos - 9} there)"
    body = mm[pos + 9:pos + 9 + length]
    try:
        reader = _READERS.get(opcode)
        if opcode == Opcode.MESSAGE:
            record = Message.read(ReadDataStream(io.BytesIO(body)), length)
        else:
            record = None if reader is None else reader(ReadDataStream(io.BytesIO(body)))  # None: a newer type
        if isinstance(record, Chunk):
            if 40 + len(record.compression.encode()) + len(record.data) != length:
                return None, pos, f"a chunk at byte {pos} is damaged (its sizes do not add up)"
            if crc_required and record.uncompressed_crc == 0:
                return None, pos, "no CRC"
            record = OpenedChunk(record, breakup_chunk(record, validate_crc=True))
        elif isinstance(record, Attachment):
            crc = _attachment_crc(body)
            if (crc_required and crc == 0) or (crc and zlib.crc32(body[:-4]) != crc):
                return None, pos, f"an attachment at byte {pos} fails its CRC check"
    except Exception as e:  # noqa: BLE001 - mcap raises many types for one cause: damaged bytes
        if opcode == Opcode.CHUNK and "crc" in f"{type(e).__name__} {e}".lower():
            return None, pos, f"a chunk at byte {pos} fails its CRC check"
        return None, pos, f"a damaged record at byte {pos} ({type(e).__name__}: {str(e)[:80]})"
    return record, pos + 9 + length, None


def _attachment_crc(body: bytes) -> int:
    """An attachment's CRC: the last four bytes of its record, over all before them (0: none computed)."""
    return struct.unpack_from("<I", body, len(body) - 4)[0] if len(body) >= 4 else 0


def _summary(mm) -> tuple[dict[int, ChunkIndex | None], list]:
    """From a readable footer: the offsets where records start (chunks with their index, attachments,
    metadata, the data end) and the summary's schemas and channels; nothing if the summary is unreadable."""
    size = len(mm)
    if size < len(MAGIC) + _FOOTER_BYTES or mm[size - len(MAGIC):] != MAGIC:
        return {}, []
    footer, _, why = _record_at(mm, size - _FOOTER_BYTES)
    if why is not None or not isinstance(footer, Footer) or not len(MAGIC) < footer.summary_start < size:
        return {}, []
    starts: dict[int, ChunkIndex | None] = {footer.summary_start - len(_DATA_END_HEAD) - 4: None}
    records, pos = [], footer.summary_start
    while pos < size - _FOOTER_BYTES:
        record, pos, why = _record_at(mm, pos)
        if why is not None:
            return {}, []
        if isinstance(record, ChunkIndex):
            starts[record.chunk_start_offset] = record
        elif isinstance(record, (AttachmentIndex, MetadataIndex)):
            starts[record.offset] = None
        elif isinstance(record, (Schema, Channel)):
            records.append(record)
    return {k: starts[k] for k in sorted(starts) if k >= len(MAGIC)}, records


def _damage(mm, pos: int, why: str, known: dict[int, ChunkIndex | None], state: ScanState) -> Damage:
    """Note damage at pos and find where intact records resume (the file's end if nowhere)."""
    damage = Damage(pos, len(mm), why)
    index = known.get(pos)
    if index is not None:  # the summary's index of the damaged chunk: its times and its messages
        damage.start_ns, damage.end_ns = index.message_start_time, index.message_end_time
        for channel, offset in index.message_index_offsets.items():
            record, _, bad = _record_at(mm, offset)
            if bad is None and isinstance(record, MessageIndex):
                damage.lost[channel] = [t for t, _ in record.records]
    elif len(mm) - pos >= 25 and mm[pos] == Opcode.CHUNK:  # the header's times: outside the CRC, only a hint
        damage.start_ns, damage.end_ns = struct.unpack_from("<QQ", mm, pos + 9)
    resume = _resync(mm, pos, known)
    if resume is not None:
        damage.end = resume
        if "cut short" in why or "ends inside" in why:
            damage.reason = f"a damaged record at byte {pos} (its length is wrong)"
    elif "cut short" in why or "ends inside" in why:
        damage.reason = f"truncated: {why}"
    state.damages.append(damage)
    return damage


def _header_ok(mm, pos: int) -> bool:
    if len(mm) - pos < 9:
        return False
    opcode, length = struct.unpack_from("<BQ", mm, pos)
    return 0 < opcode <= 0x7F and length <= len(mm) - pos - 9


def _resync(mm, pos: int, known: dict[int, ChunkIndex | None]) -> int | None:
    """The first position after pos where an intact record starts."""
    if known:  # the next start the summary gives whose record header is sane; a damaged chunk there is its own damage
        return next((s for s in known if s > pos and _header_ok(mm, s)), None)
    if mm[pos] == Opcode.CHUNK:  # a chunk damaged inside, its length intact: its message index follows
        length = struct.unpack_from("<Q", mm, pos + 1)[0] if len(mm) - pos >= 9 else len(mm)
        record, _, why = _record_at(mm, pos + 9 + length) if length < len(mm) - pos - 9 else (None, 0, "")
        if why is None and isinstance(record, (MessageIndex, OpenedChunk, DataEnd)):
            return pos + 9 + length
    candidates = (Opcode.CHUNK, Opcode.ATTACHMENT, Opcode.DATA_END)
    nexts = {op: mm.find(bytes([op]), pos + 1) for op in candidates}
    while True:
        p, op = min(((p, op) for op, p in nexts.items() if p >= 0), default=(-1, 0))
        if p < 0:
            return None
        if op == Opcode.DATA_END and mm[p:p + 9] == _DATA_END_HEAD:
            return p
        if op == Opcode.CHUNK and _record_at(mm, p, crc_required=True)[2] is None:
            return p
        if op == Opcode.ATTACHMENT and _record_at(mm, p, crc_required=True)[2] is None:
            return p
        nexts[op] = mm.find(bytes([op]), p + 1)
