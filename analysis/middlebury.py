"""The Middlebury v2 stereo scenes (cones, teddy, tsukuba, venus) and their bad-pixel score.

The files sit in ``SHARED_DATA/middlebury/<scene>/`` (see the README there):
the left (reference) and right images, the left ground truth as 8-bit gray
levels (disparity = level / scale; level 0 = unknown, excluded) and the v2
evaluation masks (``nonocc.png``: 255 = non-occluded pixel with ground truth).

The score is Middlebury's "bad 1.0" over the non-occluded mask, counted
*densely*: a pixel the matcher left without a disparity (NaN) counts as bad,
so a method cannot win by leaving hard pixels empty.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from protocol.errors import UserError

# scene -> (left, right, left ground truth, gray levels per pixel of disparity, Middlebury eval range)
SCENES: dict[str, tuple[str, str, str, int, int]] = {
    "cones": ("im2.png", "im6.png", "disp2.png", 4, 60),
    "teddy": ("im2.png", "im6.png", "disp2.png", 4, 60),
    "tsukuba": ("im3.png", "im4.png", "disp3.pgm", 16, 16),
    "venus": ("im2.png", "im6.png", "disp2.pgm", 8, 20),
}


class MiddleburyError(UserError):
    """A scene folder that is missing or incomplete."""


@dataclass
class Scene:
    name: str
    left: np.ndarray  # HxWx3 uint8, BGR (as OpenCV reads it)
    right: np.ndarray
    gt: np.ndarray  # HxW float32 disparity of the left view in pixels, NaN = unknown
    nonocc: np.ndarray  # HxW bool: evaluated pixels (non-occluded, with ground truth)
    max_disparity: int  # Middlebury's evaluation range is 0 .. max_disparity - 1

    @property
    def num_disparities(self) -> int:
        """The smallest multiple of 16 covering the scene's evaluation range."""
        return int(np.ceil(self.max_disparity / 16.0)) * 16


def _read(path: Path, flags: int) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise MiddleburyError(f"{path}: missing or not an image")
    return img


def load_scene(root: str | Path, name: str) -> Scene:
    """One scene from the ``middlebury`` folder ``root``."""
    if name not in SCENES:
        raise MiddleburyError(f"unknown Middlebury scene {name!r} (known: {', '.join(SCENES)})")
    left_name, right_name, gt_name, scale, max_d = SCENES[name]
    folder = Path(root) / name
    left = _read(folder / left_name, cv2.IMREAD_COLOR)
    right = _read(folder / right_name, cv2.IMREAD_COLOR)
    levels = _read(folder / gt_name, cv2.IMREAD_GRAYSCALE)
    nonocc = _read(folder / "nonocc.png", cv2.IMREAD_GRAYSCALE) == 255
    gt = levels.astype(np.float32) / scale
    gt[levels == 0] = np.nan
    return Scene(name, left, right, gt, nonocc & (levels > 0), max_d)


def evaluate(disparity: np.ndarray, scene: Scene, threshold_px: float = 1.0) -> dict:
    """Bad-pixel rate (percent, dense: NaN counts as bad) and density over the non-occluded mask."""
    if disparity.shape != scene.gt.shape:
        raise ValueError(f"disparity is {disparity.shape[1]}x{disparity.shape[0]}, "
                         f"the scene is {scene.gt.shape[1]}x{scene.gt.shape[0]}")
    m = scene.nonocc
    d, g = disparity[m], scene.gt[m]
    valid = np.isfinite(d)
    bad = ~valid | (np.abs(np.where(valid, d, 0.0) - g) > threshold_px)
    good_valid = valid & ~bad
    return {
        "bad_dense_percent": 100.0 * float(bad.mean()),
        "bad_valid_percent": 100.0 * float(1.0 - good_valid.sum() / max(1, valid.sum())),  # among matched pixels only
        "density": float(valid.mean()),  # fraction of evaluated pixels that have a disparity
        "evaluated_pixels": int(m.sum()),
    }


# Right-view ground truth, where the folder has it: used to tune the matcher without touching the scored left views.
RIGHT_GT = {"cones": "disp6.png", "teddy": "disp6.png", "venus": "disp6.pgm"}


def load_right_view(root: str | Path, name: str) -> Scene:
    """The scene seen from its right camera, mirrored so that it is again a left-reference problem.

    Left image = mirrored right image, right image = mirrored left image, GT = mirrored right-view
    GT. There is no published mask for this view: a pixel counts as non-occluded when the left-view
    GT at its match agrees within 1 px (the usual cross-check of the two GT maps).
    """
    if name not in RIGHT_GT:
        raise MiddleburyError(f"scene {name!r} has no right-view ground truth (have: {', '.join(RIGHT_GT)})")
    left_view = load_scene(root, name)
    scale = SCENES[name][3]
    levels = _read(Path(root) / name / RIGHT_GT[name], cv2.IMREAD_GRAYSCALE)
    gt_r = levels.astype(np.float32) / scale
    gt_r[levels == 0] = np.nan
    w = gt_r.shape[1]
    xl = np.rint(np.arange(w)[None, :] + np.nan_to_num(gt_r)).astype(int)
    inside = (xl < w) & (levels > 0)
    gl = np.take_along_axis(left_view.gt, np.clip(xl, 0, w - 1), axis=1)
    nonocc = inside & np.isfinite(gl) & (np.abs(gl - gt_r) <= 1.0)
    return Scene(name + "_right", left_view.right[:, ::-1].copy(), left_view.left[:, ::-1].copy(),
                 gt_r[:, ::-1].copy(), nonocc[:, ::-1].copy(), left_view.max_disparity)
