"""The recorder's MCAP writer: chunks built from buffer lists, sealed (CRC, compression) on worker threads.

Why not `mcap.writer.Writer`: it copies every message into a chunk buffer, copies the chunk
again into a record buffer, and checksums and compresses it on the thread that builds the next
one; at two 1280x1024 cameras above 40 pairs/s that single thread is the limit. Here a message is
a list of buffers (the image array itself, not a copy), a full chunk goes to a worker pool for its
CRC and compression (zlib's crc32 and lz4 release the GIL, so two cores share the work), and the
writer thread writes sealed chunks in the order they were built. Schemas and channels go into the
open chunk, as mcap's Writer puts them; a top-level record (metadata, attachment) first writes every
chunk still being sealed, so the file's record order is the order of the calls. The file it writes is ordinary MCAP
(chunk CRCs, message indexes, chunk/attachment/metadata indexes, statistics, summary offsets).
"""

from __future__ import annotations

import collections
import struct
import zlib
from collections import defaultdict
from concurrent.futures import Executor

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
CODECS = ("lz4", "zstd", "")  # "" is no compression
# zstd's fastest level with entropy coding: a quarter off 8-bit sensor frames at ~400 MB/s a core
# (level 3 saves 2 % more at a fifth of the speed; lz4 saves nothing on sensor noise).
ZSTD_LEVEL = 1
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time


def _seal(pieces: list, compression: str) -> tuple[list, int]:
    """(the chunk's records as written, CRC of the uncompressed records): on a worker thread."""
    if not compression:
        crc = 0
        for p in pieces:
            crc = zlib.crc32(p, crc)
        return pieces, crc
    data = b"".join(pieces)
    crc = zlib.crc32(data)
    if compression == "lz4":
        import lz4.frame

        return [lz4.frame.compress(data)], crc
    import zstandard

    return [zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(data)], crc


class _Chunk:
    def __init__(self):
        self.pieces: list = []
        self.size = 0
        self.messages = 0
        self.compression = ""
        self.start = self.end = 0
        self.indexes: dict[int, list[tuple[int, int]]] = {}

    def add(self, channel_id: int, sequence: int, log_time: int, publish_time: int, data) -> None:
        parts = data if isinstance(data, (list, tuple)) else (data,)
        n = sum(memoryview(p).nbytes for p in parts)
        if not self.messages:
            self.start = log_time
        self.messages += 1
        self.start, self.end = min(self.start, log_time), max(self.end, log_time)
        self.indexes.setdefault(channel_id, []).append((log_time, self.size))
        self.pieces.append(_MESSAGE.pack(Opcode.MESSAGE, 22 + n, channel_id, sequence & 0xFFFFFFFF, log_time,
                                         publish_time))
        self.pieces.extend(parts)
        self.size += 31 + n

    def add_record(self, record) -> None:
        """A schema or channel record, before the messages that need it."""
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        self.pieces.append(data)
        self.size += len(data)


