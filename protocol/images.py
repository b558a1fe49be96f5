"""Image and calibration messages (Foxglove Protobuf schemas) to and from numpy.

Shared by the recorder (device) and the log reader (analysis) so that both
agree byte for byte on encodings.
"""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp

# RawImage encodings we write, with dtype and channel count.
ENCODINGS = {
    "rgb8": (np.uint8, 3),
    "mono8": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "32FC1": (np.float32, 1),
    # Raw sensor mosaic as industrial cameras send it (BayerRG8: R at (0,0), G, G, B), one byte a
    # pixel: a third of rgb8's bytes, which is what lets a 2-core rig log two cameras at full rate.
    "bayer_rggb8": (np.uint8, 1),
}
BAYER_ENCODINGS = {"bayer_rggb8"}


class ImageDecodeError(ValueError):
    """An image message whose fields do not describe its data."""


def timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=int(ns) // 1_000_000_000, nanos=int(ns) % 1_000_000_000)


def timestamp_ns(ts: Timestamp) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def raw_image(image: np.ndarray, frame_id: str, stamp_ns: int, encoding: str | None = None) -> RawImage:
    """RGB uint8 HxWx3, mono HxW (uint8/uint16) or float32 HxW to a RawImage.

    A 2-D uint8 array is mono8 unless `encoding` names a Bayer mosaic ("bayer_rggb8").
    """
    image = np.ascontiguousarray(image)
    if encoding is not None and encoding in BAYER_ENCODINGS:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"a {encoding} image is HxW uint8, not shape {image.shape} dtype {image.dtype}")
    elif encoding is not None:
        raise ValueError(f"raw_image infers '{encoding}' from the array; only a Bayer encoding may be given")
    elif image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        encoding = "rgb8"
    elif image.ndim == 2 and image.dtype == np.uint8:
        encoding = "mono8"
    elif image.ndim == 2 and image.dtype == np.uint16:
        encoding = "mono16"
    elif image.ndim == 2 and image.dtype == np.float32:
        encoding = "32FC1"
    else:
        raise ValueError(f"no RawImage encoding for an array of shape {image.shape} and dtype {image.dtype}")
    h, w = image.shape[:2]
    return RawImage(
        timestamp=timestamp(stamp_ns),
        frame_id=frame_id,
        width=w,
        height=h,
        encoding=encoding,
        step=image.strides[0],
        data=image.tobytes(),
    )


def decode_raw_image(msg: RawImage, demosaic: bool = True) -> np.ndarray:
    """The message's pixels; Bayer mosaics come back demosaiced to RGB (the rest of the code's
    image type) unless demosaic=False, which returns the HxW mosaic as stored."""
    if msg.encoding not in ENCODINGS:
        raise ImageDecodeError(f"unsupported image encoding '{msg.encoding}'")
    dtype, channels = ENCODINGS[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    row = msg.width * channels * itemsize
    if msg.step < row or len(msg.data) != msg.step * msg.height or msg.width == 0 or msg.height == 0:
        raise ImageDecodeError(
            f"image {msg.width}x{msg.height} {msg.encoding} (step {msg.step}) does not match its {len(msg.data)} bytes"
        )
    a = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :row]
    a = a.view(dtype).reshape((msg.height, msg.width, channels) if channels > 1 else (msg.height, msg.width))
    if msg.encoding in BAYER_ENCODINGS and demosaic:
        return demosaic_rggb(a)
    return a


def bayer_mosaic(rgb: np.ndarray) -> np.ndarray:
    """HxWx3 RGB to the RGGB mosaic a BayerRG8 sensor would have seen (for the simulator and tests)."""
    m = np.empty(rgb.shape[:2], np.uint8)
    m[0::2, 0::2] = rgb[0::2, 0::2, 0]
    m[0::2, 1::2] = rgb[0::2, 1::2, 1]
    m[1::2, 0::2] = rgb[1::2, 0::2, 1]
    m[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return m


def rggb_half_rgb(mosaic: np.ndarray) -> np.ndarray:
    """A half-size RGB view of an RGGB mosaic, one pixel per 2x2 cell: cheap, for previews and statistics."""
    h, w = mosaic.shape[0] // 2 * 2, mosaic.shape[1] // 2 * 2
    m = mosaic[:h, :w]
    g = ((m[0::2, 1::2].astype(np.uint16) + m[1::2, 0::2]) // 2).astype(np.uint8)
    return np.dstack([m[0::2, 0::2], g, m[1::2, 1::2]])


def demosaic_rggb(mosaic: np.ndarray) -> np.ndarray:
    """RGGB mosaic to RGB (bilinear). OpenCV names Bayer codes from the second row, so an RGGB
    sensor is its COLOR_BayerBG2RGB (checked by tests/test_recorder.py on a flat colour)."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(mosaic), cv2.COLOR_BayerBG2RGB)


def png_image(image: np.ndarray, frame_id: str, stamp_ns: int) -> CompressedImage:
    """Lossless PNG CompressedImage (used for label maps, which compress well)."""
    import cv2

    src = image if image.ndim == 2 else image[:, :, ::-1]
    ok, buf = cv2.imencode(".png", src, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError("PNG encoding failed")
    return CompressedImage(timestamp=timestamp(stamp_ns), frame_id=frame_id, data=buf.tobytes(), format="png")


def decode_compressed_image(msg: CompressedImage) -> np.ndarray:
    import cv2

    a = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise ImageDecodeError(f"cannot decode {msg.format or 'compressed'} image data")
    return a if a.ndim == 2 else a[:, :, 2::-1] if a.shape[2] >= 3 else a


def camera_calibration(K: np.ndarray, D: np.ndarray, size: tuple[int, int], frame_id: str, stamp_ns: int,
                       R: np.ndarray | None = None, P: np.ndarray | None = None) -> CameraCalibration:
    """Foxglove CameraCalibration; R and P default to an unrectified camera (identity, [K|0])."""
    R = np.eye(3) if R is None else R
    P = np.hstack([K, np.zeros((3, 1))]) if P is None else P
    return CameraCalibration(
        timestamp=timestamp(stamp_ns), frame_id=frame_id, width=int(size[0]), height=int(size[1]),
        distortion_model="plumb_bob", D=[float(x) for x in D], K=[float(x) for x in np.ravel(K)],
        R=[float(x) for x in np.ravel(R)], P=[float(x) for x in np.ravel(P)],
    )


def turntable_transform(angle_rad: float, stamp_ns: int) -> FrameTransform:
    """world -> turntable: a rotation by angle about z.

    Translation and rotation are always present on the wire: protobuf leaves out a sub-message
    nobody set, and a reader (rerun) then takes the missing translation for null, not zero.
    """
    import math

    tf = FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id="world", child_frame_id="turntable")
    tf.translation.SetInParent()  # (0, 0, 0): the turntable turns about the world origin
    tf.rotation.SetInParent()
    tf.rotation.z = math.sin(angle_rad / 2)
    tf.rotation.w = math.cos(angle_rad / 2)
    return tf
