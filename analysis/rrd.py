"""The analysis's rerun recording: per view the images, depth and mask; the merged cloud.

Images are JPEG-compressed in the recording (the log keeps them lossless) and
depth is halved in size, so a recording of a scan stays small.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from .stereo import Rectifier


class AnalysisRecording:
    def __init__(self, path: str | Path, rect: Rectifier):
        self.rec = rr.RecordingStream("phenorig_analysis")
        self.rec.save(str(path))
        self.rect = rect
        self.rec.log("plant", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log_view(self, index: int, pair, view: dict) -> None:
        rec = self.rec
        rec.set_time("view", sequence=index)
        rec.set_time("turntable_angle_deg", sequence=int(round(np.degrees(pair.turntable_angle_rad))))
        rec.log("images/left", rr.Image(pair.left).compress(jpeg_quality=90))
        rec.log("images/right", rr.Image(pair.right).compress(jpeg_quality=90))
        rec.log("images/left_rectified", rr.Image(view["left"]).compress(jpeg_quality=90))
        disp = view["disparity"][::2, ::2]
        fb = self.rect.focal_px * self.rect.baseline_m
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(np.isfinite(disp) & (disp > 0), fb / disp, 0).astype(np.float32)
        rec.log("images/depth", rr.DepthImage(depth, meter=1.0))
        rec.log("images/plant_mask", rr.SegmentationImage(view["mask"][::2, ::2].astype(np.uint8)))
        rec.log("plant/view_points", rr.Points3D(view["points"], colors=view["colors"], radii=0.001))

    def log_cloud(self, points: np.ndarray, colors: np.ndarray) -> None:
        self.rec.log("plant/merged", rr.Points3D(points, colors=colors, radii=0.0012), static=True)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