class ChunkWriter:
    """MCAP out to a binary stream with the subset of `mcap.writer.Writer`'s API the recorder uses.

    pool: the executor that seals chunks (shared by the files of one recording); at most
    max_pending sealed or sealing chunks wait to be written, so memory stays bounded.
    `compression` may be changed between messages: each chunk is sealed with the codec in force
    when it closes, and says so in its record and index.
    """

    def __init__(self, stream, pool: Executor, chunk_size: int = 8 << 20, compression: str = "lz4",
                 max_pending: int = 4):
        if compression not in CODECS:
            raise ValueError(f"chunk compression {compression!r}: one of {', '.join(map(repr, CODECS))}")
        self._out, self._pool = stream, pool
        self.chunk_size, self.compression, self.max_pending = chunk_size, compression, max_pending
        self._chunk = _Chunk()
        self._pending: collections.deque = collections.deque()  # (future, chunk), oldest first
        self.pending_bytes = 0  # built, not yet written
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(attachment_count=0, channel_count=0, channel_message_counts=defaultdict(int),
                                 chunk_count=0, message_count=0, metadata_count=0, message_start_time=0,
                                 message_end_time=0, schema_count=0)

    # ---- records ------------------------------------------------------------------------------
    def start(self, profile: str = "", library: str = "phenorig") -> None:
        self._out.write(MAGIC)
        self._record(Header(profile, library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._stats.schema_count += 1
        self._chunk.add_record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata=None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels[channel.id] = channel
        self._stats.channel_count += 1
        self._chunk.add_record(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data, publish_time: int, sequence: int = 0) -> None:
        """data: bytes, or a list of buffers written one after the other (not copied: keep them unchanged)."""
        s = self._stats
        s.message_start_time = log_time if s.message_count == 0 else min(log_time, s.message_start_time)
        s.message_end_time = max(log_time, s.message_end_time)
        s.channel_message_counts[channel_id] += 1
        s.message_count += 1
        self._chunk.add(channel_id, sequence, log_time, publish_time, data)
        if self._chunk.size >= self.chunk_size:
            self._close_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset, length = self._record(Metadata(name=name, metadata=data))
        self._stats.metadata_count += 1
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        offset, length = self._record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                                 media_type=media_type, data=data))
        self._stats.attachment_count += 1
        self._attachment_indexes.append(AttachmentIndex(offset=offset, length=length, log_time=log_time,
                                                        create_time=create_time, data_size=len(data), name=name,
                                                        media_type=media_type))

    def flush(self) -> None:
        """The open chunk sealed and everything written to the stream (then flushed, not fsynced)."""
        self._close_chunk()
        self._write_pending(0)
        self._out.flush()

    def finish(self) -> None:
        """The last chunk, the data end and the summary; the stream is left open."""
        self._close_chunk()
        self._write_pending(0)
        self._record(DataEnd(0))
        summary_start = self._out.tell()
        b, offsets = RecordBuilder(), []
        groups = ((Opcode.SCHEMA, self._schemas.values()), (Opcode.CHANNEL, self._channels.values()),
                  (Opcode.STATISTICS, [self._stats]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
                  (Opcode.METADATA_INDEX, self._metadata_indexes))
        for opcode, records in groups:
            start = b.count
            for r in records:
                r.write(b)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=b.count - start))
        offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start),
                         zlib.crc32(summary))
        self._out.write(summary)
        f = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc).write(f)
        self._out.write(f.end())
        self._out.write(MAGIC)

    # ---- chunks -------------------------------------------------------------------------------
    def _record(self, record) -> tuple[int, int]:
        """A top-level record after every chunk before it; (offset, length)."""
        self._close_chunk()
        self._write_pending(0)
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        offset = self._out.tell()
        self._out.write(data)
        return offset, len(data)

    def _close_chunk(self) -> None:
        chunk = self._chunk
        if not chunk.messages:  # schemas and channels alone wait for the next message (as in mcap's Writer)
            return
        self._chunk = _Chunk()
        chunk.compression = self.compression  # may change between chunks (the recorder's "auto")
        self._pending.append((self._pool.submit(_seal, chunk.pieces, chunk.compression), chunk))
        self.pending_bytes += chunk.size
        self._write_pending(self.max_pending)

    def _write_pending(self, keep: int) -> None:
        """Write the oldest chunks (waiting for their seal) until at most `keep` remain; the sealed
        ones at the head are written even when fewer are waiting, so the file keeps up."""
        while self._pending and (len(self._pending) > keep or self._pending[0][0].done()):
            future, chunk = self._pending.popleft()
            records, crc = future.result()
            self.pending_bytes -= chunk.size
            self._write_chunk(chunk, records, crc)

    def _write_chunk(self, chunk: _Chunk, records: list, crc: int) -> None:
        out, comp = self._out, chunk.compression.encode()
        stored = sum(memoryview(r).nbytes for r in records)
        start = out.tell()
        content = 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + stored
        out.write(struct.pack("<BQQQQI", Opcode.CHUNK, content, chunk.start, chunk.end, chunk.size, crc)
                  + struct.pack("<I", len(comp)) + comp + struct.pack("<Q", stored))
        for r in records:
            out.write(r)
        index_start = out.tell()
        offsets, pieces, at = {}, [], index_start
        for channel_id, entries in chunk.indexes.items():
            body = struct.pack("<HI", channel_id, 16 * len(entries)) + b"".join(struct.pack("<QQ", t, o)
                                                                               for t, o in entries)
            offsets[channel_id] = at
            pieces.append(struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body)
            at += len(pieces[-1])
        out.write(b"".join(pieces))
        self._stats.chunk_count += 1
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.start, message_end_time=chunk.end, chunk_start_offset=start,
            chunk_length=index_start - start, message_index_offsets=offsets,
            message_index_length=at - index_start, compression=chunk.compression, compressed_size=stored,
            uncompressed_size=chunk.size))
