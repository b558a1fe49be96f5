"""The stereo calibration file: one JSON format shared by the rig, the simulator and analysis.

Format (OpenCV conventions, metres)::

    {"image_size": [w, h],
     "left":  {"K": 3x3, "D": [k1, k2, p1, p2, k3]},
     "right": {"K": 3x3, "D": [...]},
     "R": 3x3, "T": [tx, ty, tz],          # X_right = R @ X_left + T
     "world_from_left": 4x4,               # optional: left optical frame -> world (z up)
     "camera_height_m": h}                 # optional: nadir rigs

For a turntable rig, "world" is the turntable frame at angle 0: origin at the
centre of the turntable top, z up along the rotation axis.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import UserError


class CalibrationError(UserError, ValueError):
    """A calibration file or object that cannot be used; the message names what is wrong."""


@dataclass(frozen=True)
class CameraIntrinsics:
    K: np.ndarray  # 3x3
    D: np.ndarray  # (5,) k1 k2 p1 p2 k3

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])


@dataclass(frozen=True)
class StereoCalibration:
    image_size: tuple[int, int]  # (width, height)
    left: CameraIntrinsics
    right: CameraIntrinsics
    R: np.ndarray  # 3x3, X_right = R @ X_left + T
    T: np.ndarray  # (3,) metres
    world_from_left: np.ndarray | None = None  # 4x4
    camera_height_m: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T))

    def to_dict(self) -> dict:
        d = {
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "left": {"K": self.left.K.tolist(), "D": self.left.D.tolist()},
            "right": {"K": self.right.K.tolist(), "D": self.right.D.tolist()},
            "R": self.R.tolist(),
            "T": self.T.tolist(),
        }
        if self.world_from_left is not None:
            d["world_from_left"] = self.world_from_left.tolist()
        if self.camera_height_m is not None:
            d["camera_height_m"] = float(self.camera_height_m)
        d.update(self.extra)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json() + "\n", encoding="utf-8")

    @classmethod
    def from_dict(cls, d: dict, source: str = "calibration") -> "StereoCalibration":
        def fail(msg: str) -> CalibrationError:
            return CalibrationError(f"{source}: {msg}")

        if not isinstance(d, dict):
            raise fail("top level must be a JSON object")
        for key in ("image_size", "left", "right", "R", "T"):
            if key not in d:
                raise fail(f"missing field '{key}'")
        size = _matrix(d["image_size"], (2,), "image_size", fail)
        if np.any(size <= 0) or np.any(size != np.round(size)):
            raise fail(f"image_size must be two positive integers, got {d['image_size']}")
        cams = []
        for side in ("left", "right"):
            c = d[side]
            if not isinstance(c, dict) or "K" not in c or "D" not in c:
                raise fail(f"'{side}' must have 'K' and 'D'")
            K = _matrix(c["K"], (3, 3), f"{side}.K", fail)
            if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-9 or np.any(K[2, :2] != 0):
                raise fail(f"{side}.K is not a camera matrix (fx, fy > 0, last row [0, 0, 1])")
            D = np.asarray(c["D"], dtype=float).ravel() if isinstance(c["D"], list) else None
            if D is None or D.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(D)):
                raise fail(f"{side}.D must be a list of 4, 5, 8, 12 or 14 finite numbers")
            cams.append(CameraIntrinsics(K, D))
        R = _matrix(d["R"], (3, 3), "R", fail)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise fail("R is not a rotation matrix")
        T = _matrix(d["T"], (3,), "T", fail)
        if np.linalg.norm(T) == 0:
            raise fail("T is zero: the two cameras cannot share a centre")
        wfl = None
        if d.get("world_from_left") is not None:
            wfl = _matrix(d["world_from_left"], (4, 4), "world_from_left", fail)
            if not np.allclose(wfl[3], [0, 0, 0, 1]) or not np.allclose(wfl[:3, :3] @ wfl[:3, :3].T, np.eye(3), atol=1e-6):
                raise fail("world_from_left is not a rigid 4x4 transform")
        h = d.get("camera_height_m")
        if h is not None and (not isinstance(h, (int, float)) or not math.isfinite(h) or h <= 0):
            raise fail("camera_height_m must be a positive number")
        known = {"image_size", "left", "right", "R", "T", "world_from_left", "camera_height_m"}
        extra = {k: v for k, v in d.items() if k not in known}
        return cls((int(size[0]), int(size[1])), cams[0], cams[1], R, T, wfl, h, extra)

    @classmethod
    def loads(cls, text: str, source: str = "calibration") -> "StereoCalibration":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise CalibrationError(f"{source}: not valid JSON ({e.msg} at line {e.lineno})") from None
        return cls.from_dict(d, source)

    @classmethod
    def load(cls, path: str | Path) -> "StereoCalibration":
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise CalibrationError(f"{path}: cannot read ({e.strerror})") from None
        except UnicodeDecodeError as e:
            raise CalibrationError(f"{path}: not UTF-8 text (byte {e.start} is {e.object[e.start]:#04x})") from None
        return cls.loads(text, str(path))


def _matrix(value, shape, name, fail) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise fail(f"{name} must be numbers") from None
    if a.shape != shape:
        raise fail(f"{name} must have shape {list(shape)}, got {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise fail(f"{name} has a non-finite value")
    return a
