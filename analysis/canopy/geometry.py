"""Canopy traits of one nadir stereo pair (paper 000), from per-pixel 3D points and a plant mask.

Everything works in the rectified left camera frame (x right, y down, z
forward, metres) on maps aligned with the rectified left image: ``points``
is HxWx3 (NaN where there is no depth), masks are HxW booleans. Nothing but
the calibration is assumed known: the ground is found as a plane, heights
are distances above it, and "vertical" is its normal.

The footprint (the sample the traits are about) is the pyramid from the left
camera centre through the left image rectangle inset by FOOTPRINT_MARGIN on
each side, under the pinhole model of the left camera's K; hil_sim/canopy.py
computes the truth over the same pyramid. LAI divides each triangle's area by
the pyramid's cross-section at the triangle's height (S = S1 D^2, D its
vertical distance below the camera), paper 000's A_soil = (Z_W P_S / f)^2
A_image made exact per triangle instead of at the mean camera-wheat distance.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from .. import cloud

FOOTPRINT_MARGIN = 0.05  # same value as hil_sim.canopy.FOOTPRINT_MARGIN
LAD_BIN_DEG = 5


# ---------------------------------------------------------------- footprint

def footprint_corner_rays(K: np.ndarray, image_size, margin: float = FOOTPRINT_MARGIN) -> np.ndarray:
    """(4, 3) rays (left camera frame, z = 1) through the footprint rectangle's corners, in order around it."""
    w, h = image_size
    u0, u1 = margin * w - 0.5, (1 - margin) * w - 0.5
    v0, v1 = margin * h - 0.5, (1 - margin) * h - 0.5
    pix = np.array([[u0, v0, 1.0], [u1, v0, 1.0], [u1, v1, 1.0], [u0, v1, 1.0]])
    return pix @ np.linalg.inv(np.asarray(K, float)).T


def footprint_mask(K_left: np.ndarray, image_size, P1: np.ndarray, R1: np.ndarray,
                   margin: float = FOOTPRINT_MARGIN) -> np.ndarray:
    """HxW mask of the rectified left pixels whose ray falls inside the footprint (rays share the centre,
    so membership does not depend on depth)."""
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    cx, cy = P1[0, 2], P1[1, 2]
    rect = np.stack([(u - cx) / P1[0, 0], (v - cy) / P1[1, 1], np.ones_like(u)], -1)
    left = rect @ np.asarray(R1, float)  # R1.T @ ray, row-wise
    proj = left @ np.asarray(K_left, float).T
    pu, pv = proj[..., 0] / proj[..., 2], proj[..., 1] / proj[..., 2]
    return ((pu >= margin * w - 0.5) & (pu <= (1 - margin) * w - 0.5)
            & (pv >= margin * h - 0.5) & (pv <= (1 - margin) * h - 0.5) & (proj[..., 2] > 0))


def cross_section_s1(corner_rays: np.ndarray, up: np.ndarray) -> float:
    """Area of the footprint pyramid's cross-section by a plane normal to ``up`` one metre below the centre
    (rays and up in the same frame); the section at distance D is S1 D^2."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    r = np.asarray(corner_rays, float)
    c = r / (-(r @ up))[:, None]
    return 0.5 * float(np.linalg.norm(np.cross(c, np.roll(c, -1, axis=0)).sum(axis=0)))


# ---------------------------------------------------------------- ground and heights

def ground_plane(points: np.ndarray, up_guess=(0.0, 0.0, -1.0), threshold_m: float = 0.03,
                 max_tilt_deg: float = 20.0, voxel_m: float = 0.01, rng=0):
    """RANSAC ground plane (paper 001: normal within 20 deg of vertical, 3 cm inliers) on 1 cm voxel centroids.

    Returns (normal, d) with the normal towards the camera (``up_guess`` side): a point's height above the
    ground is ``normal . p + d`` and the camera's is ``d``."""
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 3:
        raise ValueError(f"a ground plane needs at least 3 points, got {len(pts)}")
    vox, _ = cloud.voxel_downsample(pts, voxel_m)
    normal, d, _ = cloud.fit_plane_ransac(vox, threshold_m, iterations=500, max_tilt_deg=max_tilt_deg,
                                          axis=up_guess, rng=rng)
    return normal, float(d)


def lowest_ground_plane(points: np.ndarray, below_m: float = 0.05, max_below_share: float = 0.1,
                        min_points: int = 200, rounds: int = 4, **kw):
    """ground_plane, refitted on the points below it while more than max_below_share of them lie more
    than below_m under it: soil seen through a dense canopy is half occluded in the other view and many
    of its matches land on the leaves above, so the most populated plane can be a false one above the
    true soil; the soil is the lowest well-supported plane."""
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    normal, d = ground_plane(pts, **kw)
    for _ in range(rounds):
        below = pts[heights(pts, normal, d) < -below_m]
        if len(below) < max(min_points, max_below_share * len(pts)):
            break
        normal, d = ground_plane(below, **kw)
    return normal, d


