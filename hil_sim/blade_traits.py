"""The truth of paper 003's 19 shape traits for a generated blade, from its exact flat outline.

The generator's blade is a polygon (hil_sim.seedlings.blade_outline: the
outline and its holes, metres); the quantities the traits are made of are
worked out on that polygon here, with the simulator's own arithmetic (exact
where a closed form exists: areas, perimeters, moments, hull, indents; the
inscribed circle by a search refined to a small fraction of the blade's size;
the box counts on points sampled far more densely than any image), and turned
into traits by protocol.shape_traits, the definitions the measurement uses.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from protocol.shape_traits import ISOTROPIC, MIN_HOLE_AREA_M2, ShapeQuantities, box_count_dimension, traits

SAMPLES_ACROSS = 1000  # interior and outline sampling for the inscribed circle and the box counts


def _area(p: np.ndarray) -> float:
    """Signed area (counter-clockwise positive)."""
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygon_area(p) -> float:
    """Unsigned area of a polygon (m2)."""
    return abs(_area(np.asarray(p, float)))


def _perimeter(p: np.ndarray) -> float:
    return float(np.sum(np.hypot(*(np.roll(p, -1, axis=0) - p).T)))


def _second_moments(p: np.ndarray) -> np.ndarray:
    """[A, Sx, Sy, Sxx, Sxy, Syy] of a polygon, summed over the triangles (origin, p_i, p_i+1)."""
    a, b = p, np.roll(p, -1, axis=0)
    t = 0.5 * (a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])  # signed triangle areas
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    return np.array([t.sum(), (t * (ax + bx)).sum() / 3, (t * (ay + by)).sum() / 3,
                     (t * (ax * ax + ax * bx + bx * bx)).sum() / 6,
                     (t * (2 * ax * ay + ax * by + bx * ay + 2 * bx * by)).sum() / 12,
                     (t * (ay * ay + ay * by + by * by)).sum() / 6])


def _ccw(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, float)
    return p if _area(p) >= 0 else p[::-1]


def _resample(p: np.ndarray, step: float) -> np.ndarray:
    q = np.roll(p, -1, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(*(q - p).T) / step).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    i = np.repeat(np.arange(len(p)), n)
    return p[i] + t[:, None] * (q[i] - p[i])


def _inside_grid(xs: np.ndarray, ys: np.ndarray, rings: list) -> np.ndarray:
    """(len(ys), len(xs)) mask of the grid points inside the blade: even-odd crossings of each row with every
    edge of the outline and the holes (a hole's inside is outside the blade)."""
    a = np.concatenate(rings)
    b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
    out = np.zeros((len(ys), len(xs)), bool)
    for i, y in enumerate(ys):
        hit = (a[:, 1] > y) != (b[:, 1] > y)
        x = np.sort(a[hit, 0] + (y - a[hit, 1]) * (b[hit, 0] - a[hit, 0]) / (b[hit, 1] - a[hit, 1]))
        out[i] = np.searchsorted(x, xs) % 2 == 1
    return out


def _grid(xs: np.ndarray, ys: np.ndarray, rings: list) -> np.ndarray:
    """The grid points inside the blade, (M, 2)."""
    X, Y = np.meshgrid(xs, ys)
    inside = _inside_grid(xs, ys, rings)
    return np.column_stack([X[inside], Y[inside]])


def _edge_distance(points: np.ndarray, rings: list) -> np.ndarray:
    """Exact distance of each point to the nearest edge segment of the rings."""
    a = np.concatenate(rings)
    ab = np.concatenate([np.roll(r, -1, axis=0) for r in rings]) - a
    len2 = np.maximum((ab**2).sum(axis=1), 1e-30)
    out = np.empty(len(points))
    for k in range(0, len(points), 512):
        rel = points[k:k + 512, None, :] - a[None]
        t = np.clip((rel * ab[None]).sum(axis=2) / len2, 0.0, 1.0)
        out[k:k + 512] = np.sqrt(((rel - t[..., None] * ab[None]) ** 2).sum(axis=2).min(axis=1))
    return out


def _inscribed_radius(outer: np.ndarray, holes: list, size: float) -> float:
    """Largest distance from a point of the blade to its edges: a coarse grid search on sampled edges, then
    refined four times around the best with exact distances to the edge segments (to 1/625 of the first grid
    step)."""
    rings = [outer, *holes]
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    step = size / 200
    grid = _grid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step), rings)
    d, _ = cKDTree(np.concatenate([_resample(r, step / 4) for r in rings])).query(grid)
    centre = grid[int(np.argmax(d))]
    for _ in range(4):
        offsets = np.arange(-15, 16) * step / 5
        grid = _grid(centre[0] + offsets, centre[1] + offsets, rings)
        d = _edge_distance(grid, rings)
        centre, best = grid[int(np.argmax(d))], float(d.max())
        step /= 5
    return best


