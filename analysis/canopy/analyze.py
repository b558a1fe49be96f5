"""`phenorig analyze` for nadir canopy logs (paper 000): traits per stereo pair, samples pair_0000, ...

Per pair, with nothing but the calibration known: rectify; find the disparity
range (a quarter-size SGBM pass over 0.3 .. 4 m, then the range its
disparities span, paper 000's "automatically adjusted" range); disparity at
full size; soil / plant segmentation (SVM, analysis/segment.py); reprojection;
ground plane by RANSAC on the soil points (normal within 20 deg of the optical
axis, 3 cm inliers, 1 cm voxels); heights above it; soil / leaf / spike
classes (ECOC, with the height feature); then the traits of analysis/canopy/geometry.py
over the footprint: height percentiles over the plant pixels, plant height
(highest point after outlier removal and clustering), spike-top height, a
2.5D mesh of the leaf pixels (5x5 median filtered depth) for leaf area, LAI and
the Delaunay mean tilt angle, and paper 000's local plane fits on square leaf
ROIs (without its Canny edge rule by default: CanopySettings.canny) for the
second mean tilt angle and the leaf angle distribution; LAI by
the gap fraction (counted on the SVM mask without its median filter, which
closes narrow soil gaps) and the leaf area of all leaves, hidden ones
included, from the gap-fraction profile over the first-hit heights
(canopy.leaf_area_from_gap_profile). The 3-class output separates leaf from
spike inside the SVM mask with a 3x3 median (the 5x5 one costs ~0.8 % of the
pixels in the soil gaps it fills).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


from .. import evaluation, traits
from ..perlog import PerLog
from ..results import Result
from ..stereo import Rectifier
from .pair import CanopyPairAnalyzer
from .settings import CanopySettings


class PairJob:
    """One worker's canopy analysis of a pair (analysis.pairpool): the traits, the diagnostics, the plant mask
    (packed, for scoring) and, for the rrd, the view's images and a quarter of its points; only what
    analyze_log keeps crosses back."""

    def __init__(self, calibration, settings: CanopySettings | None, rrd: bool):
        self.rect = Rectifier.from_calibration(calibration)
        self.analyzer = CanopyPairAnalyzer(self.rect, settings)
        self.rrd = rrd

    def __call__(self, pair, timings: dict) -> dict:
        res = self.analyzer.analyze(pair.left, pair.right, timings)
        diag = dict(res["diagnostics"])
        mask = evaluation.pack_mask(res["mask"]) if "skipped" not in diag and res.get("mask") is not None else None
        view = None
        if self.rrd:
            P = self.analyzer.points_map(res["disparity"])[::4, ::4]
            ok = np.isfinite(P[..., 2])
            view = {"left": res["left"], "disparity": res["disparity"], "mask": res["mask"], "points": P[ok],
                    "colors": res["left"][::4, ::4][ok]}
        return {"traits": res["traits"], "diagnostics": diag, "view": view, "mask": mask}


def analyze_log(reader, info, out: Path, rrd: bool = True, settings: CanopySettings | None = None,
                workers: int | None = None) -> Result:
    """Traits per pair of a canopy log into out/traits.csv (and truth.csv for simulated logs); the pairs are
    analysed on ``workers`` processes (default: every core; analysis.pairpool)."""
    measured, diags, evidence = [], [], []
    with PerLog(reader, info, out, rrd) as run:
        for n, pair, res in run.analysed(PairJob, (info.calibration, settings, rrd), workers):
            sample = f"pair_{n:04d}"
            for name, (value, unit, method) in res["traits"].items():
                if np.isfinite(value):  # a trait that cannot be measured on this pair (no ROI, no spike) is left out
                    measured.append(traits.Trait(sample, name, float(value), unit, method))
            diag = dict(res["diagnostics"], sample=sample, sequence=pair.sequence)
            if "skipped" in diag:
                run.skip(sample, diag["skipped"])
            diags.append(diag)
            if info.sim_truth is not None:  # what the scoring step needs; kept only when there is truth to score
                evidence.append({"sample": sample, "sequence": pair.sequence, "mask": res["mask"]})
            run.log_view(n, pair, res["view"])

        def score():
            return evaluation.score_canopy(reader, info, run.rect, measured, evidence, Path(out), diags)

        return run.finish(measured, {"pairs": diags}, score if info.sim_truth is not None else None)