def heights(points: np.ndarray, normal: np.ndarray, d: float) -> np.ndarray:
    """Height above the ground plane of every point (same shape as points without the last axis)."""
    return np.asarray(points, float) @ np.asarray(normal, float) + d


def height_percentiles(h: np.ndarray, qs=(50, 75, 95)) -> dict[str, float]:
    """canopy_height_p<q> over the finite heights given (plant pixels), and canopy_height_sd."""
    h = np.asarray(h, float).ravel()
    h = h[np.isfinite(h)]
    if not len(h):
        return {f"canopy_height_p{q}": float("nan") for q in qs} | {"canopy_height_sd": float("nan")}
    out = {f"canopy_height_p{q}": float(v) for q, v in zip(qs, np.percentile(h, qs))}
    out["canopy_height_sd"] = float(h.std())
    return out


def spike_top_height(height_map: np.ndarray, spike_mask: np.ndarray, min_pixels: int = 60) -> tuple[float, int]:
    """Paper 000: each spike object's height is the 95th percentile of its pixels' heights; the mean of those.

    Spike objects are the 8-connected components of the mask with at least min_pixels finite heights.
    Returns (mean, number of objects); NaN and 0 without any."""
    _, comp = cv2.connectedComponents(spike_mask.astype(np.uint8), connectivity=8)
    ok = spike_mask & np.isfinite(height_map)
    comp, hv = comp[ok], height_map[ok]
    tops = []
    if len(comp):
        order = np.argsort(comp, kind="stable")
        comp, hv = comp[order], hv[order]
        starts = np.flatnonzero(np.r_[True, comp[1:] != comp[:-1]])
        for s, e in zip(starts, np.r_[starts[1:], len(comp)]):
            if e - s >= min_pixels:
                tops.append(float(np.percentile(hv[s:e], 95)))
    return (float(np.mean(tops)) if tops else float("nan")), len(tops)


def highest_point(points: np.ndarray, normal: np.ndarray, d: float, voxel_m: float = 0.01, sor_k: int = 50,
                  sor_std: float = 1.0, cluster_m: float = 0.05, min_cluster: int = 20, reattach: float = 1.5) -> float:
    """plant_height: the highest plant point above the ground after paper 001's clean-up (1 cm voxel grid,
    statistical outlier removal 50 / 1 sigma, Euclidean clusters of 5 cm): stray mismatches above the
    canopy go.

    The 1 sigma rule also strips the sparse top of the canopy (a leaf tip or an ear standing above the
    rest is a thin chain of voxels, and the sparser the voxels the higher they are): a removed voxel comes
    back when a chain of voxels at most ``reattach`` voxels apart joins it to a kept one (region growing
    from the kept surface), so only groups of removed voxels that touch nothing kept go. The height is that
    of the highest point inside a surviving voxel (its centroid sits up to half a voxel lower)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 10:
        return float("nan")
    voxel_of_point = cloud.voxel_index(pts, voxel_m)
    count = np.bincount(voxel_of_point)
    vox = np.stack([np.bincount(voxel_of_point, weights=pts[:, i]) for i in range(3)], axis=1) / count[:, None]
    keep = cloud.statistical_outlier_mask(vox, sor_k, sor_std)
    if keep.any() and not keep.all():
        keep = _grown_from(vox, keep, reattach * voxel_m)
    survivors = np.flatnonzero(keep)[cloud.euclidean_clusters(vox[keep], cluster_m, min_size=min_cluster) >= 0]
    if not len(survivors):
        return float("nan")
    alive = np.zeros(len(vox), bool)
    alive[survivors] = True
    return float(heights(pts[alive[voxel_of_point]], normal, d).max())


def _grown_from(vox: np.ndarray, keep: np.ndarray, link_m: float) -> np.ndarray:
    """keep plus every voxel joined to a kept one by a chain of voxels at most link_m apart."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(vox)
    pairs = cKDTree(vox).query_pairs(link_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    seeded = np.zeros(component.max() + 1, bool)
    seeded[component[keep]] = True
    return seeded[component]


# ---------------------------------------------------------------- surfaces

def grid_mesh(points: np.ndarray, valid: np.ndarray, step: int = 4, giant_factor: float = 6.0,
              focal_px: float | None = None):
    """2.5D mesh of the valid pixels on the image grid sampled every ``step`` pixels.

    On a regular grid the Delaunay triangulation is the split of each square cell into two triangles
    (the four corners are cocircular, either diagonal is Delaunay), so the cells are triangulated
    directly. Paper 000's size criterion removes "unnatural giant triangles" joining different leaves:
    a triangle goes when an edge is longer than giant_factor x step x the pixel size at its depth
    (Z / focal_px). Returns (vertices (N, 3), faces (M, 3))."""
    P = points[::step, ::step]
    V = valid[::step, ::step] & np.isfinite(P).all(axis=-1)
    h, w = V.shape
    idx = np.full((h, w), -1, np.int64)
    idx[V] = np.arange(V.sum())
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    tris = tris[(tris >= 0).all(axis=1)]
    verts = P[V]
    if len(tris) and focal_px:
        t = verts[tris]
        edges = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2).max(axis=1)
        limit = giant_factor * step * t[:, :, 2].mean(axis=1) / focal_px
        tris = tris[edges <= limit]
    return verts, tris


