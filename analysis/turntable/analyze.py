"""The turntable analysis (paper 004): one plant, its views merged by the turntable angle.

Per log: per pair, rectify, SGBM disparity, colour
segmentation, reprojection to 3D, then into the plant's (turntable) frame by
the pair's recorded turntable angle. Each view's pose is refined by ICP
against the others (register_views). The merged cloud is filtered (voxel
grid, statistical outliers, small islands), the stem is separated from the
leaves, non-stem points are clustered, clusters passing paper 004's leaf tests
are triangulated, and the traits are computed from those surfaces and the
cloud. The measurement reads the rig's topics only; with simulator truth in
the log, analysis.evaluation then matches the measured leaves to the true ones
and writes truth.csv (plant, leaf and internode traits).
"""

from __future__ import annotations

import time
from pathlib import Path

from .. import cloud, evaluation
from ..logread import LogError, LogReader
from ..perlog import PerLog
from ..results import Result, tick
from ..stereo import Rectifier
from .plant import compute_traits
from .settings import AnalysisSettings
from .views import ViewProcessor, dense_or_sparse, merge_views, pair_calibration, register_views


class ViewJob:
    """One worker's views (analysis.pairpool): a ViewProcessor per stereo geometry (a pair with both cameras'
    poses has its own), built on first use; what crosses back is the view and, for the rrd, its images."""

    def __init__(self, calibration, settings: AnalysisSettings, rrd: bool):
        self.calibration, self.settings, self.rrd = calibration, settings, rrd
        self.procs: dict = {}  # stereo geometry (R, T) -> its processor

    def processor(self, record: dict) -> ViewProcessor:
        calib = pair_calibration(self.calibration, record)
        key = None if calib is self.calibration else (calib.R.tobytes(), calib.T.tobytes())
        if key not in self.procs:
            self.procs[key] = ViewProcessor(Rectifier.from_calibration(calib), self.settings)
        return self.procs[key]

    def __call__(self, pair, timings: dict) -> dict:
        view = self.processor(pair.record).process(pair, timings)
        keep = KEPT + (("left", "disparity") if self.rrd else ())
        return {k: view[k] for k in keep}


KEPT = ("points", "colors", "sequence", "pixels", "voxel", "mask", "view_from_rect")


def analyze_log(reader: LogReader, info, out: Path, rrd: bool = True, settings: AnalysisSettings | None = None,
                workers: int | None = None) -> Result:
    """Paper 004's path: every view into the turntable frame by its angle (or its own pose), ICP-refined, merged,
    filtered, traits. The views are processed on ``workers`` processes (default: every core; analysis.pairpool).
    A log with neither the calibration's world_from_left nor per-view poses is refused before this
    (analysis.inputs)."""
    settings = settings or AnalysisSettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    views, diag = [], {"segmentation_accuracy": []}
    first = None
    with PerLog(reader, info, out, rrd) as run:
        for n, pair, view in run.analysed(ViewJob, (info.calibration, settings, rrd), workers):
            first = first or pair
            run.log_view(n, pair, view)
            views.append({k: view[k] for k in KEPT})
        n = run.pairs
        calib = pair_calibration(info.calibration, first.record)  # the first view's geometry
        rect = run.rect if calib is info.calibration else Rectifier.from_calibration(calib)
        settings = dense_or_sparse(settings, rect, views[0]["view_from_rect"], diag)
        t = time.perf_counter()
        if settings.icp and n > 1:
            corrections = register_views([v["points"] for v in views], settings, diag)
            for v, T in zip(views, corrections):
                v["points"] = cloud.transform(v["points"], T)
            t = tick(run.timings, "register", t)
        pts, cols, provenance = merge_views(views, settings)
        t = tick(run.timings, "merge_filter", t)
        if len(pts) < settings.min_leaf_points:
            raise LogError(f"{reader.path}: no plant found in its {n} stereo pairs ({len(pts)} plant points after "
                           "filtering)")
        details: dict = {"views": views, "provenance": provenance}
        measured = compute_traits(pts, settings, diag, details)
        tick(run.timings, "traits", t)
        cloud.write_ply(out / "cloud.ply", pts, cols)

        def score():
            return evaluation.score_turntable(reader, info, rect, measured, details, out, diag)

        result = run.finish(measured, diag, score if info.sim_truth is not None else None)
        if run.rec:
            run.rec.log_cloud(pts, cols)
    return result
