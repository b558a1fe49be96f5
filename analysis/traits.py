"""Plant traits from 3D points, with the definitions of docs/architecture.md.

World frame, z up, metres; results in SI units except angles, which are in degrees.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Iterable, NamedTuple

import numpy as np
from scipy.spatial import ConvexHull, Delaunay

class Trait(NamedTuple):
    """One row of the results table: what was measured, its value, unit and the method."""

    sample: str
    trait: str
    value: float
    unit: str
    method: str


def write_traits_csv(path: str | Path, traits: Iterable[Trait]) -> None:
    """Write the tidy results table ``sample,trait,value,unit,method``."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(Trait._fields)
        for t in traits:
            writer.writerow([t.sample, t.trait, repr(float(t.value)), t.unit, t.method])


def plant_height(points: np.ndarray, ignore_extremes: int = 5) -> float:
    """Vertical extent of the plant points (highest minus lowest z), robust to a few stray points.

    The ``ignore_extremes`` highest and lowest points are skipped, i.e. the
    height runs from the (k+1)-th lowest to the (k+1)-th highest z. A count
    rather than a quantile: after outlier removal only a handful of strays
    survive, and a fixed count costs about one point spacing at the leaf tip
    and stem base whatever the cloud size, whereas a 0.1 % quantile of a 100k
    point cloud cuts 100 points (several mm) off a pointed leaf tip.
    """
    z = np.asarray(points, dtype=np.float64)[:, 2]
    k = int(ignore_extremes)
    if len(z) <= 2 * k + 1:
        raise ValueError(f"plant_height needs more than {2 * k + 1} points, got {len(z)}")
    low, high = np.partition(z, (k, len(z) - 1 - k))[[k, len(z) - 1 - k]]
    return float(high - low)


def convex_hull_volume(points: np.ndarray) -> float:
    """Volume (m3) of the convex hull of the points."""
    return float(ConvexHull(np.asarray(points, dtype=np.float64)).volume)


def _poly_terms(u: np.ndarray, v: np.ndarray, degree: int) -> np.ndarray:
    """Design matrix of the monomials u^i v^j with i + j <= degree."""
    return np.stack([u**i * v ** (total - i) for total in range(degree + 1) for i in range(total + 1)], axis=1)


