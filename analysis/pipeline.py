"""`phenorig analyze`: one log in, traits out.

Turntable logs (paper 004's path): per pair, rectify, SGBM disparity, colour
segmentation, reprojection to 3D, then into the plant's (turntable) frame by
the pair's recorded turntable angle. Each view's pose is refined by ICP
against the others (register_views). The merged cloud is filtered (voxel
grid, statistical outliers, small islands), the stem is separated from the
leaves, non-stem points are clustered, clusters passing paper 004's leaf tests
are triangulated, and the traits are computed from those surfaces and the
cloud. The measurement reads the rig's topics only; with simulator truth in
the log, analysis.evaluation then matches the measured leaves to the true ones
and writes truth.csv (plant, leaf and internode traits). Other kinds of log go
to their own module through KINDS.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from protocol.errors import UserError
from protocol.outpath import check_output

from . import cloud, evaluation, segment, traits
from .logdamage import DAMAGED_CSV, read_damaged
from .logread import LogDamaged, LogError, LogReader, StereoPair
from .results import Result
from .stereo import Rectifier, SgbmParams, sgbm_disparity


@dataclass
class AnalysisSettings:
    # The plant stands within this radius of the turntable axis (m); sets the depth range searched.
    plant_radius_m: float = 0.25
    view_voxel_m: float = 0.001  # per-view thinning before the merge (keeps memory bounded)
    merge_voxel_m: float = 0.0015
    sor_neighbours: int = 50  # paper 001's statistical outlier removal
    sor_std_ratio: float = 1.0
    # Points this close to the stem axis are stem, not leaf; None: measured (the stem's radius below the
    # first leaf plus 3 robust sigmas of its points' scatter).
    stem_radius_m: float | None = None
    leaf_cluster_tolerance_m: float = 0.005
    min_leaf_points: int = 300
    leaf_test: traits.LeafTest = traits.LeafTest()
    # Leaf outline at half the interior point density (see traits.LeafSurface): stereo scatter spreads
    # points beyond the true edge; the half-density contour of a blurred edge is the edge itself.
    leaf_edge_density: float = 0.5
    # Multi-view merge (paper 004): each view's turntable pose refined by ICP against the views before it,
    # then against all the others. 25 mm / 1000 iterations are the paper's.
    icp: bool = True
    icp_voxel_m: float = 0.003
    # correspondence distance per stage (m): paper 004's 25 mm first, then tighter towards the stereo noise
    icp_schedule_m: tuple = (0.025, 0.008, 0.003)
    icp_iterations: int = 1000
    icp_tolerance_m: float = 1e-5  # a round that moves the view by less (rms) ends the stage
    icp_passes: int = 2  # 1: each view against the ones before it; each further pass: against all the others
    icp_turntable_only: bool = True  # solve for the turntable's errors only: angle about z and axis shift
    # A correction must cut the view's alignment error (cloud.alignment_error, capped at the last stage's
    # distance) by this share, else the recorded pose stands: on exact poses ICP finds a slightly
    # better-fitting wrong pose (each view's stereo errors differ), a real pose error gives a large gain.
    icp_min_gain: float = 0.1
    icp_max_correction_deg: float = 10.0  # a larger correction is a failed registration: the pose is kept
    icp_max_correction_m: float = 0.03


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
        self.left_from_rect = np.eye(4)
        self.left_from_rect[:3, :3] = np.asarray(rect.R1).T
        self.world_from_rect = rect.world_from_rectified()
        self.depth_range, self.sgbm = self._search(self.world_from_rect)
        self.first_view_from_rect = None  # the first view's rectified frame in the turntable frame (sampling density)

    def _search(self, wfr: np.ndarray) -> tuple[tuple[float, float], SgbmParams]:
        """Depth range and SGBM search of a view whose rectified frame is at wfr in the turntable frame: from the
        nearest the plant can come (horizontal distance to the axis less the plant radius) to the farthest
        (straight-line distance to the axis base plus the radius)."""
        axis_dist = float(np.linalg.norm(wfr[:2, 3]))
        zmin = max(0.1, axis_dist - self.settings.plant_radius_m)
        zmax = float(np.linalg.norm(wfr[:3, 3])) + self.settings.plant_radius_m
        lo, num = self.rect.disparity_range(zmin, zmax)
        return (zmin, zmax), SgbmParams(min_disparity=lo, num_disparities=num)

    def process(self, pair: StereoPair, timings: dict) -> dict:
        """The view's plant points in the turntable frame: placed by the pair's own camera pose
        (``world_from_left`` of its record, the camera moved around the plant) where it has one, else by its
        turntable angle and the calibration's pose."""
        pose = pair.record.get("world_from_left")
        if pose is None:
            to_plant = rz(-pair.turntable_angle_rad) @ self.world_from_rect
            depth_range, sgbm = self.depth_range, self.sgbm
        else:
            to_plant = np.reshape(np.asarray(pose, float), (4, 4)) @ self.left_from_rect
            depth_range, sgbm = self._search(to_plant)
        if self.first_view_from_rect is None:
            self.first_view_from_rect = to_plant
        t = time.perf_counter()
        left, right = self.rect.rectify(pair.left, pair.right)
        t = _tick(timings, "rectify", t)
        disp = sgbm_disparity(left, right, sgbm)
        t = _tick(timings, "disparity", t)
        mask = segment.plant_mask(left)
        t = _tick(timings, "segment", t)
        pts, (rows, cols) = cloud.reproject(disp, self.rect.Q, mask)
        keep = cloud.depth_range_filter(pts, *depth_range)
        pts, rows, cols = pts[keep], rows[keep], cols[keep]
        pts_plant = cloud.transform(pts, to_plant)
        colors = left[rows, cols]
        voxel = cloud.voxel_index(pts_plant, self.settings.view_voxel_m) if len(pts_plant) else np.zeros(0, np.int64)
        view_pts, colors = cloud.voxel_downsample(pts_plant, self.settings.view_voxel_m, colors, inverse=voxel)
        _tick(timings, "reproject", t)
        # pixels and voxel: which pixel became which point, for scoring against simulator labels afterwards
        return {"points": view_pts, "colors": colors, "left": left, "disparity": disp, "mask": mask,
                "origin": to_plant[:3, 3].copy(), "sequence": pair.sequence,
                "pixels": (rows.astype(np.int32), cols.astype(np.int32)), "voxel": voxel.astype(np.int32)}


