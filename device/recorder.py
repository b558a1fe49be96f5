"""MCAP recorder: everything the rig sees goes into one log file.

Chunks are LZ4-compressed: on noisy camera frames zstd costs several times
the write speed for little space (see DESIGN platform notes), and LZ4 keeps
the images lossless. Every write is serialised by one lock so the capture
threads can hand messages over directly.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from protocol import images, topics
from protocol.calibration import StereoCalibration


class McapRecorder:
    """Write images, calibration, transforms and rig messages to an MCAP log."""

    def __init__(self, path: str | Path, chunk_size: int = 4 * 1024 * 1024):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.LZ4)
        self._writer.start(profile="", library="phenorig")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._lock = threading.Lock()
        self._closed = False
        self.counts: dict[str, int] = {}

    # -- channels ---------------------------------------------------------
    def _protobuf_channel(self, topic: str, message) -> int:
        if topic not in self._channels:
            name = type(message).DESCRIPTOR.full_name
            if name not in self._schemas:
                self._schemas[name] = register_schema(self._writer, type(message))
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=self._schemas[name])
        return self._channels[topic]

    def _json_channel(self, topic: str) -> int:
        if topic not in self._channels:
            name = topics.TOPIC_SCHEMAS[topic]
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(
                    name=name, encoding=SchemaEncoding.JSONSchema, data=topics.schema_bytes(name))
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.JSON, schema_id=self._schemas[name])
        return self._channels[topic]

    def _add(self, topic: str, channel: int, data: bytes, log_time_ns: int | None, sequence: int) -> None:
        t = time.monotonic_ns() if log_time_ns is None else int(log_time_ns)
        self._writer.add_message(channel_id=channel, log_time=t, publish_time=t, data=data, sequence=sequence)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    # -- writers ----------------------------------------------------------
    def write_protobuf(self, topic: str, message, log_time_ns: int | None = None, sequence: int = 0) -> None:
        with self._lock:
            self._check_open()
            self._add(topic, self._protobuf_channel(topic, message), message.SerializeToString(), log_time_ns, sequence)

    def write_json(self, topic: str, message: dict, log_time_ns: int | None = None, sequence: int = 0) -> None:
        with self._lock:
            self._check_open()
            self._add(topic, self._json_channel(topic), topics.encode_json(message), log_time_ns, sequence)

    def write_image(self, camera: str, image: np.ndarray, stamp_ns: int, log_time_ns: int | None = None,
                    sequence: int = 0) -> None:
        msg = images.raw_image(image, topics.CAMERA_FRAMES.get(camera, camera), stamp_ns)
        self.write_protobuf(topics.image_topic(camera), msg, log_time_ns, sequence)

    def write_calibration(self, calib: StereoCalibration, log_time_ns: int | None = None) -> None:
        """Per-camera CameraCalibration messages plus the full stereo file as an attachment."""
        for name, cam in (("left", calib.left), ("right", calib.right)):
            msg = images.camera_calibration(cam.K, cam.D, calib.image_size, topics.CAMERA_FRAMES[name],
                                            log_time_ns or time.monotonic_ns())
            self.write_protobuf(topics.calibration_topic(name), msg, log_time_ns)
        self.attach(topics.ATTACH_CALIBRATION, calib.to_json().encode(), "application/json")

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        with self._lock:
            self._check_open()
            now = time.time_ns()
            self._writer.add_attachment(create_time=now, log_time=time.monotonic_ns(), name=name,
                                        media_type=media_type, data=data)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    # -- lifecycle ----------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{self.path}: recorder already closed")

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.flush()
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