class LeafSurface:
    """Triangulated surface of one leaf, with its one-sided area and area-weighted tilt.

    The 2.5D Delaunay method of papers 000 and 003, with smoothing:

    1. a PCA plane through the points gives (u, v) coordinates on the leaf and
       the height w across it (w oriented upwards);
    2. a smooth height w = f(u, v) (2D polynomial of ``degree``, least
       squares, then ``trim_rounds`` refits without the points beyond
       ``trim_sigma`` robust sigmas, never closer than ``min_trim``) removes
       the stereo noise across the surface, which would otherwise crumple
       the mesh and inflate area and tilt. Cubic keeps the bias of unsigned
       tilts on a flat noisy leaf small (+0.1 deg at 0 deg, 1 mm noise); a
       strongly curled leaf (half a tube) fits better with ``degree=4``;
    3. Delaunay triangulation of the (u, v) points; triangles with an edge
       longer than ``max_edge`` (default ``edge_factor`` x the median
       Delaunay edge) are dropped, so concave outlines and holes stay as they
       are. (The median edge, not the nearest-neighbour distance: on
       irregular samples the nearest neighbour is much closer than the
       spacing, and 3x it cuts 3/4 of the leaf away. 4x the median edge
       loses < 0.01 % of the interior of a Poisson sample.)
    4. the vertices are lifted onto the fitted surface in 3D.

    Half-density outline (``edge_density``, off by default, 0.5 in the turntable
    analysis): stereo depth noise moves points along their viewing rays, and
    where a ray meets the leaf obliquely that moves them *across* the leaf too;
    the fit in step 2 removes only the part along the normal, so the outermost
    points spread beyond the true edge and the mesh grows (on the demo scans
    leaf area read 1.5-4 % high). A sharp edge blurred by symmetric scatter has
    half the interior point density exactly at the edge, so before the
    triangulation the (u, v) points whose neighbour count within
    ``density_radius`` is below ``edge_density`` x the leaf's median count are
    dropped. Without scatter the rule keeps every point of a straight edge
    (about 0.6 of the interior count there) and loses only corner points.
    The radius grows for sparse clouds so that the interior count is
    at least 40 (see ``_inside_half_density``).

    Outline correction: the mesh stops at the outermost points, about half a
    point spacing inside the true leaf edge (2 % of a 5 x 10 cm leaf at 1 mm
    spacing). Each point stands for an equal share of the leaf; a
    triangulation has two triangles per vertex less about half a triangle
    per boundary vertex (Euler), so boundary vertices only have half their
    share inside the mesh. ``area`` is therefore
    ``mesh_area * 2 * n_vertices / n_triangles`` (``mesh_area`` is the plain
    sum). That is exact for points on a grid (Pick's theorem) and removes
    about 60 % of the shortfall on irregular points (random samples,
    centroids of a voxel grid cut by a tilted leaf): measured, the area of a
    5 x 10 cm leaf from 1-2 mm voxel centroids is 0.4-1.7 % low instead of
    1-3.5 %. It assumes points stand for about equal areas; strongly uneven
    density makes it approximate. Above ``max_points`` the points are
    randomly thinned for the triangulation (thinning keeps the equal
    shares); the fit uses all.
    """

    def __init__(
        self,
        points: np.ndarray,
        max_edge: float | None = None,
        degree: int = 3,
        edge_factor: float = 4.0,
        trim_sigma: float = 3.0,
        trim_rounds: int = 2,
        min_trim: float = 1e-3,
        max_points: int = 100_000,
        rng=0,
        edge_density: float = 0.0,
        density_radius: float = 0.003,
    ):
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10:
            raise ValueError(f"a leaf surface needs at least 10 points as Nx3, got shape {points.shape}")
        centroid = points.mean(axis=0)
        _, eigenvectors = np.linalg.eigh(np.cov((points - centroid).T))
        frame = eigenvectors[:, ::-1].copy()  # columns u, v (in the leaf plane), w (its normal)
        frame[:, 2] = np.cross(frame[:, 0], frame[:, 1])  # right-handed
        if frame[2, 2] < 0:
            frame[:, 1:] *= -1  # w up, still right-handed
        local = (points - centroid) @ frame
        scale = np.abs(local[:, :2]).max()  # (u, v) in [-1, 1] keeps the polynomial well conditioned
        uv, w = local[:, :2] / scale, local[:, 2]

        while degree > 1 and len(points) < 3 * (degree + 1) * (degree + 2) // 2:
            degree -= 1  # at least three points per coefficient
        design = _poly_terms(uv[:, 0], uv[:, 1], degree)
        keep = np.ones(len(points), dtype=bool)
        for _ in range(trim_rounds + 1):
            coeffs, *_ = np.linalg.lstsq(design[keep], w[keep], rcond=None)
            residual = w - design @ coeffs
            sigma = 1.4826 * np.median(np.abs(residual[keep]))
            keep = np.abs(residual) <= max(trim_sigma * sigma, min_trim)
        self.outlier_count = int((~keep).sum())

        uv = uv[keep]
        if edge_density:
            uv = uv[_inside_half_density(uv * scale, density_radius, edge_density)]
        if len(uv) > max_points:
            uv = uv[np.random.default_rng(rng).choice(len(uv), max_points, replace=False)]
        triangles = Delaunay(uv).simplices
        corners = uv[triangles] * scale
        edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
        if max_edge is None:
            max_edge = edge_factor * float(np.median(edges))
        side1, side2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        signed_area = side1[:, 0] * side2[:, 1] - side1[:, 1] * side2[:, 0]
        # drop long-edged triangles, and the flat slivers Qhull leaves on straight runs of the hull
        keep = (edges <= max_edge).all(axis=1) & (np.abs(signed_area) > 1e-9 * np.median(np.abs(signed_area)))
        triangles, clockwise = triangles[keep], signed_area[keep] < 0
        triangles[clockwise] = triangles[clockwise][:, ::-1]  # counter-clockwise in (u, v): normals up

        used, triangles = np.unique(triangles, return_inverse=True)  # drop vertices no triangle uses
        uv = uv[used]
        lifted = np.column_stack([uv * scale, _poly_terms(uv[:, 0], uv[:, 1], degree) @ coeffs])
        self.vertices = centroid + lifted @ frame.T
        self.triangles = triangles.reshape(-1, 3)
        self.max_edge = float(max_edge)

        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        cross = np.cross(b - a, c - a)
        doubled = np.linalg.norm(cross, axis=1)
        self.triangle_areas = doubled / 2
        self.triangle_normals = cross / np.where(doubled > 0, doubled, 1.0)[:, None]
        self.triangle_tilts_deg = np.degrees(np.arccos(np.clip(np.abs(self.triangle_normals[:, 2]), 0.0, 1.0)))
        self.mesh_area = float(self.triangle_areas.sum())
        n_triangles = len(self.triangles)
        self.area = self.mesh_area * 2 * len(self.vertices) / n_triangles if n_triangles else 0.0

    @property
    def tilt_deg(self) -> float:
        """Area-weighted mean angle between the surface normal and the vertical (0 = horizontal leaf)."""
        if self.mesh_area == 0:
            return float("nan")
        return float(np.average(self.triangle_tilts_deg, weights=self.triangle_areas))