def _tick(timings: dict, name: str, t0: float) -> float:
    t1 = time.perf_counter()
    timings.setdefault(name, []).append(t1 - t0)
    return t1


def register_views(views: list[np.ndarray], settings: AnalysisSettings, diagnostics: dict | None = None) -> list[np.ndarray]:
    """Corrections (4x4, turntable frame) to each view's turntable pose, by ICP (paper 004's multi-view merge).

    The recorded angle places each view; a turntable that missed steps or an
    axis calibrated a few mm off leaves the views misaligned. View 0 is the
    reference. Pass 1 registers each view against the views before it
    (already corrected), each further pass each against all the others, which
    removes the order dependence of pass 1. Registration runs on a coarse voxel copy
    (``icp_voxel_m``), coarse to fine (``icp_schedule_m``). A correction larger
    than ``icp_max_correction_*``, found on fewer than 100 correspondences, or
    that cuts the alignment error by less than ``icp_min_gain`` is not taken:
    that view keeps its previous pose.
    """
    n = len(views)
    coarse = [cloud.voxel_downsample(v, settings.icp_voxel_m)[0] for v in views]
    T = [np.eye(4) for _ in range(n)]
    report = []

    def refine(k: int, others: list[int]) -> None:
        target = np.concatenate([cloud.transform(coarse[j], T[j]) for j in others])
        if len(target) < 100 or len(coarse[k]) < 100:
            return
        source = cloud.transform(coarse[k], T[k])
        tree, normals = cKDTree(target), cloud.target_normals_of(target)
        step = np.eye(4)
        for max_distance in settings.icp_schedule_m:  # coarse to fine: far partners only while far off
            step, info = cloud.icp(source, target, max_distance, settings.icp_iterations, initial=step,
                                   turntable=settings.icp_turntable_only, target_tree=tree,
                                   target_normals=normals, tolerance=settings.icp_tolerance_m)
        angle = math.degrees(math.acos(np.clip((np.trace(step[:3, :3]) - 1) / 2, -1.0, 1.0)))
        cap = settings.icp_schedule_m[-1]
        before = cloud.alignment_error(source, tree, cap)
        after = cloud.alignment_error(cloud.transform(source, step), tree, cap)
        ok = (info["pairs"] >= 100 and angle <= settings.icp_max_correction_deg
              and np.linalg.norm(step[:3, 3]) <= settings.icp_max_correction_m
              and after < (1 - settings.icp_min_gain) * before)
        if ok:
            T[k] = step @ T[k]
        report.append({"view": k, "accepted": bool(ok), "error_before_m": before, "error_after_m": after,
                       "angle_deg": angle, "shift_m": float(np.linalg.norm(step[:3, 3])),
                       "rms_m": info["rms"], "pairs": info["pairs"], "iterations": info["iterations"]})

    for k in range(1, n):
        refine(k, list(range(k)))
    for _ in range(settings.icp_passes - 1):
        for k in range(1, n):
            refine(k, [j for j in range(n) if j != k])
    if diagnostics is not None:
        diagnostics["icp"] = report
        diagnostics["icp_corrections"] = [t.tolist() for t in T]
    return T


