"""Space carving: the plant as the visual hull of its masks, seen from views at known poses.

A voxel is plant when it projects onto the plant in every view that sees it, so the hull holds whatever is
thin but seen from all round (stems, fruits), which stereo between views a few centimetres apart misses on
dark cloth. Carving runs coarse to fine: a voxel whose bounding sphere misses the mask cannot hold plant, so
only the children of kept voxels are tested at the next, halved size.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MAX_COARSE_VOXELS = 4e6  # a box this many coarse voxels big (a 0.6 m cube at 4 mm) is a wrong box or unit, not a plant


@dataclass
class View:
    """One camera view: its plant mask, intrinsics (OpenCV K, D) and world_from_camera pose (4x4, m)."""

    mask: np.ndarray
    K: np.ndarray
    D: np.ndarray
    world_from_camera: np.ndarray

    def __post_init__(self):
        # distance (px) of every pixel to the nearest plant pixel, capped at 255 (uint8 keeps 60 views small)
        dist = cv2.distanceTransform((~self.mask).astype(np.uint8), cv2.DIST_L2, 5)
        self.distance = np.minimum(dist, 255).astype(np.uint8)
        cam_from_world = np.linalg.inv(self.world_from_camera)
        self.R, self.t = cam_from_world[:3, :3], cam_from_world[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, depth) of world points: OpenCV's pinhole with radial and tangential distortion."""
        pc = points @ self.R.T + self.t
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = pc[:, 0] / z, pc[:, 1] / z
        k1, k2, p1, p2, k3 = (list(np.ravel(self.D)) + [0.0] * 5)[:5]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        K = self.K
        return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2], z


def _test(views: list[View], centres: np.ndarray, size: float, tolerance_px: float, max_misses: int,
          min_views: int) -> np.ndarray:
    """Which voxels (centres, edge ``size``) may hold plant."""
    misses = np.zeros(len(centres), np.int32)
    seen = np.zeros(len(centres), np.int32)
    radius = size * np.sqrt(3) / 2
    for v in views:
        u, w, z = v.project(centres)
        h, wd = v.mask.shape
        front = z > 0
        u, w = np.where(front, u, -1.0), np.where(front, w, -1.0)
        ok = (u > -0.5) & (u < wd - 0.5) & (w > -0.5) & (w < h - 0.5)  # also drops NaN and huge values
        ui = np.where(ok, np.round(np.where(ok, u, 0)), 0).astype(np.int64)
        vi = np.where(ok, np.round(np.where(ok, w, 0)), 0).astype(np.int64)
        inside = front & ok
        seen += inside
        d = np.full(len(centres), 255.0)
        d[inside] = v.distance[vi[inside], ui[inside]]
        allowed = np.where(z > 0, v.K[0, 0] * radius / np.maximum(z, 1e-9), 0) + tolerance_px
        misses += inside & (d > allowed)
    return (misses <= max_misses) & (seen >= min_views)


def coarse_grid(box: tuple, voxel: float, coarse_voxel: float) -> tuple:
    """(the box's low corner, voxels per axis at the coarse size, halvings to the finest, the coarse size); a
    ValueError for a box too large to start from."""
    lo = np.array([box[0], box[2], box[4]], float)
    hi = np.array([box[1], box[3], box[5]], float)
    levels = max(0, int(np.ceil(np.log2(coarse_voxel / voxel) - 1e-9)))
    size = voxel * 2 ** levels
    n = np.maximum(1, np.ceil((hi - lo) / size).astype(int))
    if np.prod(n.astype(float)) > MAX_COARSE_VOXELS:
        raise ValueError(f"the box holds {np.prod(n.astype(float)):.3g} voxels of {size * 1000:g} mm to start "
                         f"from (at most {MAX_COARSE_VOXELS:.0e}): a smaller box or a larger coarse voxel")
    return lo, n, levels, size


def carve(views: list[View], box: tuple, voxel: float, coarse_voxel: float, tolerance_px: float = 2.5,
          max_misses: int = 2, min_views: int = 10, chunk: int = 400_000) -> tuple[np.ndarray, np.ndarray, float]:
    """The kept voxels of ``box`` (x0, x1, y0, y1, z0, z1; m) at the finest size: (integer indices (N, 3) on a
    grid with its origin at the box's low corner, the origin, the voxel size reached)."""
    lo, n, levels, size = coarse_grid(box, voxel, coarse_voxel)
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3)
    children = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    for level in range(levels + 1):
        keep = np.zeros(len(idx), bool)
        for s in range(0, len(idx), chunk):
            centres = lo + (idx[s:s + chunk] + 0.5) * size
            keep[s:s + chunk] = _test(views, centres, size, tolerance_px, max_misses, min_views)
        idx = idx[keep]
        if level < levels:
            idx = (idx[:, None, :] * 2 + children[None]).reshape(-1, 3)
            size /= 2
    return idx, lo, size
