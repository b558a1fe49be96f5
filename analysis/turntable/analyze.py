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


from .. import cloud, evaluation, traits
from ..logread import LogError, LogReader
from ..results import Result, tick
from ..stereo import Rectifier
from .plant import compute_traits
from .settings import AnalysisSettings
from .views import ViewProcessor, dense_or_sparse, merge_views, pair_calibration, register_views


def analyze_log(reader: LogReader, info, out: Path, rrd: bool = True, settings: AnalysisSettings | None = None) -> Result:
    """Paper 004's path: every view into the turntable frame by its angle (or its own pose), ICP-refined, merged,
    filtered, traits. A log with neither the calibration's world_from_left nor per-view poses is refused before
    this (analysis.inputs)."""
    settings = settings or AnalysisSettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rect = Rectifier.from_calibration(info.calibration)
    proc = ViewProcessor(rect, settings)
    procs = {None: proc}  # stereo geometry (R, T) -> its processor: a pair with both poses has its own
    timings: dict = {}
    rec = None
    if rrd:
        from ..rrd import AnalysisRecording

        rec = AnalysisRecording(out / "analysis.rrd", rect)
    views, diag = [], {"segmentation_accuracy": []}
    n = 0
    for pair in reader.pairs(truth=False):
        calib = pair_calibration(info.calibration, pair.record)
        key = None if calib is info.calibration else (calib.R.tobytes(), calib.T.tobytes())
        if key not in procs:
            procs[key] = ViewProcessor(Rectifier.from_calibration(calib), settings)
        if n == 0:
            rect, proc = procs[key].rect, procs[key]
        view = procs[key].process(pair, timings)
        views.append({k: view[k] for k in ("points", "colors", "sequence", "pixels", "voxel", "mask")})
        if rec:
            rec.log_view(n, pair, view)
        n += 1
    if n == 0:
        raise LogError(f"{reader.path}: the log has no complete stereo pairs")
    settings = dense_or_sparse(settings, rect, proc, diag)
    t = time.perf_counter()
    if settings.icp and n > 1:
        corrections = register_views([v["points"] for v in views], settings, diag)
        for v, T in zip(views, corrections):
            v["points"] = cloud.transform(v["points"], T)
        t = tick(timings, "register", t)
    pts, cols, provenance = merge_views(views, settings)
    t = tick(timings, "merge_filter", t)
    if len(pts) < settings.min_leaf_points:
        raise LogError(f"{reader.path}: no plant found in its {n} stereo pairs ({len(pts)} plant points after filtering)")
    details: dict = {"views": views, "provenance": provenance}
    measured = compute_traits(pts, settings, diag, details)
    tick(timings, "traits", t)
    traits.write_traits_csv(out / "traits.csv", measured)
    cloud.write_ply(out / "cloud.ply", pts, cols)
    result = Result(measured, timings=timings, pairs=n, diagnostics=diag)
    if info.sim_truth is not None:
        result.truth_rows = evaluation.score_turntable(reader, info, rect, measured, details, out, diag)
    if rec:
        rec.log_cloud(pts, cols)
        rec.close()
    return result