def triangle_areas_tilts(vertices: np.ndarray, faces: np.ndarray, up: np.ndarray):
    """Area (m2), tilt from horizontal of the plane (deg, 0..90, |n . up|) and centroid of each triangle."""
    t = vertices[faces]
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    up = np.asarray(up, float) / np.linalg.norm(up)
    cos = np.abs(cross @ up) / np.where(norm > 0, norm, 1.0)
    return 0.5 * norm, np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))), t.mean(axis=1)


def lai(areas: np.ndarray, centroids: np.ndarray, up: np.ndarray, s1: float) -> float:
    """Sum of area / S1 D^2 with D the vertical distance of each centroid below the camera (module docstring)."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    D = -(np.asarray(centroids, float) @ up)
    ok = D > 0
    return float((areas[ok] / (s1 * D[ok] ** 2)).sum())


def weighted_mean(values: np.ndarray, weights: np.ndarray) -> float:
    w = np.asarray(weights, float)
    return float((np.asarray(values, float) * w).sum() / w.sum()) if w.sum() > 0 else float("nan")


def leaf_angle_distribution(tilts_deg: np.ndarray, weights: np.ndarray, bin_deg: int = LAD_BIN_DEG) -> dict[str, float]:
    """``lad_<lo>_<hi>``: share of the weight (leaf area) with tilt in [lo, hi) deg; 90 falls in the last class."""
    n = 90 // bin_deg
    names = [f"lad_{i * bin_deg}_{(i + 1) * bin_deg}" for i in range(n)]
    w = np.asarray(weights, float)
    if w.sum() <= 0:
        return dict.fromkeys(names, float("nan"))
    cls = np.clip(np.floor((np.asarray(tilts_deg, float) + 1e-9) / bin_deg).astype(np.int64), 0, n - 1)
    return dict(zip(names, (np.bincount(cls, weights=w, minlength=n) / w.sum()).tolist()))


def lai_from_gap_fraction(gap: float, g: float, n_pixels: int | None = None) -> float:
    """Beer-Lambert at nadir: gap = exp(-G LAI) -> LAI = -ln(gap) / G, with G the mean |cos tilt| of the leaf
    area (the projection of unit leaf area on the ground). A gap of 0 is taken as half a pixel."""
    if not (g > 0):
        return float("nan")
    floor = 0.5 / n_pixels if n_pixels else 1e-6
    return float(-np.log(max(gap, floor)) / g)


def leaf_area_from_gap_profile(first_hit_heights: np.ndarray, n_gap: int, g: float, s1: float,
                               camera_height_m: float) -> tuple[float, float]:
    """Leaf area (m2) and LAI in the footprint pyramid from the heights where the pixel rays first hit the
    canopy (MacArthur-Horn): a ray gets below height h unobstructed with probability P(h) = share of the
    footprint's rays whose first hit is lower (soil rays: below everything), and under Beer-Lambert the
    leaf area index above h is L(h) = -ln P(h) / G. Each layer's leaf area is its LAI share times the
    pyramid's cross-section there, S1 (d - h)^2: hidden lower leaves stand over a wider ground than the
    visible top, which one height for the whole canopy misses. At the ground L is -ln(gap) / G, the plain
    gap-fraction LAI. first_hit_heights: the plant rays' heights (m above the ground; NaN: unknown, they
    count as plant at the height distribution of the others); n_gap: the soil rays."""
    h = np.asarray(first_hit_heights, float).ravel()
    n_plant = len(h)
    h = np.clip(np.sort(h[np.isfinite(h)])[::-1], 0.0, None)  # highest first
    n = n_plant + int(n_gap)
    if not (g > 0) or n == 0:
        return float("nan"), float("nan")
    if not len(h):
        h = np.zeros(1)
    p = 1.0 - (n_plant / n) * np.arange(len(h) + 1) / len(h)  # P(h) just above, then below, each hit, descending
    p = np.maximum(p, 0.5 / n)  # no gap at all: half a ray
    L = -np.log(p) / g
    dL = np.diff(L)
    area = float((dL * s1 * (camera_height_m - h) ** 2).sum())
    return area, float(L[-1])


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (SVD) of (N, 3) points: unit normal and RMS residual."""
    c = points - points.mean(axis=0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    return vt[2], float(s[2] / np.sqrt(len(points)))


def local_plane_tilts(points: np.ndarray, valid: np.ndarray, gray: np.ndarray, up: np.ndarray, focal_px: float,
                      sizes=(30, 20, 10), min_rois: int = 40, canny=(40, 100), max_rms_factor: float = 0.1,
                      max_jump_px: float = 8.0, stride: int | None = None):
    """Paper 000's local fitting: non-overlapping square ROIs of leaf pixels with no Canny edge, every pixel
    with a plausible height; one least-squares plane per ROI; its tilt from the normal. Sizes are tried
    from the largest; a smaller one is used while fewer than min_rois ROIs are found. A ROI whose RMS
    residual exceeds max_rms_factor x its width, or with a depth step between neighbouring pixels of more
    than max_jump_px pixel sizes (two leaves at different depths, which Canny misses when they look
    alike), is dropped. stride: ROIs start every stride pixels (None: ROIs tile the image without
    overlap, as in paper 000; size // 2 gives four times as many overlapping ROIs, which shrinks the
    sampling error of their mean on narrow leaves). canny None: no edge rule (the depth rules alone).

    Returns (tilts deg, ROI areas m2 (the fitted plane's area over the ROI), ROI size used)."""
    edges = cv2.Canny(gray, *canny) > 0 if canny else np.zeros(valid.shape, bool)
    ok = valid & ~edges & np.isfinite(points).all(axis=-1)
    up = np.asarray(up, float) / np.linalg.norm(up)
    tilts = areas = np.zeros(0)
    used = sizes[-1]
    for size in sizes:
        step = size if stride is None else max(1, min(int(stride), size))
        bad = cv2.integral((~ok).astype(np.uint8))  # (h+1, w+1) counts of unusable pixels
        r0 = np.arange(0, ok.shape[0] - size + 1, step)
        c0 = np.arange(0, ok.shape[1] - size + 1, step)
        R, Cc = np.meshgrid(r0, c0, indexing="ij")
        count = bad[R + size, Cc + size] - bad[R, Cc + size] - bad[R + size, Cc] + bad[R, Cc]
        rr, cc = R[count == 0], Cc[count == 0]
        if len(rr) == 0:
            continue
        windows = np.lib.stride_tricks.sliding_window_view(points, (size, size), axis=(0, 1))  # (h', w', 3, s, s)
        P = np.moveaxis(windows[rr, cc], 1, -1).reshape(len(rr), -1, 3)
        c = P - P.mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", c, c) / c.shape[1]
        evals, evecs = np.linalg.eigh(cov)
        normal = evecs[:, :, 0]
        rms = np.sqrt(np.maximum(evals[:, 0], 0))
        Z = P[..., 2].reshape(len(rr), size, size)
        pixel = Z.mean(axis=(1, 2)) / focal_px  # metres per pixel at the ROI
        jump = np.maximum(np.abs(np.diff(Z, axis=1)).max(axis=(1, 2)), np.abs(np.diff(Z, axis=2)).max(axis=(1, 2)))
        good = (rms <= max_rms_factor * size * pixel) & (jump <= max_jump_px * pixel)
        cos = np.abs(normal @ up)
        t = np.degrees(np.arccos(np.clip(cos, 0, 1)))
        # the ROI's area on the plane: its footprint on the image scaled by the plane's obliquity to the ray
        z = P[:, :, 2].mean(axis=1)
        ray = P.mean(axis=1)
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        inc = np.abs(np.einsum("ij,ij->i", normal, ray))
        a = (size * z / focal_px) ** 2 / np.maximum(inc, 0.05)
        tilts, areas, used = t[good], a[good], size
        if len(tilts) >= min_rois:
            break
    return tilts, areas, used


def smooth_disparity(disp: np.ndarray, valid: np.ndarray, ksize: int = 5) -> np.ndarray:
    """Paper 000's median filter on the depth (disparity) map, ignoring invalid pixels: invalid ones are set
    to alternating +/- huge values (a checkerboard) so they do not drag the median either way; pixels
    that were invalid stay NaN."""
    d = np.where(valid & np.isfinite(disp), disp, np.nan).astype(np.float32)
    fill = np.where((np.indices(d.shape).sum(axis=0) % 2) == 0, 1e6, -1e6).astype(np.float32)
    work = np.where(np.isnan(d), fill, d)
    out = ndimage.median_filter(work, size=ksize, mode="nearest") if ksize > 5 else cv2.medianBlur(work, ksize)
    out = out.astype(np.float32)
    out[np.isnan(d) | (np.abs(out) > 1e5)] = np.nan
    return out