def _inside_half_density(uv: np.ndarray, radius: float, level: float, min_count: int = 40) -> np.ndarray:
    """Mask of (u, v) points whose neighbour count within a radius is at least ``level`` x the leaf's median count.

    The radius starts at ``radius`` and grows until the median count is at
    least ``min_count``: a count of n points scatters by about sqrt(n), and at
    10-15 points (a sparse cloud, 3 mm) a third of the interior would fall
    below half by chance and leave holes.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(uv)
    for _ in range(4):
        counts = tree.query_ball_point(uv, radius, return_length=True)
        median = float(np.median(counts))
        if median >= min_count:
            break
        radius *= np.sqrt(min_count / max(median, 1.0))
    return counts >= level * median


def _tilts_and_weights(leaves: Iterable[LeafSurface]):
    """Tilt of every triangle of every leaf, weighted so that each leaf counts with its (corrected) area."""
    leaves = [leaf for leaf in leaves if leaf.mesh_area > 0]
    if not leaves:
        return np.zeros(0), np.zeros(0)
    tilts = np.concatenate([leaf.triangle_tilts_deg for leaf in leaves])
    weights = np.concatenate([leaf.triangle_areas * (leaf.area / leaf.mesh_area) for leaf in leaves])
    return tilts, weights


def leaf_area(leaves: Iterable[LeafSurface]) -> float:
    """One-sided area (m2) of all leaves."""
    return float(sum(leaf.area for leaf in leaves))


def mean_tilt_angle(leaves: Iterable[LeafSurface]) -> float:
    """Leaf-area-weighted mean tilt (deg) over all triangles of all leaves; NaN without leaf area."""
    tilts, weights = _tilts_and_weights(leaves)
    if weights.sum() == 0:
        return float("nan")
    return float(np.average(tilts, weights=weights))


def leaf_angle_distribution(leaves: Iterable[LeafSurface], bin_deg: int = 5) -> dict[str, float]:
    """Share of leaf area per tilt class ``lad_<lo>_<hi>`` (tilt in [lo, hi) deg; 90 goes to the last class).

    Shares sum to 1; all are NaN when there is no leaf area. Tilts are nudged
    up by 1e-9 deg so that a surface exactly on a class boundary (a 30 deg
    plane) lands in the class that starts there despite rounding.
    """
    if bin_deg <= 0 or 90 % bin_deg:
        raise ValueError(f"bin_deg must divide 90, got {bin_deg}")
    n_bins = 90 // bin_deg
    names = [f"lad_{i * bin_deg}_{(i + 1) * bin_deg}" for i in range(n_bins)]
    tilts, weights = _tilts_and_weights(leaves)
    total = weights.sum()
    if total == 0:
        return dict.fromkeys(names, float("nan"))
    classes = np.minimum(np.floor((tilts + 1e-9) / bin_deg).astype(np.int64), n_bins - 1)
    shares = np.bincount(classes, weights=weights, minlength=n_bins) / total
    return dict(zip(names, shares.tolist()))


# ---------------------------------------------------------------- paper 004: leaf tests, leaf size, internodes

class LeafTest(NamedTuple):
    """Paper 004's three tests on a cluster's covariance eigenvalues (all must hold for a leaf).

    ``size``: largest eigenvalue above this (m2). The paper's 0.005 has no
    stated unit; here it comes from its applicability limit instead
    (leaves > 38 mm are detected): the variance along a 38 mm lanceolate
    leaf is about (0.038 m)^2 / 16 = 9e-5 m2. ``direction``: largest
    eigenvalue over their sum below this: rejects stems and petioles, whose
    points spread along one direction. The paper's 0.7 suits its round
    cabbage and cucumber leaves and it says to retune it per species; a
    leaf up to 4 times as long as wide has at most 16/17 = 0.94, a stem
    piece 5 times as long as thick already 0.97, hence 0.95. ``position``:
    centroid above this fraction of the plant height over the plant's base:
    rejects soil and pot debris. Paper 004 uses 0.25 for its plants; here the
    lowest leaf's centroid sits at 0.17-0.37 of the height (the simulator's
    plants of seeds 100-299, none of them scored: minimum 0.171, median
    0.27), so 0.25 would reject a real leaf on half the plants; 0.1 keeps
    them all and still rejects anything lying on the soil.
    """

    size: float = 9e-5
    direction: float = 0.95
    position: float = 0.1


def leaf_test(points: np.ndarray, base_z: float, plant_height_m: float, test: LeafTest = LeafTest()) -> dict:
    """Paper 004's size, direction and position tests of one cluster: each result and the values tested."""
    points = np.asarray(points, dtype=np.float64)
    evals = np.linalg.eigvalsh(np.cov((points - points.mean(axis=0)).T))
    centroid_height = float(points[:, 2].mean() - base_z)
    out = {"eval_max": float(evals[-1]), "direction_ratio": float(evals[-1] / evals.sum()),
           "centroid_height": centroid_height}
    out["size_ok"] = out["eval_max"] > test.size
    out["direction_ok"] = out["direction_ratio"] < test.direction
    out["position_ok"] = centroid_height > test.position * plant_height_m
    out["is_leaf"] = bool(out["size_ok"] and out["direction_ok"] and out["position_ok"])
    return out


