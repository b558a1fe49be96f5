"""Crash-safe MCAP recorder: everything the rig sees goes into the log, and a crash loses at most a second.

Why it is built this way:

- The trigger path never waits on the disk. `write_*` only puts the message on a bounded queue
  (bounded in bytes, since an image is a million times a trigger record); one writer thread
  serialises images, writes chunks and syncs the file.
- Queue policy when full: drop the *newest* image-like message (camera images, simulator depth and
  labels) and never drop anything else. Rig records (triggers, pairs, faults, turntable, tf,
  calibration) are tiny and are what lets a reader account for every pair, so they are queued even
  past the limit; blocking instead would stall the trigger loop and shift every later timestamp,
  which is worse than one accounted-for missing frame. Dropping the newest keeps the queue FIFO
  with O(1) work in the capture thread. Every drop is counted (`dropped`) and logged in the file
  as a `/rig/fault` record naming the topic and sequence, and `/rig/recorder` state records carry
  the running totals.
- Chunks are stored uncompressed by default: LZ4 saves nothing on sensor noise, and at the
  cameras' line rate the CPU is what a rig computer runs short of (on two busy cores, compressing
  recorded fewer pairs than not). "zstd" (level 1, lossless) takes about a quarter off the
  simulator's frames at ~400 MB/s a core, for a rig with cores to spare; "auto" compresses only
  while the queue holds more than a quarter of its capacity, for a rig whose disk is slower than
  its frames and which has cores to spare. Chunks are written by
  `mcap_chunks.ChunkWriter`: images go into a chunk as buffer lists (no copy of the pixels), and
  each full chunk's CRC and compression run on two worker threads while the writer thread builds
  the next, so one thread's speed is not the capture's limit. A chunk closes by size, and the
  writer thread seals and writes the open one and then calls `os.fsync` every `flush_interval_s`
  (0.5 s) of the recorder's clock. A kill -9 or power loss then leaves a file whose every chunk
  but the last half-second is complete; `phenorig recover` (device/logtools.py) rescues it.
- Rotation by size or duration cuts only between pairs (after a `/rig/pair` record) and repeats the
  session metadata, attachments (calibration.json) and the calibration and truth messages at the
  start of every file, so each `NAME-0001.mcap`, `NAME-0002.mcap`, ... stands alone.
- Free disk is checked (`shutil.disk_usage`, injectable) every second and estimated from the bytes
  written in between; before a write would eat into the reserve the recorder writes a fault,
  closes the file cleanly and refuses further writes with RecorderStopped.
- `install_signal_handlers(recorder)` makes SIGTERM and SIGINT close the file cleanly: the handler
  only sets a flag (a signal handler must not take locks the interrupted code may hold) and then
  exits the program as before; the writer thread sees the flag within a tick, drains the queue and
  finishes the file.
"""

from __future__ import annotations

import collections
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_protobuf.schema import register_schema

from protocol import images, topics
from protocol.calibration import StereoCalibration
from protocol.errors import UserError

from .mcap_chunks import ChunkWriter

MiB = 1024 * 1024
SEAL_WORKERS = 2  # threads that checksum and compress full chunks (the rig computer's cores)
AUTO_ZSTD_QUEUE_SHARE = 0.25  # compression "auto": zstd while the queue holds more than this share

# Topics whose latest message is repeated at the start of every rotated file.
LATCHED_TOPICS = {topics.calibration_topic("left"), topics.calibration_topic("right"), topics.SIM_TRUTH}


class RecorderStopped(UserError, RuntimeError):
    """The recorder stopped (disk nearly full, signal, write error) and takes no more messages."""


def is_droppable(topic: str) -> bool:
    """Bulk pixel data may be dropped when the queue is full; rig records never are."""
    return topic.endswith("/image") or (topic.startswith("/sim/") and topic != topics.SIM_TRUTH)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


_RAW_IMAGE_DATA_TAG = _varint((6 << 3) | 2)  # foxglove.RawImage field 6 `data`, length-delimited


