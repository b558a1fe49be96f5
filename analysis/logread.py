"""Stream stereo pairs out of an MCAP log without loading it whole.

Images and their `/rig/pair` record share the MCAP sequence number (the
session's pair number, see protocol/topics.py); a pair is yielded when its record arrives and its images are
freed at once, so memory stays at a few pairs whatever the log's size.

Pairs are read only from chunks that pass their CRC check. Before the first pair the whole log is
checked (analysis/logdamage.py); a damaged log is a LogDamaged error naming the lost pairs unless
the reader was made with `allow_damaged`, and then its intact chunks are read, in log-time order.
"""

from __future__ import annotations

import heapq
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from mcap.reader import make_reader
from mcap.records import Message

from protocol import images, topics
from protocol.calibration import CalibrationError, StereoCalibration
from protocol.errors import UserError
from protocol.mcapscan import NotMcapError, read_chunk

from .logdamage import LogDamage, check_log


class LogError(UserError, RuntimeError):
    """A log that cannot be read or lacks what analysis needs; the message names the file."""


class LogDamaged(LogError):
    """A log with damaged chunks, read without `allow_damaged`; the message names the lost pairs."""


@dataclass
class StereoPair:
    sequence: int  # the session's pair number (MCAP sequence), unique in the log
    view: int
    turntable_angle_rad: float
    left: np.ndarray  # HxWx3 uint8 RGB
    right: np.ndarray
    truth: dict = field(default_factory=dict)  # sim only: left_labels, left_depth, ...
    record: dict = field(default_factory=dict)  # the pair's whole /rig/pair record (distance, poses, ...)

    @property
    def synchronised(self) -> bool:
        """Both frames exposed by one trigger edge (False: free cameras paired by arrival time)."""
        return "sync" not in self.record


@dataclass
class LogInfo:
    calibration: StereoCalibration
    session: dict[str, str]
    sim_truth: dict | None


def _decode(schema, channel, message):
    if channel.message_encoding == "json":
        return json.loads(message.data)
    if channel.message_encoding == "protobuf" and schema is not None:
        if schema.name == "foxglove.RawImage":
            msg = images.RawImage()
            msg.ParseFromString(message.data)
            return images.decode_raw_image(msg)
        if schema.name == "foxglove.CompressedImage":
            msg = images.CompressedImage()
            msg.ParseFromString(message.data)
            return images.decode_compressed_image(msg)
    return None


