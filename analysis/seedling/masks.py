"""The leaf masks of a seedling image: the half-leaf edge of excess green, specks, growing, relabelling, the
fragments' borders and the pixel lattice's triangles."""

from __future__ import annotations


import cv2
import numpy as np


from .. import segment


def leaf_mask(rgb: np.ndarray, window: int = 5, contrast: float = 40.0) -> np.ndarray:
    """Plant pixels: the colour window of analysis.segment.plant_mask, with its edge decided at half-way.

    A pixel on a leaf's edge mixes leaf and background; the colour window takes
    it as plant from about a third leaf, which widens every leaf by about half
    a pixel (+1.5 % area on the simulator's seedlings at 0.42 mm/px). Within two pixels
    of the window's edge, where the excess green 2G - R - B spans more than
    ``contrast`` over a ``window`` square, a pixel is plant if its excess green
    is above the midpoint of that square's extremes: the half-leaf point, as
    excess green mixes linearly (measured: -0.15 % instead of +1.5 %).
    """
    core = segment.plant_mask(rgb)
    f = rgb.astype(np.float32)
    exg = 2 * f[..., 1] - f[..., 0] - f[..., 2]
    k = np.ones((window, window), np.uint8)
    lmax, lmin = cv2.dilate(exg, k), cv2.erode(exg, k)
    c8 = core.astype(np.uint8)
    band = (cv2.dilate(c8, np.ones((5, 5), np.uint8)) > 0) & ~(cv2.erode(c8, np.ones((5, 5), np.uint8)) > 0)
    decide = band & ((lmax - lmin) > contrast)
    out = core.copy()
    out[decide] = exg[decide] >= 0.5 * (lmax[decide] + lmin[decide])
    return out


def drop_specks(mask: np.ndarray, min_px: int) -> np.ndarray:
    _, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_px
    keep[0] = False
    return keep[lab]


def grow(seeds: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Every region pixel takes the label of its nearest seed pixel."""
    if not (seeds > 0).any():
        return np.where(region, 1, 0).astype(np.int32)
    src = (seeds == 0).astype(np.uint8)
    _, idx = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    # idx numbers the zero pixels of src (the seeds); map those numbers to their seed labels
    seed_rows, seed_cols = np.nonzero(src == 0)
    lut = np.zeros(idx.max() + 1, np.int32)
    lut[idx[seed_rows, seed_cols]] = seeds[seed_rows, seed_cols]
    return np.where(region, lut[idx], 0).astype(np.int32)


def relabel(lab: np.ndarray) -> np.ndarray:
    ids = np.unique(lab)
    ids = ids[ids > 0]
    lut = np.zeros(int(lab.max()) + 1, np.int32)
    lut[ids] = np.arange(1, len(ids) + 1)
    return lut[lab]


def border_pairs(frag: np.ndarray) -> dict:
    """For each pair of 4-adjacent labels (a < b): the rows and cols of the border pixels of both."""
    out_r, out_c, keys = [], [], []
    for dr, dc in ((0, 1), (1, 0)):
        a = frag[: frag.shape[0] - dr, : frag.shape[1] - dc]
        b = frag[dr:, dc:]
        sel = (a > 0) & (b > 0) & (a != b)
        r, c = np.nonzero(sel)
        lo, hi = np.minimum(a[sel], b[sel]), np.maximum(a[sel], b[sel])
        keys.append(lo.astype(np.int64) * 1_000_000 + hi)
        out_r.append(r)
        out_c.append(c)
    keys = np.concatenate(keys)
    rows, cols = np.concatenate(out_r), np.concatenate(out_c)
    pairs = {}
    for k in np.unique(keys):
        sel = keys == k
        pairs[(int(k // 1_000_000), int(k % 1_000_000))] = (rows[sel].astype(float), cols[sel].astype(float))
    return pairs


def lattice_triangles(grid: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Two triangles per lattice cell (the Delaunay triangulation of a square lattice) where the corners are in."""
    h, w = grid.shape
    inside = (rows + 1 < h) & (cols + 1 < w)
    r, c = rows[inside], cols[inside]
    p00, p01, p10, p11 = grid[r, c], grid[r, c + 1], grid[r + 1, c], grid[r + 1, c + 1]
    t1 = np.column_stack([p00, p01, p10])
    t2 = np.column_stack([p11, p10, p01])
    tris = np.concatenate([t1[(t1 >= 0).all(axis=1)], t2[(t2 >= 0).all(axis=1)]])
    return tris


# ---------------------------------------------------------------- traits of a pair