def split_stem(points: np.ndarray, settings: AnalysisSettings) -> tuple[np.ndarray, float, float]:
    """Stem points: a mask (within a cut radius of the vertical axis through the plant's base), the cut radius,
    and the stem's own radius (median distance of its points from the axis; NaN if not measurable).

    The axis and, unless ``stem_radius_m`` is set, the radius come from the
    2 cm of stem above the base, below any leaf of an upright potted plant
    (paper 004's plants; seedlings with leaves at the soil need a shape-based split).
    """
    z = points[:, 2]
    z0 = np.quantile(z, 0.002)
    base = points[z <= z0 + 0.02]
    axis_xy = np.median(base[:, :2], axis=0)
    r = np.linalg.norm(points[:, :2] - axis_xy, axis=1)
    low = r[(z > z0 + 0.004) & (z < z0 + 0.024) & (r < 0.03)]
    stem_r = float(np.median(low)) if len(low) >= 20 else float("nan")
    radius = settings.stem_radius_m
    if radius is None:
        radius = 0.012 if len(low) < 20 else stem_r + 3 * 1.4826 * float(np.median(np.abs(low - stem_r)))
    return r < radius, float(radius), stem_r


def _stem_cut_length(vertices: np.ndarray, direction: np.ndarray, axis_xy, stem_radius: float,
                     cut_radius: float) -> float:
    """Length of leaf the stem split removed: from the stem's surface out to the cut, along the leaf's axis.

    Only for a leaf that reaches the cut (it joins the stem there); the piece
    runs horizontally (cut - stem radius), so along the leaf's main axis it is
    that over the axis' horizontal share (at least 0.5: a steep leaf's piece is
    not extrapolated beyond twice its horizontal run).
    """
    if not (np.isfinite(stem_radius) and np.isfinite(cut_radius)):
        return 0.0
    r_min = float(np.linalg.norm(vertices[:, :2] - axis_xy, axis=1).min())
    if r_min > cut_radius + 0.002:
        return 0.0
    return max(0.0, r_min - stem_radius) / max(float(np.linalg.norm(direction[:2])), 0.5)


def details_axis_xy(points: np.ndarray, settings: AnalysisSettings) -> np.ndarray:
    """(x, y) of the vertical stem axis through the plant's base (as split_stem finds it)."""
    z = points[:, 2]
    return np.median(points[z <= np.quantile(z, 0.002) + 0.02][:, :2], axis=0)