class LogReader:
    """Read one phenorig log; every failure becomes a LogError naming the file."""

    IMAGE_TOPICS = {topics.image_topic(c): (c, None) for c in ("left", "right")}
    TRUTH_TOPICS = {
        **{topics.sim_depth_topic(c): (c, "depth") for c in ("left", "right")},
        **{topics.sim_labels_topic(c): (c, "labels") for c in ("left", "right")},
    }

    def __init__(self, path: str | Path, allow_damaged: bool = False):
        self.path = Path(path)
        self.allow_damaged = allow_damaged
        self._damage: LogDamage | None = None
        if self.path.is_dir():
            raise LogError(f"{self.path}: is a folder, not a log file")
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such log file")

    def damage(self) -> LogDamage:
        """The log checked chunk by chunk (once per reader): its damage and the pairs it cost."""
        if self._damage is None:
            try:
                self._damage = check_log(self.path)
            except NotMcapError as e:
                why = str(e).removeprefix(f"{self.path}: ")
                raise LogError(f"{self.path}: not a readable MCAP log ({why})") from None
            except OSError as e:
                raise LogError(f"{self.path}: cannot read ({e.strerror})") from None
        return self._damage

    def check(self) -> LogDamage:
        """damage(), raising LogDamaged for a damaged log unless the reader allows it."""
        damage = self.damage()
        if damage.damaged and not self.allow_damaged:
            raise LogDamaged(damage.describe())
        return damage

    def _fail(self, e: Exception) -> LogError:
        if isinstance(e, LogError):
            return e
        what = str(e).splitlines()[0] if str(e) else type(e).__name__
        return LogError(f"{self.path}: not a readable MCAP log, it may be truncated or corrupt ({what})")

    def info(self) -> LogInfo:
        """Calibration, session and truth; from the intact records only once the log has been checked."""
        if self._damage is not None:
            d = self._damage
            data = d.attachments.get(topics.ATTACH_CALIBRATION)
            try:
                truth = json.loads(d.sim_truth) if d.sim_truth is not None else None
                return self._info(None if data is None else data.decode(), d.metadata.get(topics.META_SESSION, {}),
                                  truth)
            except ValueError as e:  # an intact record that is not the text or JSON it should be
                raise self._fail(e) from None
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                calib_text = None
                for att in reader.iter_attachments():
                    if att.name == topics.ATTACH_CALIBRATION:
                        calib_text = att.data.decode()
                session = {}
                for meta in reader.iter_metadata():
                    if meta.name == topics.META_SESSION:
                        session = dict(meta.metadata)
                truth = None
                for schema, channel, message in reader.iter_messages(topics=[topics.SIM_TRUTH]):
                    truth = json.loads(message.data)
        except Exception as e:  # the mcap library raises many types for one cause: a bad file
            raise self._fail(e) from None
        return self._info(calib_text, session, truth)

    def _info(self, calib_text: str | None, session: dict, truth: dict | None) -> LogInfo:
        if calib_text is None:
            raise LogError(f"{self.path}: the log has no {topics.ATTACH_CALIBRATION} attachment")
        try:
            calib = StereoCalibration.loads(calib_text, f"{self.path} ({topics.ATTACH_CALIBRATION})")
        except CalibrationError as e:
            raise LogError(str(e)) from None
        return LogInfo(calib, session, truth)

    def pairs(self, truth: bool = True) -> Iterator[StereoPair]:
        """Complete pairs in log order; ``truth=False`` reads the rig's topics only (what measurement may read),
        else each pair carries the simulator's images of its instant in ``truth``."""
        wanted = [*self.IMAGE_TOPICS, *(self.TRUTH_TOPICS if truth else ()), topics.PAIR]
        state = self.check().state
        pending: dict[int, dict] = {}
        try:
            for schema, channel, message in self._messages(state, wanted):
                seq = message.sequence
                if channel.topic == topics.PAIR:
                    record = json.loads(message.data)
                    parts = pending.pop(seq, {})
                    if record.get("dropped") or ("left", None) not in parts or ("right", None) not in parts:
                        continue
                    truth = {f"{c}_{k}": v for (c, k), v in parts.items() if k is not None}
                    yield StereoPair(seq, record.get("view", 0),
                                     float(record.get("turntable_angle_rad", 0.0)),
                                     parts[("left", None)], parts[("right", None)], truth, record)
                    continue
                cam, kind = self.IMAGE_TOPICS.get(channel.topic) or self.TRUTH_TOPICS[channel.topic]
                pending.setdefault(seq, {})[(cam, kind)] = _decode(schema, channel, message)
        except LogError:
            raise
        except Exception as e:
            raise self._fail(e) from None

    def records(self, topic: str) -> dict[int, dict]:
        """The JSON messages of one topic (``/rig/pair``, ``/sim/pair_truth``) from the intact chunks, by
        sequence."""
        state = self.check().state
        try:
            return {m.sequence: json.loads(m.data) for _, _, m in self._messages(state, [topic])}
        except LogError:
            raise
        except Exception as e:
            raise self._fail(e) from None

    def sim_images(self, sequences=None) -> Iterator[tuple[int, dict]]:
        """(sequence, {"left_labels": ..., "left_depth": ...}) of the simulator's per-pair images, for scoring
        only; ``sequences``: only those pairs."""
        wanted = set(sequences) if sequences is not None else None
        state = self.check().state
        pending: dict[int, dict] = {}
        try:
            for schema, channel, message in self._messages(state, [*self.TRUTH_TOPICS, topics.PAIR]):
                seq = message.sequence
                if channel.topic == topics.PAIR:
                    parts = pending.pop(seq, None)
                    if parts:
                        yield seq, parts
                    continue
                if wanted is not None and seq not in wanted:
                    continue
                cam, kind = self.TRUTH_TOPICS[channel.topic]
                pending.setdefault(seq, {})[f"{cam}_{kind}"] = _decode(schema, channel, message)
        except LogError:
            raise
        except Exception as e:
            raise self._fail(e) from None

    def _messages(self, state, wanted: list[str]):
        """(schema, channel, message) of the wanted topics from the intact chunks, in log-time order:
        a chunk's messages wait in a heap until no later chunk can hold an earlier one."""
        ids = {cid for cid, ch in state.channels.items() if ch.topic in wanted}
        chunks = sorted((c for c in state.chunks if c[3] & ids), key=lambda c: (c[1], c[0]))
        heap: list = []
        with open(self.path, "rb") as f:
            for offset, start_ns, _, _ in chunks:
                while heap and heap[0][0] <= start_ns:
                    yield self._entry(state, heapq.heappop(heap)[3])
                for k, rec in enumerate(read_chunk(f, offset)):
                    if isinstance(rec, Message) and rec.channel_id in ids:
                        heapq.heappush(heap, (rec.log_time, offset, k, rec))
            while heap:
                yield self._entry(state, heapq.heappop(heap)[3])

    @staticmethod
    def _entry(state, message: Message):
        channel = state.channels[message.channel_id]
        return state.schemas.get(channel.schema_id), channel, message
