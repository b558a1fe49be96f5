"""`phenorig analyze`: one log in, traits out.

Per pair: rectify, SGBM disparity, colour segmentation, reprojection to 3D,
then into the plant's (turntable) frame using the pair's recorded turntable
angle. The merged cloud is filtered (voxel grid, statistical outliers), the
stem is separated from the leaves, leaves are clustered and triangulated, and
the traits are computed from that surface and cloud.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol import labels as L

from . import cloud, segment, traits
from .logread import LogError, LogReader, StereoPair
from .results import Result, truth_rows, write_truth_csv
from .stereo import Rectifier, SgbmParams, sgbm_disparity


@dataclass
class AnalysisSettings:
    # The plant stands within this radius of the turntable axis (m); sets the depth range searched.
    plant_radius_m: float = 0.25
    view_voxel_m: float = 0.001  # per-view thinning before the merge (keeps memory bounded)
    merge_voxel_m: float = 0.0015
    sor_neighbours: int = 50  # paper 001's statistical outlier removal
    sor_std_ratio: float = 1.0
    stem_radius_m: float = 0.012  # points this close to the stem axis are stem, not leaf
    leaf_cluster_tolerance_m: float = 0.005
    min_leaf_points: int = 300


def rz(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


class ViewProcessor:
    """Turns one stereo pair into plant points in the turntable frame."""

    def __init__(self, rect: Rectifier, settings: AnalysisSettings):
        self.rect = rect
        self.settings = settings
        wfr = rect.world_from_rectified()
        self.world_from_rect = wfr
        # Depth range: from the nearest the plant can come (horizontal distance to the axis less the
        # plant radius) to the farthest (straight-line distance to the axis base plus the radius).
        axis_dist = float(np.linalg.norm(wfr[:2, 3]))
        zmin = max(0.1, axis_dist - settings.plant_radius_m)
        zmax = float(np.linalg.norm(wfr[:3, 3])) + settings.plant_radius_m
        self.depth_range = (zmin, zmax)
        lo, num = rect.disparity_range(zmin, zmax)
        self.sgbm = SgbmParams(min_disparity=lo, num_disparities=num)

    def process(self, pair: StereoPair, timings: dict) -> dict:
        t = time.perf_counter()
        left, right = self.rect.rectify(pair.left, pair.right)
        t = _tick(timings, "rectify", t)
        disp = sgbm_disparity(left, right, self.sgbm)
        t = _tick(timings, "disparity", t)
        mask = segment.plant_mask(left)
        t = _tick(timings, "segment", t)
        pts, (rows, cols) = cloud.reproject(disp, self.rect.Q, mask)
        keep = cloud.depth_range_filter(pts, *self.depth_range)
        pts, rows, cols = pts[keep], rows[keep], cols[keep]
        to_plant = rz(-pair.turntable_angle_rad) @ self.world_from_rect
        pts = cloud.transform(pts, to_plant)
        colors = left[rows, cols]
        pts, colors = cloud.voxel_downsample(pts, self.settings.view_voxel_m, colors)
        _tick(timings, "reproject", t)
        return {"points": pts, "colors": colors, "left": left, "disparity": disp, "mask": mask}


def _tick(timings: dict, name: str, t0: float) -> float:
    t1 = time.perf_counter()
    timings.setdefault(name, []).append(t1 - t0)
    return t1


def split_stem(points: np.ndarray, settings: AnalysisSettings) -> np.ndarray:
    """Boolean mask of stem points: within stem_radius_m of the vertical axis through the plant's base."""
    z = points[:, 2]
    base = points[z <= np.quantile(z, 0.002) + 0.02]
    axis_xy = np.median(base[:, :2], axis=0)
    r = np.linalg.norm(points[:, :2] - axis_xy, axis=1)
    return r < settings.stem_radius_m


def compute_traits(points: np.ndarray, settings: AnalysisSettings, diagnostics: dict | None = None) -> list:
    """Traits of the merged, filtered plant cloud (turntable frame, z up)."""
    T = traits.Trait
    out = [
        T("plant", "plant_height", traits.plant_height(points), "m", "z extent of the merged cloud (5 extreme points cut at each end)"),
        T("plant", "convex_hull_volume", traits.convex_hull_volume(points), "m3", "convex hull of the merged cloud"),
    ]
    stem = split_stem(points, settings)
    leaf_pts = points[~stem]
    labels = cloud.euclidean_clusters(leaf_pts, settings.leaf_cluster_tolerance_m, min_size=settings.min_leaf_points)
    leaves = []
    for k in range(int(labels.max()) + 1 if labels.size else 0):
        try:
            leaves.append(traits.LeafSurface(leaf_pts[labels == k]))
        except ValueError:
            continue  # too few or degenerate points: not a leaf
    if diagnostics is not None:
        diagnostics["leaf_clusters"] = len(leaves)
        diagnostics["stem_points"] = int(stem.sum())
    method = "Delaunay surface of each leaf cluster (PCA plane, cubic fit)"
    out += [
        T("plant", "leaf_area", traits.leaf_area(leaves), "m2", method),
        T("plant", "mean_tilt_angle", traits.mean_tilt_angle(leaves), "deg", "area-weighted normals of " + method),
        T("plant", "leaf_count", float(len(leaves)), "1", "Euclidean clusters of non-stem points"),
    ]
    for i, leaf in enumerate(sorted(leaves, key=lambda s: -s.area)):
        out.append(T(f"plant/leaf_{i:02d}", "leaf_area", leaf.area, "m2", method))
        out.append(T(f"plant/leaf_{i:02d}", "mean_tilt_angle", leaf.tilt_deg, "deg", "area-weighted normals of " + method))
    return out


