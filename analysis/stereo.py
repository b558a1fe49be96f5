"""Rectification and disparity (OpenCV StereoSGBM) for calibrated stereo pairs.

``sgbm_disparity`` is the bare SGBM call; analysis/disparity/ builds the
project's one matcher on top (left-right check, hole filling, edge-aware
clean-up; its ``method="bare"`` is this call alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from protocol.calibration import StereoCalibration
from protocol.errors import UserError


class ImageSizeError(UserError, ValueError):
    """Images whose size does not match the calibration or each other."""


@dataclass
class Rectifier:
    """Undistort-and-rectify maps of one calibration, built once and reused for every pair."""

    calib: StereoCalibration
    maps: tuple
    R1: np.ndarray  # rectified-left from left-camera rotation
    P1: np.ndarray
    Q: np.ndarray  # disparity-to-depth matrix of cv2.stereoRectify

    @classmethod
    def from_calibration(cls, calib: StereoCalibration) -> "Rectifier":
        size = tuple(calib.image_size)
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            calib.left.K, calib.left.D, calib.right.K, calib.right.D, size, calib.R, calib.T.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        maps = (
            cv2.initUndistortRectifyMap(calib.left.K, calib.left.D, R1, P1, size, cv2.CV_16SC2),
            cv2.initUndistortRectifyMap(calib.right.K, calib.right.D, R2, P2, size, cv2.CV_16SC2),
        )
        return cls(calib, maps, R1, P1, Q)

    @property
    def focal_px(self) -> float:
        return float(self.P1[0, 0])

    @property
    def baseline_m(self) -> float:
        return float(1.0 / abs(self.Q[3, 2]))

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, h = self.calib.image_size
        for name, img in (("left", left), ("right", right)):
            if img.shape[1] != w or img.shape[0] != h:
                raise ImageSizeError(f"{name} image is {img.shape[1]}x{img.shape[0]}, the calibration is for {w}x{h}")
        (l1, l2), (r1, r2) = self.maps
        return (cv2.remap(left, l1, l2, cv2.INTER_LINEAR), cv2.remap(right, r1, r2, cv2.INTER_LINEAR))

    def rectify_left_labels(self, labels: np.ndarray) -> np.ndarray:
        """Per-pixel labels of the left camera (e.g. the simulator's) in the rectified frame; nearest
        neighbour, since label values must not blend."""
        (m1, m2), _ = self.maps
        return cv2.remap(labels, m1, m2, cv2.INTER_NEAREST)

    def world_from_rectified(self) -> np.ndarray:
        """4x4: rectified-left frame -> world (needs the calibration's world_from_left)."""
        T = np.eye(4)
        T[:3, :3] = self.R1.T  # rectified -> left camera
        wfl = self.calib.world_from_left if self.calib.world_from_left is not None else np.eye(4)
        return wfl @ T

    def disparity_range(self, depth_min_m: float, depth_max_m: float) -> tuple[int, int]:
        """(min_disparity, num_disparities) covering the depth range, num a multiple of 16."""
        fb = self.focal_px * self.baseline_m
        d_hi = fb / depth_min_m
        d_lo = fb / depth_max_m
        lo = max(0, int(math.floor(d_lo)))
        num = max(16, int(math.ceil((d_hi - lo) / 16.0)) * 16)
        return lo, num


@dataclass
class SgbmParams:
    min_disparity: int = 0
    num_disparities: int = 128
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1  # OpenCV's built-in left-right check (px), always on: values below 1 act as 1
    mode: int = cv2.STEREO_SGBM_MODE_SGBM_3WAY
    p1: int = 8  # smoothness penalties, multiplied by channels * block_size**2
    p2: int = 32


def sgbm_disparity(left: np.ndarray, right: np.ndarray, p: SgbmParams) -> np.ndarray:
    """Disparity of a rectified pair in pixels, float32, NaN where invalid."""
    if left.shape != right.shape:
        raise ImageSizeError(f"left image is {left.shape[1]}x{left.shape[0]}, right is {right.shape[1]}x{right.shape[0]}")
    channels = 1 if left.ndim == 2 else left.shape[2]
    bs = p.block_size
    matcher = cv2.StereoSGBM_create(
        minDisparity=p.min_disparity, numDisparities=p.num_disparities, blockSize=bs,
        P1=p.p1 * channels * bs * bs, P2=p.p2 * channels * bs * bs, disp12MaxDiff=p.disp12_max_diff,
        uniquenessRatio=p.uniqueness_ratio, speckleWindowSize=p.speckle_window, speckleRange=p.speckle_range,
        mode=p.mode)
    raw = matcher.compute(left, right)
    disp = raw.astype(np.float32) / 16.0
    disp[raw < (p.min_disparity * 16)] = np.nan
    return disp