def leaf_clusters(points: np.ndarray, settings: AnalysisSettings, diagnostics: dict | None = None):
    """Leaves of the merged cloud: (leaf surfaces, their point indices), stem mask and stem radius.

    Non-stem points are split into Euclidean clusters; a cluster is a leaf if it
    passes paper 004's size, direction and position tests.
    """
    stem, cut_radius, stem_radius = split_stem(points, settings)
    idx = np.flatnonzero(~stem)
    leaf_pts = points[idx]
    labels = cloud.euclidean_clusters(leaf_pts, settings.leaf_cluster_tolerance_m, min_size=settings.min_leaf_points)
    base_z = float(np.quantile(points[:, 2], 0.002))
    height = traits.plant_height(points)
    leaves, members, rejected = [], [], []
    for k in range(int(labels.max()) + 1 if labels.size else 0):
        pts = leaf_pts[labels == k]
        test = traits.leaf_test(pts, base_z, height, settings.leaf_test)
        if not test["is_leaf"]:
            rejected.append(test)
            continue
        try:
            leaves.append(traits.LeafSurface(pts, edge_density=settings.leaf_edge_density))
        except ValueError:
            continue  # too few or degenerate points: not a leaf
        members.append(idx[labels == k])
    if diagnostics is not None:
        diagnostics["leaf_clusters"] = len(leaves)
        diagnostics["rejected_clusters"] = rejected
        diagnostics["stem_points"] = int(stem.sum())
        diagnostics["stem_radius_m"] = stem_radius
        diagnostics["stem_cut_radius_m"] = cut_radius
    return leaves, members, stem, stem_radius


def compute_traits(points: np.ndarray, settings: AnalysisSettings, diagnostics: dict | None = None,
                   details: dict | None = None) -> list:
    """Traits of the merged, filtered plant cloud (turntable frame, z up).

    ``details``, if given, receives the leaves, their point indices and the
    sample name of each (for scoring against truth, analysis.evaluation).
    """
    T = traits.Trait
    height = traits.plant_height(points)
    out = [
        T("plant", "plant_height", height, "m", "z extent of the merged cloud (5 extreme points cut at each end)"),
        T("plant", "plant_width", traits.plant_width(points), "m", "largest horizontal extent of the merged cloud"),
        T("plant", "convex_hull_volume", traits.convex_hull_volume(points), "m3", "convex hull of the merged cloud"),
    ]
    leaves, members, stem, stem_radius = leaf_clusters(points, settings, diagnostics)
    method = "Delaunay surface of each leaf cluster (PCA plane, cubic fit, half-density outline)"
    stem_z = points[stem, 2]
    stem_area = 2 * math.pi * stem_radius * float(np.ptp(stem_z)) if len(stem_z) and np.isfinite(stem_radius) else 0.0
    area = traits.leaf_area(leaves)
    out += [
        T("plant", "leaf_area", area, "m2", method),
        T("plant", "surface_area", area + stem_area, "m2",
          "leaf area plus the stem's skin (cylinder of the measured stem radius over the stem points' z extent)"),
        T("plant", "mean_tilt_angle", traits.mean_tilt_angle(leaves), "deg", "area-weighted normals of " + method),
        T("plant", "leaf_count", float(len(leaves)), "1",
          "Euclidean clusters of non-stem points passing paper 004's size, direction and position tests"),
    ]
    by_area = sorted(range(len(leaves)), key=lambda i: -leaves[i].area)
    names = {}
    obb = ("paper 004: extents along the leaf's first two eigenvectors (surface vertices); length plus the "
           "piece the stem split cut off between the stem surface and the cut")
    axis_xy = details_axis_xy(points, settings)
    cut_radius = diagnostics.get("stem_cut_radius_m", float("nan")) if diagnostics is not None else float("nan")
    for rank, i in enumerate(by_area):
        leaf, name = leaves[i], f"plant/leaf_{rank:02d}"
        names[i] = name
        length, width, axes = traits.obb_length_width(leaf.vertices, return_axes=True)
        length += _stem_cut_length(leaf.vertices, axes[:, 0], axis_xy, stem_radius, cut_radius)
        out.append(T(name, "leaf_area", leaf.area, "m2", method))
        out.append(T(name, "mean_tilt_angle", leaf.tilt_deg, "deg", "area-weighted normals of " + method))
        out.append(T(name, "leaf_length", length, "m", obb))
        out.append(T(name, "leaf_width", width, "m", obb))
    internodes = []
    if len(leaves) >= 2:
        axis = traits.principal_axis(points)
        centres = np.array([leaf.vertices.mean(axis=0) for leaf in leaves])
        dist, order = traits.internode_distances(centres, axis)
        for j, d in enumerate(dist):
            internodes.append((f"plant/centre_internode_{j:02d}", names[order[j]], names[order[j + 1]]))
            out.append(T(f"plant/centre_internode_{j:02d}", "internode_distance", float(d), "m",
                         f"paper 004 as published: leaf centres projected on the plant's principal axis, "
                         f"{names[order[j]]} to {names[order[j + 1]]}"))
        # The paper projects leaf centres, which ride up and down with each leaf's inclination and length;
        # the node is where the leaf meets the stem, so each leaf's base (its points nearest the stem axis)
        # is projected instead.
        bases = np.array([traits.leaf_base(leaf.vertices, details_axis_xy(points, settings)) for leaf in leaves])
        dist, order = traits.internode_distances(bases, axis)
        for j, d in enumerate(dist):
            internodes.append((f"plant/internode_{j:02d}", names[order[j]], names[order[j + 1]]))
            out.append(T(f"plant/internode_{j:02d}", "internode_distance", float(d), "m",
                         f"leaf bases (points nearest the stem axis) projected on the plant's principal axis (paper 004 "
                         f"projects leaf centres), {names[order[j]]} "
                         f"to {names[order[j + 1]]}"))
    if details is not None:
        details.update(leaves=leaves, members=members, names=names, internodes=internodes)
    return out


