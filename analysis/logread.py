"""Stream stereo pairs out of an MCAP log without loading it whole.

Images and their `/rig/pair` record share the MCAP sequence number (the
session's pair number, see protocol/topics.py); a pair is yielded when its record arrives and its images are
freed at once, so memory stays at a few pairs whatever the log's size.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from mcap.reader import make_reader

from protocol import images, topics
from protocol.errors import UserError
from protocol.calibration import CalibrationError, StereoCalibration


class LogError(UserError, RuntimeError):
    """A log that cannot be read or lacks what analysis needs; the message names the file."""


@dataclass
class StereoPair:
    sequence: int  # the session's pair number (MCAP sequence), unique in the log
    view: int
    turntable_angle_rad: float
    left: np.ndarray  # HxWx3 uint8 RGB
    right: np.ndarray
    truth: dict = field(default_factory=dict)  # sim only: left_labels, left_depth, ...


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

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such log file")

    def _fail(self, e: Exception) -> LogError:
        if isinstance(e, LogError):
            return e
        what = str(e).splitlines()[0] if str(e) else type(e).__name__
        return LogError(f"{self.path}: not a readable MCAP log, it may be truncated or corrupt ({what})")

    def info(self) -> LogInfo:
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
        pending: dict[int, dict] = {}
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=True):
                    seq = message.sequence
                    if channel.topic == topics.PAIR:
                        record = json.loads(message.data)
                        parts = pending.pop(seq, {})
                        if record.get("dropped") or ("left", None) not in parts or ("right", None) not in parts:
                            continue
                        truth = {f"{c}_{k}": v for (c, k), v in parts.items() if k is not None}
                        yield StereoPair(seq, record.get("view", 0),
                                         float(record.get("turntable_angle_rad", 0.0)),
                                         parts[("left", None)], parts[("right", None)], truth)
                        continue
                    cam, kind = self.IMAGE_TOPICS.get(channel.topic) or self.TRUTH_TOPICS[channel.topic]
                    pending.setdefault(seq, {})[(cam, kind)] = _decode(schema, channel, message)
        except LogError:
            raise
        except Exception as e:
            raise self._fail(e) from None

    def sim_images(self, sequences=None) -> Iterator[tuple[int, dict]]:
        """(sequence, {"left_labels": ..., "left_depth": ...}) of the simulator's per-pair images, for scoring
        only; ``sequences``: only those pairs."""
        wanted = set(sequences) if sequences is not None else None
        pending: dict[int, dict] = {}
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                for schema, channel, message in reader.iter_messages(topics=[*self.TRUTH_TOPICS, topics.PAIR],
                                                                     log_time_order=True):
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