def _indent_depths(outer: np.ndarray) -> list[float]:
    """Per stretch of the outline between consecutive hull vertices: its vertex farthest from the chord."""
    hull = sorted(int(v) for v in ConvexHull(outer).vertices)
    n, depths = len(outer), []
    for j, start in enumerate(hull):
        end = hull[(j + 1) % len(hull)]
        idx = np.arange(start, end + 1 if end > start else end + n + 1) % n
        a, b = outer[start], outer[end]
        chord = b - a
        rel = outer[idx] - a
        depths.append(float(np.max(np.abs(chord[0] * rel[:, 1] - chord[1] * rel[:, 0])) / np.hypot(*chord)))
    return depths


def blade_shape_traits(outer, holes=()) -> dict[str, float]:
    """The 19 traits (protocol.shape_traits) of a flat blade: outer outline and holes, (N, 2) metres each."""
    outer = _ccw(outer)
    holes = [_ccw(h) for h in holes if abs(_area(np.asarray(h, float))) >= MIN_HOLE_AREA_M2]
    m = _second_moments(outer) - sum((_second_moments(h) for h in holes), np.zeros(6))
    area, sx, sy, sxx, sxy, syy = m
    cx, cy = sx / area, sy / area
    cov = np.array([[sxx / area - cx * cx, sxy / area - cx * cy], [sxy / area - cx * cy, syy / area - cy * cy]])
    lam, axes = np.linalg.eigh(cov)
    if lam[1] > ISOTROPIC * lam[0]:
        extent = np.ptp(outer @ axes, axis=0)
        long_side, short_side = float(extent.max()), float(extent.min())
    else:
        (_, _), (bw, bh), _ = cv2.minAreaRect((outer * 1e3).astype(np.float32))
        long_side, short_side = max(bw, bh) / 1e3, min(bw, bh) / 1e3
    hull = ConvexHull(outer)
    _, enclosing = cv2.minEnclosingCircle((outer * 1e3).astype(np.float32))
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    size = float((hi - lo).max())
    step = size / SAMPLES_ACROSS
    xs, ys = np.arange(lo[0] + step / 2, hi[0], step), np.arange(lo[1] + step / 2, hi[1], step)
    edge = np.concatenate([_resample(b, step) for b in [outer, *holes]])
    q = ShapeQuantities(
        area=float(area), perimeter=_perimeter(outer), hull_area=float(hull.volume),
        hull_perimeter=float(hull.area), long_side=long_side, short_side=short_side,
        moment_major=float(lam[1]), moment_minor=float(lam[0]),
        inscribed_radius=_inscribed_radius(outer, holes, size), enclosing_radius=float(enclosing) / 1e3,
        sfd=box_count_dimension(edge, lo, size), ifd=box_count_dimension(_grid(xs, ys, [outer, *holes]), lo, size),
        indent_depths=_indent_depths(outer), hole_areas=[_area(h) for h in holes],
        hole_perimeters=[_perimeter(h) for h in holes])
    return traits(q)