def raw_image_pieces(image: np.ndarray, frame_id: str, stamp_ns: int, encoding: str | None = None) -> list:
    """A serialised foxglove.RawImage as buffers: its small fields, then the pixels straight from the array.

    Protobuf allows fields in any order, so the small fields are serialised by protobuf and the
    pixel field follows as the array's own buffer (the recorder writes it without copying it).
    """
    image = np.ascontiguousarray(image)
    header = images.raw_image(image[:1], frame_id, stamp_ns, encoding)  # same fields, one row of data
    header.height = image.shape[0]
    header.ClearField("data")
    return [header.SerializeToString() + _RAW_IMAGE_DATA_TAG + _varint(image.nbytes), memoryview(image).cast("B")]


def encode_raw_image(image: np.ndarray, frame_id: str, stamp_ns: int, encoding: str | None = None) -> bytes:
    """The same message as one bytes object."""
    return b"".join(raw_image_pieces(image, frame_id, stamp_ns, encoding))


@dataclass
class _Item:
    kind: str  # "msg", "meta", "attach", "sync", "close"
    topic: str = ""
    payload: object = None  # bytes, or a zero-argument callable giving the bytes (images)
    schema: object = None  # ("json", name) or ("protobuf", message class)
    log_time: int = 0
    sequence: int = 0
    nbytes: int = 0
    extra: dict = field(default_factory=dict)


