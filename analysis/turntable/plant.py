"""The merged cloud's plant: the stem split off, the leaves clustered and tested (paper 004), and the traits."""

from __future__ import annotations

import math

import numpy as np

from .. import cloud, traits
from .settings import AnalysisSettings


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
