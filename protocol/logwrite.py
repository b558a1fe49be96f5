"""Write a phenorig MCAP log in one thread: the same layout as the rig's recorder, for offline producers.

device/acquisition/recorder.py is the rig's writer (a queue, a writer thread, crash safety, rotation); a tool
that makes a log from files it already has (``phenorig import``, tests, converters) needs none of
that, only the same bytes: the same schemas (Foxglove Protobuf for images and calibration, JSON
Schema from protocol/topics.py for rig records), one channel per topic, LZ4 chunks, the session
metadata and the ``calibration.json`` attachment. analysis.logread.LogReader and `phenorig info`
read both alike.

A log is written to a hidden temporary file beside NAME and renamed to NAME only by a clean
``close()``, so a failed import never leaves a half log under the name asked for; NAME is checked
as every command's output is (protocol/outpath.py): never an input, never a folder, FIFO or device,
an existing file only with ``force``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from . import images, topics
from .calibration import StereoCalibration
from .outpath import check_output, commit, temp_beside

MiB = 1024 * 1024


class LogWriter:
    """Synchronous MCAP log writer with phenorig's channel layout; use as a context manager."""

    def __init__(self, path: str | Path, chunk_size: int = 8 * MiB, compression: str = "lz4", *,
                 force: bool = False, inputs=()):
        self.path = Path(path)
        self._inputs, self._force = list(inputs), force
        self._target = check_output(self.path, inputs=self._inputs, force=force)
        self.partial = temp_beside(self._target)
        self._file = open(self.partial, "xb")  # noqa: SIM115 - closed in close()/abort()
        comp = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile="", library="phenorig")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def _channel(self, topic: str, json_schema: str | None = None, proto_class=None) -> int:
        if topic not in self._channels:
            if json_schema is not None:
                if json_schema not in self._schemas:
                    self._schemas[json_schema] = self._writer.register_schema(
                        name=json_schema, encoding=SchemaEncoding.JSONSchema, data=topics.schema_bytes(json_schema))
                schema_id, encoding = self._schemas[json_schema], MessageEncoding.JSON
            else:
                name = proto_class.DESCRIPTOR.full_name
                if name not in self._schemas:
                    self._schemas[name] = register_schema(self._writer, proto_class)
                schema_id, encoding = self._schemas[name], MessageEncoding.Protobuf
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding=encoding,
                                                                  schema_id=schema_id)
        return self._channels[topic]

    def _add(self, channel: int, topic: str, data: bytes, log_time_ns: int, sequence: int) -> None:
        self._writer.add_message(channel_id=channel, log_time=int(log_time_ns), publish_time=int(log_time_ns),
                                 data=data, sequence=int(sequence))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_json(self, topic: str, message: dict, log_time_ns: int, sequence: int = 0) -> None:
        """A rig record on a topic of protocol.topics.TOPIC_SCHEMAS."""
        channel = self._channel(topic, json_schema=topics.TOPIC_SCHEMAS[topic])
        self._add(channel, topic, topics.encode_json(message), log_time_ns, sequence)

    def write_protobuf(self, topic: str, message, log_time_ns: int, sequence: int = 0) -> None:
        self._add(self._channel(topic, proto_class=type(message)), topic, message.SerializeToString(),
                  log_time_ns, sequence)

    def write_image(self, camera: str, image: np.ndarray, stamp_ns: int, log_time_ns: int, sequence: int = 0,
                    encoding: str | None = None) -> None:
        """A camera image (RGB HxWx3 uint8, or mono; a raw mosaic with its Bayer ``encoding``) on
        /cam/<camera>/image as foxglove.RawImage."""
        frame_id = topics.CAMERA_FRAMES.get(camera, camera)
        self.write_protobuf(topics.image_topic(camera), images.raw_image(image, frame_id, stamp_ns, encoding),
                            log_time_ns, sequence)

    def write_calibration(self, calib: StereoCalibration, log_time_ns: int) -> None:
        """Per-camera CameraCalibration messages plus the full stereo file as the calibration.json attachment."""
        for name, cam in (("left", calib.left), ("right", calib.right)):
            msg = images.camera_calibration(cam.K, cam.D, calib.image_size, topics.CAMERA_FRAMES[name], log_time_ns)
            self.write_protobuf(topics.calibration_topic(name), msg, log_time_ns)
        self.attach(topics.ATTACH_CALIBRATION, calib.to_json().encode(), "application/json", log_time_ns)

    def attach(self, name: str, data: bytes, media_type: str, log_time_ns: int | None = None) -> None:
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=int(log_time_ns if log_time_ns is not None else now),
                                    name=name, media_type=media_type, data=bytes(data))

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def close(self) -> Path:
        """Finish the file, sync it and give it its name."""
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        commit(self.partial, self._target, inputs=self._inputs, force=self._force)
        return self.path

    def abort(self) -> None:
        """Drop the partial file (after an error); the name asked for is left as it was."""
        try:
            self._file.close()
        finally:
            self.partial.unlink(missing_ok=True)

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