# What a log shows -> the module whose analyze_log(reader, info, out, rrd) -> Result handles it.
KINDS = {
    "turntable": "analysis.pipeline:analyze_turntable",  # paper 004: one plant, views merged by turntable angle
    "canopy": "analysis.canopy_analysis:analyze_log",  # paper 000: nadir pairs over a plot, traits per pair
    "row": "analysis.row_analysis:analyze_log",  # papers 001/002: side view along a row, traits per plant
    "seedling": "analysis.seedling_analysis:analyze_log",  # paper 003: seedlings from above, traits per plant/leaf
}
_SIM_SCENE_KIND = {"turntable": "turntable", "field": "row", "canopy": "canopy", "seedling": "seedling"}


def detect_kind(info) -> str:
    """The analysis a log needs, from its session config; a log without one (imported pairs) is a canopy."""
    import tomllib

    try:
        cfg = tomllib.loads(info.session.get("config", ""))
    except tomllib.TOMLDecodeError:
        cfg = {}
    if info.session.get("kind"):
        return info.session["kind"]
    cameras_sim = cfg.get("cameras", {}).get("backend") == "sim"
    if cameras_sim and "sim" in cfg:
        return _SIM_SCENE_KIND.get(cfg["sim"].get("scene", "turntable"), "turntable")
    if cameras_sim:
        return "turntable"
    return "turntable" if cfg.get("plan", {}).get("mode") == "turntable" else "canopy"


def analyze(log: str | Path, out: str | Path, settings: AnalysisSettings | None = None, rrd: bool = True,
            kind: str = "auto") -> Result:
    """Traits of one log into OUT (traits.csv, truth.csv where the log has simulator truth)."""
    import importlib

    reader = LogReader(log)
    info = reader.info()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    kind = detect_kind(info) if kind == "auto" else kind
    if kind not in KINDS:
        raise LogError(f"{reader.path}: unknown analysis kind '{kind}' (known: {', '.join(KINDS)})")
    if kind == "turntable":
        return analyze_turntable(reader, info, out, rrd=rrd, settings=settings)
    module, func = KINDS[kind].split(":")
    return getattr(importlib.import_module(module), func)(reader, info, out, rrd=rrd)


def analyze_turntable(reader: LogReader, info, out: Path, rrd: bool = True,
                      settings: AnalysisSettings | None = None) -> Result:
    settings = settings or AnalysisSettings()
    rect = Rectifier.from_calibration(info.calibration)
    proc = ViewProcessor(rect, settings)
    timings: dict = {}
    rec = None
    if rrd:
        from .rrd import AnalysisRecording

        rec = AnalysisRecording(out / "analysis.rrd", rect)
    parts, colors, diag = [], [], {"segmentation_accuracy": []}
    n = 0
    for pair in reader.pairs():
        view = proc.process(pair, timings)
        parts.append(view["points"])
        colors.append(view["colors"])
        if "left_labels" in pair.truth:
            diag["segmentation_accuracy"].append(_segmentation_accuracy(view["mask"], pair, rect))
        if rec:
            rec.log_view(n, pair, view)
        n += 1
    if n == 0:
        raise LogError(f"{reader.path}: the log has no complete stereo pairs")
    t = time.perf_counter()
    pts = np.concatenate(parts)
    cols = np.concatenate(colors)
    pts, cols = cloud.voxel_downsample(pts, settings.merge_voxel_m, cols)
    keep = cloud.statistical_outlier_mask(pts, settings.sor_neighbours, settings.sor_std_ratio)
    pts, cols = pts[keep], cols[keep]
    # Stereo mismatches survive the outlier filter as small islands; the plant is one connected
    # structure, so points outside the large clusters are dropped before any trait is computed.
    keep = cloud.euclidean_clusters(pts, settings.leaf_cluster_tolerance_m, min_size=settings.min_leaf_points) >= 0
    pts, cols = pts[keep], cols[keep]
    t = _tick(timings, "merge_filter", t)
    if len(pts) < settings.min_leaf_points:
        raise LogError(f"{reader.path}: no plant found in its {n} stereo pairs ({len(pts)} plant points after filtering)")
    measured = compute_traits(pts, settings, diag)
    _tick(timings, "traits", t)
    traits.write_traits_csv(out / "traits.csv", measured)
    cloud.write_ply(out / "cloud.ply", pts, cols)
    result = Result(measured, timings=timings, pairs=n, diagnostics=diag)
    if info.sim_truth is not None:
        result.truth_rows = truth_rows(measured, {"plant": info.sim_truth["traits"]})
        write_truth_csv(out / "truth.csv", result.truth_rows)
    if rec:
        rec.log_cloud(pts, cols)
        rec.close()
    return result


def _segmentation_accuracy(mask: np.ndarray, pair: StereoPair, rect: Rectifier) -> float:
    """Mask (rectified) against the simulator's labels warped into the rectified frame."""
    import cv2

    (m1, m2), _ = rect.maps
    truth = cv2.remap(pair.truth["left_labels"], m1, m2, cv2.INTER_NEAREST)
    return segment.accuracy(mask, L.is_plant(truth))


def main(args) -> int:
    """`phenorig analyze LOG --out DIR`"""
    res = analyze(args.log, args.out, rrd=not args.no_rrd, kind=getattr(args, "kind", "auto"))
    print(f"analysed {res.pairs} pairs of {args.log} -> {args.out}/traits.csv")
    return 0
