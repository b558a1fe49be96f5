"""The row's learned C-M-S detector: paper 002's keypoint heatmaps, run on the CPU through onnxruntime.

The network (``heatmap_train``) sees only the rectified left image, shrunk to a working width, and gives at
stride 4 a heatmap per keypoint and, at each collar, the vectors to that leaf's M and S. A leaf is a peak of
the collar heatmap (the highest in its 3x3 cells, at least ``threshold``); its M and S are where its vectors
point (the M and S heatmaps serve the training). The weights ship in ``models/cms_heatmap.onnx``; ``model``
names another file (a network trained for another rig's plants).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .keypoints import PairContext, Triplet

SHIPPED_MODEL = Path(__file__).with_name("models") / "cms_heatmap.onnx"
STRIDE = 4  # the network's output cell, in working pixels
VEC_SCALE = 16.0  # the M and S vectors come out in units of this many working pixels


@dataclass
class HeatmapSettings:
    """The learned detector's settings (``--set row.heatmap.NAME=VALUE``)."""

    model: str = ""  # an ONNX file of the network; empty: the one shipped with phenorig
    width: int = 640  # the rectified left image is shrunk to this width (the training's working width)
    threshold: float = 0.35  # a collar heatmap peak at least this high is a leaf (the one that maximises the
    # smaller of recall and precision on tuning seeds the network was not trained on)
    threads: int = 1  # onnxruntime's threads per analysis worker


class HeatmapKeypoints:
    """A ``keypoints.KeypointSource``: C-M-S triplets from the learned heatmaps of the left image alone."""

    method = "C-M-S keypoints detected by the learned heatmap network on the rectified left image (paper 002)"

    def __init__(self, settings: HeatmapSettings | None = None):
        self.s = settings or HeatmapSettings()
        self.path = Path(self.s.model) if self.s.model else SHIPPED_MODEL
        if not self.path.is_file():
            raise ValueError(f"row.heatmap.model: no such file: {self.path}")
        if importlib.util.find_spec("onnxruntime") is None:  # said before the workers start, with its extra
            raise ModuleNotFoundError("No module named 'onnxruntime'", name="onnxruntime")
        self._session = None

    def __getstate__(self):  # a session does not pickle: each analysis worker opens its own
        return {**self.__dict__, "_session": None}

    @property
    def session(self):
        if self._session is None:
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = max(1, self.s.threads)
            opts.inter_op_num_threads = 1
            try:
                self._session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
            except Exception as e:  # a corrupt or foreign file: say which
                raise ValueError(f"row.heatmap.model: {self.path} is not a usable ONNX network ({e})") from None
        return self._session

    def heatmaps(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(heatmaps 3xHxW, regressions 6xHxW, working pixels per image pixel) of an RGB or grey image."""
        scale = self.s.width / image.shape[1]
        small = cv2.resize(image, (self.s.width, round(image.shape[0] * scale)), interpolation=cv2.INTER_AREA)
        if small.ndim == 2:
            small = cv2.cvtColor(small, cv2.COLOR_GRAY2RGB)
        h, w = small.shape[:2]
        ph, pw = -h % 32, -w % 32  # the network halves the image five times
        x = np.pad(small, ((0, ph), (0, pw), (0, 0))).astype(np.float32).transpose(2, 0, 1)[None] / 255.0
        heat, reg = self.session.run(None, {"image": x})
        return heat[0, :, :(h + 3) // 4, :(w + 3) // 4], reg[0, :, :(h + 3) // 4, :(w + 3) // 4], scale

    def triplets(self, ctx: PairContext) -> list[Triplet]:
        heat, reg, scale = self.heatmaps(ctx.left_rectified)
        hc = heat[0]
        peak = (hc == cv2.dilate(hc, np.ones((3, 3), np.uint8))) & (hc >= self.s.threshold)
        out = []
        for i, j in zip(*np.nonzero(peak)):
            c = np.array([j + reg[0, i, j], i + reg[1, i, j]]) * STRIDE
            m, s = c + reg[2:4, i, j] * VEC_SCALE, c + reg[4:6, i, j] * VEC_SCALE
            out.append(Triplet(c / scale, m / scale, s / scale))
        return out
