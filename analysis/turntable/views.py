"""One view of the turntable plant (rectify, disparity, segment, reproject into the turntable frame), and the
views' registration and merge."""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial import cKDTree

from .. import cloud, segment
from ..logread import StereoPair
from ..results import tick
from ..disparity import DisparitySettings, bare_settings, compute_disparity
from ..stereo import Rectifier
from .settings import AnalysisSettings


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

    def _search(self, wfr: np.ndarray) -> tuple[tuple[float, float], DisparitySettings]:
        """Depth range and SGBM search of a view whose rectified frame is at wfr in the turntable frame: from the
        nearest the plant can come (horizontal distance to the axis less the plant radius) to the farthest
        (straight-line distance to the axis base plus the radius)."""
        axis_dist = float(np.linalg.norm(wfr[:2, 3]))
        zmin = max(0.1, axis_dist - self.settings.plant_radius_m)
        zmax = float(np.linalg.norm(wfr[:3, 3])) + self.settings.plant_radius_m
        lo, num = self.rect.disparity_range(zmin, zmax)
        if self.settings.disparity == "bare":  # the one SGBM call, on the colour images
            return (zmin, zmax), bare_settings(lo, num, color=True)
        # refined (the left border matched and checked, only the scene's disparities searched) on the bare
        # call's SGBM parameters and colour, not filled: a filled pixel on a leaf's silhouette takes the
        # surface behind it, which the leaf's area and the hull then count
        return (zmin, zmax), bare_settings(lo, num, method="refined", pad_left=True, search="auto", color=True,
                                           fill=self.settings.disparity_fill)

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
        t = time.perf_counter()
        left, right = self.rect.rectify(pair.left, pair.right)
        t = tick(timings, "rectify", t)
        disp = compute_disparity(left, right, sgbm)
        t = tick(timings, "disparity", t)
        mask = segment.plant_mask(left)
        t = tick(timings, "segment", t)
        pts, (rows, cols) = cloud.reproject(disp, self.rect.Q, mask)
        keep = cloud.depth_range_filter(pts, *depth_range)
        pts, rows, cols = pts[keep], rows[keep], cols[keep]
        pts_plant = cloud.transform(pts, to_plant)
        colors = left[rows, cols]
        voxel = cloud.voxel_index(pts_plant, self.settings.view_voxel_m) if len(pts_plant) else np.zeros(0, np.int64)
        view_pts, colors = cloud.voxel_downsample(pts_plant, self.settings.view_voxel_m, colors, inverse=voxel)
        tick(timings, "reproject", t)
        # pixels and voxel: which pixel became which point, for scoring against simulator labels afterwards
        return {"points": view_pts, "colors": colors, "left": left, "disparity": disp, "mask": mask,
                "origin": to_plant[:3, 3].copy(), "view_from_rect": to_plant, "sequence": pair.sequence,
                "pixels": (rows.astype(np.int32), cols.astype(np.int32)), "voxel": voxel.astype(np.int32)}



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


def dense_or_sparse(settings: AnalysisSettings, rect: Rectifier, first_view_from_rect: np.ndarray,
                    diag: dict) -> AnalysisSettings:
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

    footprint = float(np.linalg.norm(first_view_from_rect[:2, 3])) / rect.focal_px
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
