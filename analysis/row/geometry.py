"""Traits of one plant seen from the side along a row: papers 001 (PhenoBot 1.0) and 002 (PhenoBot 3.0).

Geometry only, no I/O: every function takes points in metres in a frame whose
ground plane is known (``GroundPlane``), and is tested on an object with an
exact answer (tests/test_row.py). analysis/row_analysis.py runs them on the
stereo points of a field pass.

- plant height and width (paper 001's PPH = X_max - X_ground and PPW = Z_max - Z_min:
  height above the RANSAC ground, width across the row);
- convex hull volume and surface area (a moving-least-squares smoothing of the
  points, then a mesh over the image grid, paper 001's MLS + triangulation);
- stem diameter from the stem's silhouette in the image and its distance
  (paper 001's D = b d / d_shared, done with rays so it holds off the image centre);
- a leaf followed from its straight part to its top in its vertical plane (``trace_leaf``);
- a RANSAC 3D line (paper 002: two points per hypothesis, 5 mm inliers, fit score
  = inlier share, valid above 0.8), leaf angle between the stem and midrib lines
  and node height of the collar (paper 002's C-M-S triplet).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, cKDTree


@dataclass(frozen=True)
class GroundPlane:
    """``normal . x + d = 0`` with the normal pointing up (unit)."""

    normal: np.ndarray
    d: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed height of each point above the plane (m)."""
        return np.asarray(points, float) @ self.normal + self.d

    def across(self, along=(1.0, 0.0, 0.0)) -> np.ndarray:
        """Unit horizontal direction across the row: perpendicular to the ground normal and to ``along``."""
        a = np.cross(self.normal, np.asarray(along, float))
        return a / np.linalg.norm(a)


def trimmed_range(values: np.ndarray, ignore_extremes: int) -> tuple[float, float]:
    """(lowest, highest) of the values, skipping the ignore_extremes lowest and highest."""
    v = np.asarray(values, float)
    k = int(ignore_extremes)
    if len(v) <= 2 * k + 1:
        raise ValueError(f"need more than {2 * k + 1} points, got {len(v)}")
    lo, hi = np.partition(v, (k, len(v) - 1 - k))[[k, len(v) - 1 - k]]
    return float(lo), float(hi)


def plant_height(points: np.ndarray, ground: GroundPlane, ignore_extremes: int = 5) -> float:
    """Height of the plant's top above the ground (paper 001: X_min := X_ground), skipping the
    ``ignore_extremes`` highest points (strays that survived the outlier filter)."""
    return trimmed_range(ground.height(points), ignore_extremes)[1]


def top_point(points: np.ndarray, ground: GroundPlane, ignore_extremes: int = 5) -> np.ndarray:
    """The point at the plant's top as ``plant_height`` measures it (the highest after the ``ignore_extremes``
    highest)."""
    h = ground.height(points)
    if len(h) <= ignore_extremes:
        raise ValueError(f"need more than {ignore_extremes} points, got {len(h)}")
    k = len(h) - 1 - int(ignore_extremes)
    return np.asarray(points, float)[np.argpartition(h, k)[k]]


def plant_width(points: np.ndarray, ground: GroundPlane, along=(1.0, 0.0, 0.0), ignore_extremes: int = 5) -> float:
    """Extent across the row (paper 001's PPW = Z_max - Z_min, Z from the camera to the row)."""
    lo, hi = trimmed_range(np.asarray(points, float) @ ground.across(along), ignore_extremes)
    return hi - lo


def convex_hull_volume(points: np.ndarray) -> float:
    """Volume (m3) of the convex hull of the points (Qhull, as paper 001)."""
    return float(ConvexHull(np.asarray(points, float)).volume)


# ---------------------------------------------------------------- surface area

def mls_project(points: np.ndarray, k: int = 24) -> np.ndarray:
    """Each point moved onto the least-squares plane of its k nearest neighbours (itself included).

    The first-order moving least squares smoothing (PCL's MovingLeastSquares without the
    polynomial): stereo noise across the surface goes, the surface stays. Batched: one
    3x3 eigen-decomposition per point, no Python loop.
    """
    p = np.asarray(points, float)
    k = min(k, len(p))
    if k < 3:
        return p.copy()
    _, idx = cKDTree(p).query(p, k=k, workers=2)
    nb = p[idx]  # n x k x 3
    c = nb.mean(axis=1)
    cov = np.einsum("nki,nkj->nij", nb - c[:, None], nb - c[:, None])
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[:, :, 0]
    return p - np.einsum("ni,ni->n", p - c, normal)[:, None] * normal