# What a log shows -> the module whose analyze_log(reader, info, out, rrd) -> Result handles it.
KINDS = {
    "turntable": "analysis.pipeline:analyze_turntable",  # paper 004: one plant, views merged by turntable angle
    "canopy": "analysis.canopy_analysis:analyze_log",  # paper 000: nadir pairs over a plot, traits per pair
    "row": "analysis.row.analyze:analyze_log",  # papers 001/002: side view along a row, traits per plant
    "seedling": "analysis.seedling_analysis:analyze_log",  # paper 003: seedlings from above, traits per plant/leaf
}
# Kinds a log can record that no analysis handles yet, and what to do with such a log instead
NOT_ANALYSED = {"multiview": "a camera moved around the plant (phenorig import --romi); `phenorig export` gives its "
                             "images and per-view poses"}
PAIR_PARALLEL_KINDS = ("canopy", "row", "seedling")  # their analyze_log takes workers=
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


def analyze(log: str | Path, out: str | Path, settings=None, rrd: bool = True, kind: str = "auto",
            workers: int | None = None, settings_values: dict | None = None, allow_damaged: bool = False) -> Result:
    """Traits of one log into OUT (traits.csv, truth.csv where the log has simulator truth, and the
    settings in force as settings.toml).

    ``settings``: the kind's settings dataclass; else built from ``settings_values`` ({kind: {name:
    value}}, analysis.settings) over the kind's defaults. ``workers``: processes for the kinds whose
    pairs are analysed one by one (canopy, row, seedling; analysis.pairpool), default every core; 1
    keeps everything in this process (batch's workers). A log with damaged chunks is a LogDamaged error
    naming the lost pairs, unless ``allow_damaged``: then its intact pairs are analysed and the lost ones
    listed in OUT/damaged.csv."""
    import importlib

    from . import inputs
    from . import settings as user_settings

    reader = LogReader(log, allow_damaged=allow_damaged)
    try:
        damage = reader.check()  # first: info() then comes from the intact records only
    except LogDamaged as e:
        raise LogDamaged(f"{e}; --allow-damaged analyses the intact pairs") from None
    info = reader.info()
    out = Path(out)
    kind = detect_kind(info) if kind == "auto" else kind
    if kind in NOT_ANALYSED:
        raise LogError(f"{reader.path}: no analysis of {kind} logs yet ({NOT_ANALYSED[kind]})")
    if kind not in KINDS:
        raise LogError(f"{reader.path}: unknown analysis kind '{kind}' (known: {', '.join(KINDS)})")
    if settings is None:
        settings = user_settings.build(kind, (settings_values or {}).get(kind))
    elif not isinstance(settings, user_settings.settings_class(kind)):
        raise TypeError(f"a {kind} analysis takes {user_settings.KINDS[kind]}, not {type(settings).__name__}")
    inputs.check(reader, info, kind)
    out.mkdir(parents=True, exist_ok=True)
    if damage.damaged:
        damage.write_csv(out)
    elif (out / DAMAGED_CSV).is_file():
        (out / DAMAGED_CSV).unlink()  # an earlier analysis's, of a log since mended
    (out / "settings.toml").write_text(user_settings.to_toml(kind, settings))
    if kind == "turntable":
        return analyze_turntable(reader, info, out, rrd=rrd, settings=settings)
    module, func = KINDS[kind].split(":")
    extra = {"workers": workers} if kind in PAIR_PARALLEL_KINDS else {}
    return getattr(importlib.import_module(module), func)(reader, info, out, rrd=rrd, settings=settings, **extra)