def obb_length_width(points: np.ndarray, weights: np.ndarray | None = None, return_axes: bool = False):
    """Paper 004's leaf size box: extents of the points along the first two eigenvectors of their covariance.

    Returns ``(length, width)`` (m): the box from the leaf's eigenvectors and
    centroid, its longest and second side. ``weights`` (e.g. areas) weight the
    covariance, not the extents.
    """
    points = np.asarray(points, dtype=np.float64)
    centroid = np.average(points, axis=0, weights=weights)
    c = points - centroid
    cov = np.cov(c.T, aweights=weights)
    axes = np.linalg.eigh(cov)[1][:, ::-1]
    extents = np.ptp(c @ axes[:, :2], axis=0)
    if return_axes:
        return float(extents[0]), float(extents[1]), axes
    return float(extents[0]), float(extents[1])


def principal_axis(points: np.ndarray) -> np.ndarray:
    """The plant's most dominant eigenvector (unit, pointing up)."""
    points = np.asarray(points, dtype=np.float64)
    axis = np.linalg.eigh(np.cov((points - points.mean(axis=0)).T))[1][:, -1]
    return axis if axis[2] >= 0 else -axis


def internode_distances(leaf_centres: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Paper 004: leaf centres projected onto the plant's principal axis; distances between consecutive ones.

    Returns ``(distances, order)``: ``order`` sorts the leaves along the axis
    (bottom first) and ``distances[i]`` is between leaves ``order[i]`` and
    ``order[i + 1]``.
    """
    t = np.asarray(leaf_centres, dtype=np.float64) @ np.asarray(axis, dtype=np.float64)
    order = np.argsort(t, kind="stable")
    return np.diff(t[order]), order


def leaf_base(points: np.ndarray, axis_xy, band: float = 0.005) -> np.ndarray:
    """Where a leaf meets the stem: the mean of its points within ``band`` of its nearest approach to the axis."""
    points = np.asarray(points, dtype=np.float64)
    r = np.linalg.norm(points[:, :2] - np.asarray(axis_xy, dtype=np.float64), axis=1)
    return points[r <= r.min() + band].mean(axis=0)


def plant_width(points: np.ndarray) -> float:
    """Largest horizontal extent (m): the diameter of the plant's footprint seen from above."""
    from scipy.spatial.distance import pdist

    xy = np.asarray(points, dtype=np.float64)[:, :2]
    hull = ConvexHull(xy)
    return float(pdist(xy[hull.vertices]).max())