def grid_mesh_triangles(valid: np.ndarray) -> np.ndarray:
    """Triangles (n x 3, flat indices into the HxW grid) of an organised point grid: two per 2x2 cell
    whose three corners are valid (a cell with all four gives both)."""
    h, w = valid.shape
    idx = np.arange(h * w).reshape(h, w)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    va, vb, vc, vd = valid[:-1, :-1], valid[:-1, 1:], valid[1:, :-1], valid[1:, 1:]
    t1 = np.stack([a, b, c], -1)[va & vb & vc]
    t2 = np.stack([b, d, c], -1)[vb & vd & vc]
    # a cell missing a, b or c can still hold the other diagonal's triangles
    t3 = np.stack([a, b, d], -1)[va & vb & vd & ~vc]
    t4 = np.stack([a, d, c], -1)[va & vd & vc & ~vb]
    return np.concatenate([t1, t2, t3, t4]).reshape(-1, 3)


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices, float)[triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def grid_mesh_area(grid_points: np.ndarray, valid: np.ndarray, max_edge_m, weights: np.ndarray | None = None) -> float:
    """Area (m2) of the mesh over an organised HxWx3 point grid.

    Triangles with an edge longer than ``max_edge_m`` (a scalar, or HxW per vertex: the longest
    edge allowed at that vertex) span a depth jump between two surfaces and are dropped.
    ``weights`` (HxW) multiplies the area of triangles whose three corners all have that weight
    (e.g. 2 for the stem, of which one side is seen).
    """
    h, w = valid.shape
    pts = np.asarray(grid_points, float).reshape(-1, 3)
    tri = grid_mesh_triangles(np.asarray(valid, bool))
    if len(tri) == 0:
        return 0.0
    v = pts[tri]
    edges = np.stack([np.linalg.norm(v[:, 1] - v[:, 0], axis=1), np.linalg.norm(v[:, 2] - v[:, 1], axis=1),
                      np.linalg.norm(v[:, 0] - v[:, 2], axis=1)], axis=1)
    limit = np.broadcast_to(np.asarray(max_edge_m, float), (h, w)).reshape(-1)[tri].min(axis=1)
    keep = edges.max(axis=1) <= limit
    area = triangle_areas(pts, tri[keep])
    if weights is not None:
        wt = np.asarray(weights, float).reshape(-1)[tri[keep]]
        area = area * np.where((wt == wt[:, :1]).all(axis=1), wt[:, 0], 1.0)
    return float(area.sum())


# ---------------------------------------------------------------- lines, leaf angle, node height

@dataclass(frozen=True)
class Line3D:
    point: np.ndarray  # on the line (the inliers' centroid)
    direction: np.ndarray  # unit
    inliers: np.ndarray  # mask over the input points
    score: float  # inlier share: paper 002 accepts a fit above 0.8

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of each point to the line (paper 002's Eq. 4)."""
        r = np.asarray(points, float) - self.point
        return np.linalg.norm(np.cross(r, self.direction), axis=1)

    def at(self, t) -> np.ndarray:
        return self.point + np.multiply.outer(np.asarray(t, float), self.direction)


def fit_line_ransac(points: np.ndarray, threshold: float = 0.005, iterations: int = 300, rng=0) -> Line3D:
    """Paper 002's RANSAC line: two random points per hypothesis, the hypothesis with most points
    within ``threshold`` wins; then a least-squares (principal axis) refit to its inliers.
    Hypotheses are scored in one batch. Raises ValueError with fewer than 2 distinct points."""
    p = np.asarray(points, float)
    n = len(p)
    if n < 2:
        raise ValueError(f"a line needs at least 2 points, got {n}")
    rng = np.random.default_rng(rng)
    i, j = rng.integers(0, n, (2, iterations))
    d = p[j] - p[i]
    norm = np.linalg.norm(d, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        raise ValueError("a line needs at least 2 distinct points")
    i, d = i[ok], d[ok] / norm[ok, None]
    best, best_count = None, -1
    batch = max(1, 4_000_000 // n)
    sq_p = np.einsum("ij,ij->i", p, p)
    for s in range(0, len(i), batch):
        # squared distance of every point to every hypothesis line through p_i along d (unit):
        # |p - p_i|^2 - ((p - p_i) . d)^2, from matrix products rather than a (batch x n x 3) cross product
        pi, di = p[i[s:s + batch]], d[s:s + batch]
        along = di @ p.T - np.einsum("ij,ij->i", pi, di)[:, None]
        dist2 = sq_p[None, :] - 2.0 * (pi @ p.T) + sq_p[i[s:s + batch], None] - along * along
        counts = (dist2 <= threshold * threshold).sum(axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best = int(counts[k]), (p[i[s + k]], d[s + k])
    point, direction = best
    inliers = np.linalg.norm(np.cross(p - point, direction), axis=1) <= threshold
    for _ in range(2):  # refit to the inliers, then re-select them
        c = p[inliers].mean(axis=0)
        if inliers.sum() >= 2:
            _, _, vt = np.linalg.svd(p[inliers] - c, full_matrices=False)
            point, direction = c, vt[0]
        inliers = np.linalg.norm(np.cross(p - point, direction), axis=1) <= threshold
    return Line3D(p[inliers].mean(axis=0) if inliers.any() else point, direction, inliers, float(inliers.mean()))


def oriented(direction: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """The direction, flipped if needed so it points along ``towards``."""
    d = np.asarray(direction, float)
    return d if float(d @ np.asarray(towards, float)) >= 0 else -d


def leaf_angle_deg(stem_up: np.ndarray, midrib_out: np.ndarray) -> float:
    """Paper 002's leaf angle: the supplement of angle MCS, i.e. the angle between the stem direction
    above the collar (from S through C) and the midrib leaving the collar (from C to M). For leaves
    below the horizontal (> 90 deg) this keeps the orientation that Eq. 5's absolute value folds away."""
    a, b = np.asarray(stem_up, float), np.asarray(midrib_out, float)
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def line_meets_cylinder(line: Line3D, axis: Line3D, radius: float) -> np.ndarray:
    """Where a line leaving a cylinder (the midrib leaving the stem) crosses its surface: of the two
    crossings, the one further along ``line.direction``; the point of closest approach when the line
    passes outside (radius 0: the closest approach to the axis)."""
    e = axis.direction / np.linalg.norm(axis.direction)
    d = line.direction / np.linalg.norm(line.direction)
    w = line.point - axis.point
    dp, wp = d - (d @ e) * e, w - (w @ e) * e  # components across the axis
    a, b, c = dp @ dp, 2 * dp @ wp, wp @ wp - radius**2
    if a < 1e-12:  # parallel to the axis
        return line.point.copy()
    disc = b * b - 4 * a * c
    t = -b / (2 * a) if disc <= 0 or radius <= 0 else (-b + math.sqrt(disc)) / (2 * a)
    return line.point + t * d


def ray_line_closest(origin: np.ndarray, ray: np.ndarray, line_point: np.ndarray, line_dir: np.ndarray) -> np.ndarray:
    """The point of the line closest to the ray (where a pixel's viewing ray passes the stem)."""
    o, r = np.asarray(origin, float), np.asarray(ray, float)
    p, e = np.asarray(line_point, float), np.asarray(line_dir, float)
    w = o - p
    a, b, c = r @ r, r @ e, e @ e
    den = a * c - b * b
    if abs(den) < 1e-15:  # parallel: any point; take the one nearest the origin
        return p + (w @ e / c) * e
    t_line = (a * (e @ w) - b * (r @ w)) / den
    return p + t_line * e


def ray_line_distance(origin: np.ndarray, rays: np.ndarray, line_point: np.ndarray, line_dir: np.ndarray) -> np.ndarray:
    """Shortest distance between each ray (rays: n x 3 directions from one origin) and a line."""
    n = np.cross(np.atleast_2d(np.asarray(rays, float)), np.asarray(line_dir, float))
    norm = np.linalg.norm(n, axis=1)
    return np.abs((np.asarray(line_point, float) - np.asarray(origin, float)) @ n.T) / np.where(norm > 0, norm, np.inf)


# ---------------------------------------------------------------- stem diameter

def run_around(mask_row: np.ndarray, centre: int) -> tuple[int, int] | None:
    """First and last index of the run of True in a 1D mask that contains ``centre`` (None if it is False)."""
    m = np.asarray(mask_row, bool)
    if not 0 <= centre < len(m) or not m[centre]:
        return None
    off = np.flatnonzero(~m)
    left, right = off[off < centre], off[off > centre]
    return (int(left[-1]) + 1 if len(left) else 0), (int(right[0]) - 1 if len(right) else len(m) - 1)


def silhouette_half_widths(mask: np.ndarray, rows, centres) -> tuple[float, float] | None:
    """Median left and right half-widths (pixels, centre pixel to the run's outer pixel edge) of a mask's
    runs around the given centre column in each row.

    Each side on its own: where a leaf touches the stem, the run runs on at that side only, and the
    medians (over rows) of each side skip such rows as long as fewer than half are touched.
    """
    hl, hr = [], []
    for r, c in zip(rows, centres):
        run = run_around(mask[int(r)], int(c))
        if run is not None:
            hl.append(c - run[0] + 0.5)
            hr.append(run[1] - c + 0.5)
    if len(hl) < 3:
        return None
    hl, hr = np.array(hl), np.array(hr)
    hl, hr = hl[hl <= 1.5 * np.quantile(hl, 0.25)], hr[hr <= 1.5 * np.quantile(hr, 0.25)]  # leaves on most rows
    return float(np.median(hl)), float(np.median(hr))


def stem_radius_from_edges(origin: np.ndarray, left_rays: np.ndarray, right_rays: np.ndarray,
                           centre_line: Line3D, iterations: int = 4) -> float:
    """Stem radius from the rays through its two silhouette edges in each image row.

    Paper 001 measures the stem's width in pixels and scales it by the stem's disparity
    (D = b d / d_shared, the stem fronto-parallel). Here the same measurement is done with rays,
    which holds anywhere in a wide-angle image: an edge ray grazes the stem, so its distance to
    the stem axis is the radius. The axis is the line fitted to the stem's front points
    (``centre_line``) moved back by the radius, away from the camera; a few fixed-point steps
    settle both. Returns the median over rows.
    """
    e = centre_line.direction
    away = centre_line.point - np.asarray(origin, float)
    away = away - (away @ e) * e
    away /= np.linalg.norm(away)
    r = 0.0
    for _ in range(iterations):
        axis_point = centre_line.point + r * away
        dl = ray_line_distance(origin, left_rays, axis_point, e)
        dr = ray_line_distance(origin, right_rays, axis_point, e)
        r = float(np.median(0.5 * (dl + dr)))
    return r


# ---------------------------------------------------------------- leaf tracing

def trace_leaf(points: np.ndarray, start: np.ndarray, tangent: np.ndarray, lateral: np.ndarray, step: float = 0.01,
               window: float = 0.015, slab: float = 0.04, max_turn_deg: float = 12.0, max_gap: float = 0.06,
               max_length: float = 0.8) -> np.ndarray:
    """Points (n x 3) along a leaf's midrib, followed through a cloud from where it is known.

    A maize blade leaves its collar in a vertical plane and curves on within it, so from a start point and
    tangent the midrib is followed step by step in that plane: the next point is the centroid of the cloud's
    points near the predicted one (within ``window`` in the plane, ``slab`` across it), the tangent turns
    towards it by at most ``max_turn_deg`` a step, and the prediction carries on over gaps (a blade hidden
    behind a nearer one) up to ``max_gap``. Returns the supported points, start included."""
    p = np.asarray(points, float)
    lat = np.asarray(lateral, float) / np.linalg.norm(lateral)
    t = np.asarray(tangent, float)
    t = t - (t @ lat) * lat
    t /= np.linalg.norm(t)
    x = np.asarray(start, float).copy()
    off = (p - x) @ lat
    p = p[np.abs(off) < slab]
    p = p - np.outer((p - x) @ lat, lat)  # into the leaf's plane
    tree = cKDTree(p)
    out, gap, walked = [x.copy()], 0.0, 0.0
    cmax = math.cos(math.radians(max_turn_deg))
    while walked < max_length and gap <= max_gap:
        guess = x + step * t
        near = p[tree.query_ball_point(guess, window)]
        near = near[(near - x) @ t > 0.3 * step]
        walked += step
        if not len(near):
            x, gap = guess, gap + step
            continue
        c = near.mean(axis=0)
        nt = c - x
        nt /= np.linalg.norm(nt)
        if nt @ t < cmax:  # turn at most max_turn_deg: rotate t towards nt in the plane
            axis = np.cross(t, nt)
            axis /= np.linalg.norm(axis)
            a = math.radians(max_turn_deg)
            nt = t * math.cos(a) + np.cross(axis, t) * math.sin(a)
        t = nt
        x = x + step * t
        out.append(x.copy())
        gap = 0.0
    return np.array(out)


def stem_axis(front: Line3D, radius: float, origin: np.ndarray) -> Line3D:
    """The stem's axis: its front line moved back by the radius, away from the camera."""
    e = front.direction
    away = front.point - origin
    away = away - (away @ e) * e
    away /= np.linalg.norm(away)
    return Line3D(front.point + radius * away, e, front.inliers, front.score)


def stem_point_at(stem: Line3D, ground: GroundPlane, height: float) -> np.ndarray:
    """The stem line's point at that height above the ground."""
    h0 = float(ground.height(stem.point[None])[0])
    rate = float(stem.direction @ ground.normal)
    return stem.point + (height - h0) / rate * stem.direction
