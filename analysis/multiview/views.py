"""The views of a multiview log: each distinct camera pose once, with its plant mask.

A ROMI import pairs consecutive views, so every view but the first and last is the right image of one pair
and the left of the next; a view is taken once per pose.
"""

from __future__ import annotations

import numpy as np

from ..logread import LogError
from ..segment_cli import METHODS, segment_rgb
from .carve import View


def read_views(reader, info, segmenter: str = "hsv_thin", keep_images: bool = False):
    """(views, their RGB images at half size if ``keep_images`` (for the recording), the number of pairs read),
    in log order."""
    if segmenter not in METHODS:
        raise LogError(f"multiview.segmenter: unknown method '{segmenter}' (known: {', '.join(METHODS)})")
    calib = info.calibration
    views: list[View] = []
    images: list[np.ndarray] = []
    poses: list[np.ndarray] = []
    n = 0
    for pair in reader.pairs(truth=False):
        n += 1
        for side, cam in (("left", calib.left), ("right", calib.right)):
            pose = pair.record.get(f"world_from_{side}")
            if pose is None:
                raise LogError(f"{reader.path}: pair {pair.sequence} has no world_from_{side} pose; a multiview "
                               "analysis places every view by its own pose (phenorig import --romi records them)")
            pose = np.reshape(np.asarray(pose, float), (4, 4))
            if any(np.allclose(pose, p, atol=1e-9) for p in poses):
                continue
            rgb = getattr(pair, side)
            poses.append(pose)
            views.append(View(segment_rgb(rgb, segmenter), np.asarray(cam.K, float), np.asarray(cam.D, float), pose))
            if keep_images:
                images.append(np.ascontiguousarray(rgb[::2, ::2]))
    return views, images, n