class McapRecorder:
    """Write images, calibration, transforms and rig messages to an MCAP log through a writer thread.

    Options (all keyword): `queue_bytes` bounds the queue; `flush_interval_s` is the longest a
    written message stays outside a complete chunk; `max_file_bytes` / `max_file_seconds` turn on
    rotation into NAME-0001.mcap, ...; `disk_reserve_bytes` and `max_bytes_total` stop recording
    before the disk (or the budget) is used up; `clock` (seconds, monotonic) and `free_space`
    (directory -> free bytes) are injectable for tests.
    """

    def __init__(self, path: str | Path, chunk_size: int = 8 * MiB, *, compression: str = "none",
                 queue_bytes: int = 1024 * MiB, flush_interval_s: float = 0.5,
                 max_file_bytes: int | None = None, max_file_seconds: float | None = None,
                 disk_reserve_bytes: int = 500 * MiB, max_bytes_total: int | None = None,
                 disk_check_interval_s: float = 1.0, state_interval_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic,
                 free_space: Callable[[Path], int] = lambda d: shutil.disk_usage(d).free,
                 tick_s: float = 0.05):
        self.base_path = Path(path)
        self.base_path.parent.mkdir(parents=True, exist_ok=True)
        self.rotating = max_file_bytes is not None or max_file_seconds is not None
        self.chunk_size = chunk_size
        self.compression = {"lz4": "lz4", "zstd": "zstd", "none": "", "auto": "auto"}[compression]
        self.queue_capacity_bytes = queue_bytes
        self.flush_interval_s = flush_interval_s
        self.max_file_bytes = max_file_bytes
        self.max_file_seconds = max_file_seconds
        self.disk_reserve_bytes = disk_reserve_bytes
        self.max_bytes_total = max_bytes_total
        self.disk_check_interval_s = disk_check_interval_s
        self.state_interval_s = state_interval_s
        self._clock = clock
        self._free_space = free_space
        self._tick_s = tick_s

        self.counts: dict[str, int] = {}  # messages written to the file(s), by topic
        self.tallies: dict[str, int] = {}  # tallied messages (write_json's tally) known to be on disk
        self._unsynced_tallies: dict[str, int] = {}  # tallied since the last fsync
        self.dropped: dict[str, int] = {}  # messages dropped on a full queue, by topic
        self.paths: list[Path] = []
        self.flushes = 0  # forced chunk closes (+ fsync)
        self.stopped_reason: str | None = None
        self._stop_request: str | None = None  # set by a signal handler: plain assignment, no locks
        self._error: BaseException | None = None

        self._queue: collections.deque[_Item] = collections.deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._closed = False  # no more writes accepted
        self._sticky_meta: list[_Item] = []
        self._sticky_attach: list[_Item] = []
        self._latched: dict[str, _Item] = {}

        self._bytes_done = 0  # bytes of files already finished
        self._free_at_check = self._free_space(self.base_path.parent)
        if self._free_at_check < self.disk_reserve_bytes:
            raise RecorderStopped(
                f"{self.base_path.parent}: only {self._free_at_check / MiB:.0f} MB free, the recorder keeps "
                f"{self.disk_reserve_bytes / MiB:.0f} MB in reserve")
        self._sealers = ThreadPoolExecutor(SEAL_WORKERS, thread_name_prefix="mcap-seal")
        self._open_file(first=True)
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=False)
        self._thread.start()

    # -- the capture side (any thread, never touches the disk) ---------------------------------
    @property
    def path(self) -> Path:
        """The file being written (the last one after close)."""
        return self.paths[-1]

    def _put(self, item: _Item) -> None:
        with self._cond:
            self._check_open()
            if (item.kind == "msg" and is_droppable(item.topic)
                    and self._queued_bytes + item.nbytes > self.queue_capacity_bytes):
                self.dropped[item.topic] = self.dropped.get(item.topic, 0) + 1
                reason = (f"recorder queue full ({self._queued_bytes / MiB:.0f} MB queued): dropped {item.topic} "
                          f"sequence {item.sequence}")
                item = _Item("msg", topics.FAULT, topics.encode_json(
                    {"device": "recorder", "reason": reason, "recovered": True}),
                    ("json", topics.TOPIC_SCHEMAS[topics.FAULT]), item.log_time, 0, len(reason))
            self._queue.append(item)
            self._queued_bytes += item.nbytes
            self._cond.notify()

    def _check_open(self) -> None:
        if self.stopped_reason is not None:
            raise RecorderStopped(f"{self.path}: recording stopped: {self.stopped_reason}")
        if self._closed:
            raise RuntimeError(f"{self.path}: recorder already closed")

    def _msg(self, topic, data, schema, log_time_ns, sequence, nbytes, tally: str | None = None) -> None:
        t = time.monotonic_ns() if log_time_ns is None else int(log_time_ns)
        self._put(_Item("msg", topic, data, schema, t, int(sequence), nbytes, {"tally": tally} if tally else {}))

    def write_protobuf(self, topic: str, message, log_time_ns: int | None = None, sequence: int = 0) -> None:
        data = message.SerializeToString()
        self._msg(topic, data, ("protobuf", type(message)), log_time_ns, sequence, len(data))

    def write_json(self, topic: str, message: dict, log_time_ns: int | None = None, sequence: int = 0,
                   tally: str | None = None) -> None:
        """tally: a name under which `tallies` counts this message once it is synced to disk (a
        recording that stops early then says how many pairs it really holds)."""
        data = topics.encode_json(message)
        self._msg(topic, data, ("json", topics.TOPIC_SCHEMAS[topic]), log_time_ns, sequence, len(data), tally)

    def write_image(self, camera: str, image: np.ndarray, stamp_ns: int, log_time_ns: int | None = None,
                    sequence: int = 0, encoding: str | None = None) -> None:
        """Queue a camera image; it is serialised on the writer thread, so the caller must not modify
        the array afterwards (camera frames are fresh arrays). `encoding="bayer_rggb8"` logs a mosaic."""
        frame_id = topics.CAMERA_FRAMES.get(camera, camera)
        if encoding is not None and encoding not in images.BAYER_ENCODINGS:
            raise ValueError(f"write_image: encoding '{encoding}' is inferred from the array; give only a Bayer one")
        self._msg(topics.image_topic(camera), lambda: raw_image_pieces(image, frame_id, stamp_ns, encoding),
                  ("protobuf", images.RawImage), log_time_ns, sequence, image.nbytes)

    def write_calibration(self, calib: StereoCalibration, log_time_ns: int | None = None) -> None:
        """Per-camera CameraCalibration messages plus the full stereo file as an attachment."""
        for name, cam in (("left", calib.left), ("right", calib.right)):
            msg = images.camera_calibration(cam.K, cam.D, calib.image_size, topics.CAMERA_FRAMES[name],
                                            log_time_ns or time.monotonic_ns())
            self.write_protobuf(topics.calibration_topic(name), msg, log_time_ns)
        self.attach(topics.ATTACH_CALIBRATION, calib.to_json().encode(), "application/json")

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        self._put(_Item("attach", name, bytes(data), None, time.monotonic_ns(), 0, len(data),
                        {"media_type": media_type, "create_time": time.time_ns()}))

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._put(_Item("meta", name, {k: str(v) for k, v in data.items()}))

    def sync(self, timeout: float | None = None) -> bool:
        """Wait until everything queued so far is handed to the MCAP writer (tests, benchmarks)."""
        done = threading.Event()
        self._put(_Item("sync", extra={"event": done}))
        return done.wait(timeout)

    def request_stop(self, reason: str) -> None:
        """Ask the writer thread to drain, log `reason` as a fault and close; safe in a signal handler."""
        self._stop_request = reason

    @property
    def halt_reason(self) -> str | None:
        """Why the recorder stopped (or was asked to stop) before close(), else None."""
        return self.stopped_reason or self._stop_request

    def state(self) -> dict:
        """The figures of a /rig/recorder record (queue, drops, bytes, free disk)."""
        file_bytes = self._file_bytes()
        return {
            "queue_depth": len(self._queue), "queue_bytes": self._queued_bytes,
            "queue_capacity_bytes": self.queue_capacity_bytes,
            "dropped": sum(self.dropped.values()), "dropped_by_topic": dict(self.dropped),
            "bytes_written": self._bytes_done + file_bytes, "file_bytes": file_bytes,
            "file_index": len(self.paths), "free_disk_bytes": int(self._estimated_free()),
            **({"stopped": self.stopped_reason} if self.stopped_reason else {}),
        }

    def close(self) -> None:
        """Drain the queue, finish the file and join the writer; re-raises a write error."""
        with self._cond:
            if not self._closed:
                self._closed = True
                self._queue.append(_Item("close"))
                self._cond.notify()
        if self._thread is not threading.current_thread():
            self._thread.join()
        if self._error is not None:
            err, self._error = self._error, None
            raise RecorderStopped(f"{self.path}: recording failed: {err}") from err

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- the writer thread ---------------------------------------------------------------------
    def _file_name(self, index: int) -> Path:
        if not self.rotating:
            return self.base_path
        return self.base_path.with_name(f"{self.base_path.stem}-{index:04d}{self.base_path.suffix or '.mcap'}")

    def _open_file(self, first: bool = False) -> None:
        path = self._file_name(len(self.paths) + 1)
        self._file = open(path, "wb")  # noqa: SIM115 - lives until _finish_file
        self.paths.append(path)
        self._writer = ChunkWriter(self._file, self._sealers, chunk_size=self.chunk_size,
                                   compression="" if self.compression == "auto" else self.compression)
        self._writer.start(profile="", library="phenorig")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        now = self._clock()
        self._file_t0 = self._last_flush = self._last_state = now
        if first:
            self._last_disk_check = now
            self._bytes_at_check = 0
        self._open_pair: int | None = None
        for item in [*self._sticky_meta, *self._sticky_attach, *self._latched.values()]:
            self._write_item(item, replay=True)
        self._file.flush()  # the magic and header on disk at once: even an early crash leaves an MCAP file

    def _finish_file(self) -> None:
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._synced()
        self._bytes_done += self._file.tell()
        self._file.close()

    def _synced(self) -> None:
        for name, n in self._unsynced_tallies.items():
            self.tallies[name] = self.tallies.get(name, 0) + n
        self._unsynced_tallies.clear()

    def _file_bytes(self) -> int:
        """The open file's size, counting the chunks still being sealed (they are on their way to it)."""
        try:
            return self._file.tell() + self._writer.pending_bytes
        except ValueError:  # closed
            return 0

    def _estimated_free(self) -> int:
        return self._free_at_check - (self._bytes_done + self._file_bytes() - self._bytes_at_check)

    def _channel(self, topic: str, schema) -> int:
        if topic not in self._channels:
            kind, what = schema
            if kind == "json":
                if what not in self._schemas:
                    self._schemas[what] = self._writer.register_schema(
                        name=what, encoding=SchemaEncoding.JSONSchema, data=topics.schema_bytes(what))
                encoding = MessageEncoding.JSON
            else:
                name = what.DESCRIPTOR.full_name
                if name not in self._schemas:
                    self._schemas[name] = register_schema(self._writer, what)
                what, encoding = name, MessageEncoding.Protobuf
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=self._schemas[what])
        return self._channels[topic]

    def _write_item(self, item: _Item, replay: bool = False) -> None:
        if item.kind == "meta":
            self._writer.add_metadata(item.topic, item.payload)
            if not replay:
                self._sticky_meta.append(item)
        elif item.kind == "attach":
            self._writer.add_attachment(create_time=item.extra["create_time"], log_time=item.log_time,
                                        name=item.topic, media_type=item.extra["media_type"], data=item.payload)
            if not replay:
                self._sticky_attach.append(item)
        else:
            data = item.payload() if callable(item.payload) else item.payload
            if self.compression == "auto":  # the disk falls behind: spend CPU to write less
                behind = self._queued_bytes > self.queue_capacity_bytes * AUTO_ZSTD_QUEUE_SHARE
                self._writer.compression = "zstd" if behind else ""
            self._writer.add_message(channel_id=self._channel(item.topic, item.schema), log_time=item.log_time,
                                     publish_time=item.log_time, data=data, sequence=item.sequence)
            if replay:
                return
            self.counts[item.topic] = self.counts.get(item.topic, 0) + 1
            if "tally" in item.extra:
                self._unsynced_tallies[item.extra["tally"]] = self._unsynced_tallies.get(item.extra["tally"], 0) + 1
            if item.topic in LATCHED_TOPICS:
                self._latched[item.topic] = _Item("msg", item.topic, data, item.schema, item.log_time, item.sequence)
            if item.topic == topics.PAIR:
                self._open_pair = None
            elif item.sequence:
                self._open_pair = item.sequence

    def _write_record(self, topic: str, message: dict) -> None:
        """A record the recorder writes about itself, straight from the writer thread."""
        self._write_item(_Item("msg", topic, topics.encode_json(message), ("json", topics.TOPIC_SCHEMAS[topic]),
                               time.monotonic_ns()))

    def _flush(self) -> None:
        self._writer.flush()
        os.fsync(self._file.fileno())
        self._synced()
        self.flushes += 1

    def _periodic(self, now: float) -> None:
        if now - self._last_disk_check >= self.disk_check_interval_s:
            self._free_at_check = self._free_space(self.base_path.parent)
            self._bytes_at_check = self._bytes_done + self._file_bytes()
            self._last_disk_check = now
        if now - self._last_state >= self.state_interval_s:
            self._write_record(topics.RECORDER, self.state())
            self._last_state = now
        if now - self._last_flush >= self.flush_interval_s:
            self._flush()
            self._last_flush = now

    def _rotation_due(self, now: float) -> bool:
        if not self.rotating:
            return False
        grown = self._file_bytes()
        factor = 1 if self._open_pair is None else 2  # cut between pairs, unless a pair never closes
        return ((self.max_file_bytes is not None and grown >= factor * self.max_file_bytes)
                or (self.max_file_seconds is not None and now - self._file_t0 >= factor * self.max_file_seconds))

    def _room_for(self, nbytes: int) -> str | None:
        """None if `nbytes` more fit; else why not. Keeps room for the summary and a fault record."""
        margin = 64 * 1024 + 64 * self.flushes + nbytes
        total = self._bytes_done + self._file_bytes()
        if self.max_bytes_total is not None and total + margin > self.max_bytes_total:
            return (f"byte budget reached: {total / MiB:.1f} MB written of max_bytes_total "
                    f"{self.max_bytes_total / MiB:.1f} MB")
        free = self._estimated_free()
        if free - margin < self.disk_reserve_bytes:
            return (f"disk nearly full: {free / MiB:.0f} MB free on {self.base_path.parent}, reserve "
                    f"{self.disk_reserve_bytes / MiB:.0f} MB")
        return None

    def _stop(self, reason: str, drain: bool) -> None:
        """Log why, (drain the queue,) finish the file; writes from now on raise RecorderStopped."""
        with self._cond:
            self.stopped_reason = reason
            pending = list(self._queue) if drain else []
            lost = [i for i in self._queue if i.kind == "msg"] if not drain else []
            for i in self._queue:
                if i.kind == "sync":
                    i.extra["event"].set()
            self._queue.clear()
            self._queued_bytes = 0
        for item in pending:
            if item.kind in ("msg", "meta", "attach"):
                self._write_item(item)
            elif item.kind == "sync":
                item.extra["event"].set()
        suffix = f"; {len(lost)} queued messages not written" if lost else ""
        self._write_record(topics.FAULT, {"device": "recorder", "reason": f"recording stopped: {reason}{suffix}",
                                          "recovered": False})
        self._write_record(topics.RECORDER, self.state())

    def _next(self) -> _Item | None:
        with self._cond:
            if not self._queue:
                self._cond.wait(self._tick_s)
            if not self._queue:
                return None
            item = self._queue.popleft()
            self._queued_bytes -= item.nbytes
            return item

    def _run(self) -> None:
        main = threading.main_thread()
        try:
            while True:
                item = self._next()
                now = self._clock()
                if self._stop_request is not None:
                    if item is not None and item.kind in ("msg", "meta", "attach"):
                        self._write_item(item)  # taken off the queue already: the drain below would miss it
                    elif item is not None and item.kind == "sync":
                        item.extra["event"].set()
                    self._stop(self._stop_request, drain=True)
                    break
                if item is None and not main.is_alive():  # the program ended without close()
                    self._stop("the program exited without closing the recorder", drain=True)
                    break
                self._periodic(now)
                if item is None:
                    continue
                if item.kind == "close":
                    break
                if item.kind == "sync":
                    item.extra["event"].set()
                    continue
                if self._rotation_due(now):
                    self._finish_file()
                    self._open_file()
                reason = self._room_for(item.nbytes)
                if reason is not None:
                    self._stop(reason, drain=False)
                    break
                self._write_item(item)
        except BaseException as e:  # noqa: BLE001 - a write error: keep it for close() and refuse further writes
            self._error = e
            self._unsynced_tallies.clear()  # written since the last sync: maybe lost with the failed write
            self.stopped_reason = self.stopped_reason or f"write error: {e}"
        finally:
            with self._cond:
                self._closed = True
                for i in self._queue:
                    if i.kind == "sync":
                        i.extra["event"].set()
            try:
                self._finish_file()
            except BaseException as e:  # noqa: BLE001 - report the first failure only
                self._error = self._error or e
            self._sealers.shutdown(wait=True)


def install_signal_handlers(recorder: McapRecorder, signals=(signal.SIGTERM, signal.SIGINT)) -> dict:
    """SIGTERM/SIGINT close the log cleanly, then the program exits as it would have.

    The handler only flags the recorder (taking a lock here could deadlock on one the interrupted
    code holds); the writer thread drains and finishes the file, and the program's exit (SystemExit,
    or KeyboardInterrupt for SIGINT) runs the usual `with`/`finally` blocks, whose close() joins the
    writer. Returns the previous handlers, for signal.signal to restore.
    """
    previous: dict = {}

    def handler(signum, frame):
        recorder.request_stop(f"{signal.Signals(signum).name} received")
        prev = previous.get(signum)
        if callable(prev) and prev is not signal.default_int_handler:
            prev(signum, frame)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)

    for s in signals:
        previous[s] = signal.signal(s, handler)
    return previous