def analyze_turntable(reader: LogReader, info, out: Path, rrd: bool = True,
                      settings: AnalysisSettings | None = None) -> Result:
    """Paper 004's path: every view into the turntable frame by its angle, ICP-refined, merged, filtered, traits."""
    settings = settings or AnalysisSettings()
    if info.calibration.world_from_left is None:  # without it every view would be merged in its camera's frame
        raise LogError(f"{reader.path}: the calibration has no world_from_left: the turntable analysis needs the left "
                       f"camera's pose in the turntable frame (add \"world_from_left\", 4x4 metres, to "
                       f"calibration.json)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rect = Rectifier.from_calibration(info.calibration)
    proc = ViewProcessor(rect, settings)
    procs = {None: proc}  # stereo geometry (R, T) -> its processor: a pair with both poses has its own
    timings: dict = {}
    rec = None
    if rrd:
        from .rrd import AnalysisRecording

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
        t = _tick(timings, "register", t)
    pts, cols, provenance = merge_views(views, settings)
    t = _tick(timings, "merge_filter", t)
    if len(pts) < settings.min_leaf_points:
        raise LogError(f"{reader.path}: no plant found in its {n} stereo pairs ({len(pts)} plant points after filtering)")
    details: dict = {"views": views, "provenance": provenance}
    measured = compute_traits(pts, settings, diag, details)
    _tick(timings, "traits", t)
    traits.write_traits_csv(out / "traits.csv", measured)
    cloud.write_ply(out / "cloud.ply", pts, cols)
    result = Result(measured, timings=timings, pairs=n, diagnostics=diag)
    if info.sim_truth is not None:
        result.truth_rows = evaluation.score_turntable(reader, info, rect, measured, details, out, diag)
    if rec:
        rec.log_cloud(pts, cols)
        rec.close()
    return result


def pair_calibration(calib, record: dict):
    """The calibration of one pair: the log's, or, where the pair has both cameras' poses (one camera moved
    between the two shots), the log's with R and T from those poses."""
    wfl, wfr = record.get("world_from_left"), record.get("world_from_right")
    if wfl is None or wfr is None:
        return calib
    import dataclasses

    right_from_left = np.linalg.inv(np.reshape(np.asarray(wfr, float), (4, 4))) @ np.reshape(np.asarray(wfl, float),
                                                                                            (4, 4))
    return dataclasses.replace(calib, R=right_from_left[:3, :3].copy(), T=right_from_left[:3, 3].copy())


def dense_or_sparse(settings: AnalysisSettings, rect: Rectifier, proc: ViewProcessor, diag: dict) -> AnalysisSettings:
    """The settings for this rig's sampling density.

    The half-density outline assumes the merged cloud's density is even over
    a leaf. That holds when every view fills every merge voxel it sees: a pixel
    footprint at the turntable axis of at most half the merge voxel (the
    demo's 1280x1024 head: 0.63 mm for 1.5 mm voxels). With coarser pixels
    (640x512: 1.25 mm) a region seen by three views holds about three times
    the points of one seen once, and the rule would cut whole single-view
    regions; it is then off, and the stem split keeps the fixed 12 mm cut,
    because the sparser, noisier points near the stem bridge neighbouring
    leaves across the measured (narrower) cut.
    """
    import dataclasses

    wfr = proc.first_view_from_rect if proc.first_view_from_rect is not None else proc.world_from_rect
    footprint = float(np.linalg.norm(wfr[:2, 3])) / rect.focal_px
    dense = footprint <= settings.merge_voxel_m / 2
    diag["pixel_footprint_m"], diag["dense_sampling"] = footprint, dense
    if dense:
        return settings
    return dataclasses.replace(settings, leaf_edge_density=0.0,
                               stem_radius_m=settings.stem_radius_m if settings.stem_radius_m is not None else 0.012)


def merge_views(views: list[dict], settings: AnalysisSettings):
    """One cloud of all views: voxel grid, statistical outlier removal, then only the large connected parts.

    Returns ``(points, colors, provenance)``; ``provenance`` says which of the
    views' points (in view order) went into which voxel (``inverse``) and
    which voxels were kept (``keep``), for scoring (analysis.evaluation).
    """
    pts = np.concatenate([v["points"] for v in views])
    cols = np.concatenate([v["colors"] for v in views])
    inverse = cloud.voxel_index(pts, settings.merge_voxel_m) if len(pts) else np.zeros(0, np.int64)
    pts, cols = cloud.voxel_downsample(pts, settings.merge_voxel_m, cols, inverse=inverse)
    keep = cloud.statistical_outlier_mask(pts, settings.sor_neighbours, settings.sor_std_ratio)
    # Stereo mismatches survive the outlier filter as small islands; the plant is one connected
    # structure, so points outside the large clusters are dropped before any trait is computed.
    keep[keep] = cloud.euclidean_clusters(pts[keep], settings.leaf_cluster_tolerance_m,
                                          min_size=settings.min_leaf_points) >= 0
    return pts[keep], cols[keep], {"inverse": inverse, "keep": keep}


OUTPUT_FILES = ("traits.csv", "truth.csv", "cloud.ply", "analysis.rrd", "settings.toml", DAMAGED_CSV)


def main(args) -> int:
    """`phenorig analyze LOG --out DIR [--force] [--allow-damaged] [--settings FILE.toml] [--set KIND.NAME=VALUE]...`, or
    `phenorig analyze --print-settings --kind K`."""
    from . import settings as user_settings

    kind = getattr(args, "kind", "auto")
    if getattr(args, "print_settings", False):
        if kind == "auto":
            raise UserError(f"--print-settings needs --kind ({', '.join(KINDS)})")
        print(user_settings.print_settings(kind), end="")
        return 0
    if not args.log or not args.out:
        raise UserError("a LOG and --out DIR are needed (or --print-settings --kind K)")
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    set_items = list(getattr(args, "set", None) or [])
    if getattr(args, "keypoints", None):
        set_items.append(f"row.keypoints={args.keypoints}")
    values = user_settings.gather(getattr(args, "settings", None), set_items)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: is a file, not a folder; --out names the folder the analysis writes into")
    for name in OUTPUT_FILES:  # an earlier analysis is replaced only when asked; a FIFO or device never
        check_output(out / name, inputs=[args.log], force=getattr(args, "force", False))
    allow = getattr(args, "allow_damaged", False)
    res = analyze(args.log, out, rrd=not args.no_rrd, kind=kind, workers=workers, settings_values=values,
                  allow_damaged=allow)
    if allow and (out / DAMAGED_CSV).is_file():
        print(f"phenorig analyze: warning: {args.log} is damaged: {len(read_damaged(out))} pairs lost, listed in "
              f"{out / DAMAGED_CSV}", file=sys.stderr)
    print(f"analysed {res.pairs} pairs of {args.log} -> {args.out}/traits.csv")
    return 0
