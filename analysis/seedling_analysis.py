"""Paper 003's analysis: a potted seedling seen from above, traits per plant and per leaf of each pair.

Per pair (the rectified left view is the reference):

1. rectify, and match (analysis.disparity.compute_disparity: SGBM with the
   left-right check and hole filling; pairs wider than ``match_width_px`` are
   matched 2x2-binned), over the depths from the belt/soil up to ``max_top_m``;
2. plant pixels by colour (analysis.segment.plant_mask), their edge decided at
   the half-leaf point of excess green (``leaf_mask``);
3. petioles and the stem off: a morphological opening of ``petiole_opening_m``
   (paper 003: "morphological opening operation is used to remove the stem");
   what the opening took goes back unless it is long (``petiole_min_length_m``)
   and thin (``petiole_max_width_m``): teeth, tips and the foreshortened lobes
   of steep leaves are blade;
4. leaf instances: connected blade regions, cut where the smoothed depth has
   a kink or step (a leaf lying over another), the fragments merged again
   where their fitted surfaces meet (the same leaf; a fragment with too few
   trustworthy depths joins its longest-bordering neighbour); regions under
   ``min_leaf_area_m2`` (the hub where the petioles meet) are not leaves;
5. per leaf a smooth surface: disparity as a cubic in image coordinates,
   fitted with trimming to the disparities that passed the left-right check
   (a plane has disparity linear in the pixel coordinates, so this is exact
   for planes), every leaf pixel lifted onto it;
6. leaf area: the Delaunay triangulation of the pixel lattice (each cell in
   two triangles) lifted to 3D, with the half-pixel outline correction of
   analysis.traits.LeafSurface (2 x vertices / triangles, exact on a lattice);
7. reference planes by RANSAC: the soil, and above it the pot rim;
   plant height (paper 003): from the pot rim to the highest leaf point (the
   leaf's crest refitted locally);
8. shape traits (analysis.leaf_shape): each leaf's mask mapped onto its own
   best-fit plane (inverse mapping through the fitted surface) at the
   image's resolution there, then the 19 traits of that flat mask;
9. shape class (analysis.shape_classifier, paper 003's SVM): per leaf from its
   traits, and the plant's as the class with the most leaf area.

Samples are ``pair_NNNN/plant`` and ``pair_NNNN/leaf_KK``, leaves numbered by
decreasing area (a simulated log's leaves are matched to the true ones
afterwards, by analysis.evaluation). The depth searched starts from the
cameras' height above the belt: the calibration's ``world_from_left`` or
``camera_height_m`` (then the cameras look straight down), one of which the
log must have. Leaf area counts what the cameras see: the parts of a leaf
hidden under another are missed (paper 003 recovers them only for round
leaves, by ellipse fitting; not done here).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from protocol.errors import UserError

from . import cloud, evaluation, leaf_shape, segment
from .logread import LogError, LogReader, StereoPair
from .pairpool import analysed_pairs
from .results import Result
from .stereo import Rectifier
from .traits import Trait, write_traits_csv


@dataclass
class SeedlingSettings:
    max_top_m: float = 0.40  # highest anything reaches above the world ground (the belt): nearest depth searched
    min_ground_m: float = 0.08  # the lowest surface that matters (the soil) is above this: farthest depth searched
    match_width_px: int = 1300  # wider pairs are matched 2x2-binned
    petiole_opening_m: float = 0.0045  # opening disc diameter: wider than a petiole, narrower than any blade part
    petiole_min_length_m: float = 0.008  # opening residue longer than this is petiole or stem where it is
    petiole_max_width_m: float = 0.003  # no wider than this
    depth_scale_m: float = 0.0013  # depth is smoothed over, and its second difference taken across, this distance
    depth_edge_m: float = 0.0006  # a second difference above this marks a leaf's edge over another leaf
    # (stereo noise: 99 % of a leaf's interior stays below 0.35 mm at 0.42 mm/px; a 3 mm step peaks near 1 mm)
    merge_m: float = 0.002  # fragments whose surfaces meet within this along their border are one leaf
    # (leaves overlap at least 3 mm apart in the scene; measured gaps between distinct leaves: 10-40 mm)
    min_leaf_area_m2: float = 150e-6  # the hub where the petioles meet (~100 mm2) is smaller, a young leaf larger
    min_fragment_px: int = 150
    reliable_share: float = 0.6  # a fragment whose surface agrees with fewer of its pixels is not judged on its own
    plane_threshold_m: float = 0.003  # soil disparities are noisy (dark): 1 mm median, 2.2 mm p90 at 0.42 mm/px
    soil_margin_m: float = 0.02  # the soil is looked for within this distance of the plant's outline (image)
    top_radius_m: float = 0.006  # the leaf's crest is refitted over this radius
    rim_min_m: float = 0.006  # the pot rim is 6..80 mm above the soil
    rim_max_m: float = 0.08
    surface_degree: int = 3
    shape_pixel_m: float | None = None  # raster of the flattened leaf (default: the image's resolution at the leaf)
    shape_traits: bool = True
    shape_classes: bool = True  # paper 003's shape class of each leaf from its traits (analysis.shape_classifier)


def _tick(timings: dict, name: str, t0: float) -> float:
    t1 = time.perf_counter()
    timings.setdefault(name, []).append(t1 - t0)
    return t1


def _disparity(left: np.ndarray, right: np.ndarray, lo: int, num: int, binning: int) -> tuple[np.ndarray, np.ndarray]:
    """(filled, checked) disparity: the refined matcher's dense map, and its pixels that passed the
    left-right check (NaN elsewhere). Surfaces are fitted to the checked ones only: a filled value is
    a guess from the neighbours, and on a steep leaf next to the soil it is the soil's."""
    try:
        from .disparity import DisparitySettings, compute_disparity_details
    except ImportError:  # the refined matcher not installed: plain SGBM, its own consistency check
        from .stereo import SgbmParams, sgbm_disparity

        d = sgbm_disparity(left, right, SgbmParams(min_disparity=lo, num_disparities=num))
        return d, d
    # the seedling's figures were tuned with the full left-right check (a second SGBM pass)
    r = compute_disparity_details(left, right, DisparitySettings(min_disparity=lo, num_disparities=num,
                                                                 binning=binning, mode="sgbm", lr_check="full"))
    return r.disparity, r.checked


def _poly(c: np.ndarray, r: np.ndarray, degree: int) -> np.ndarray:
    return np.stack([c**i * r ** (t - i) for t in range(degree + 1) for i in range(t + 1)], axis=1)


class SurfaceFit:
    """Disparity of one leaf as a polynomial in image coordinates, fitted with trimming."""

    def __init__(self, cols, rows, disp, degree=3, rounds=3, sigmas=3.0, min_resid=0.15):
        self.c0, self.r0 = float(np.mean(cols)), float(np.mean(rows))
        self.s = max(float(np.ptp(cols)), float(np.ptp(rows)), 1.0) / 2
        while degree > 1 and len(cols) < 6 * (degree + 1) * (degree + 2) // 2:
            degree -= 1
        self.degree = degree
        A = self._design(cols, rows)
        keep = np.ones(len(disp), bool)
        for _ in range(rounds + 1):
            self.coef, *_ = np.linalg.lstsq(A[keep], disp[keep], rcond=None)
            res = disp - A @ self.coef
            sigma = 1.4826 * np.median(np.abs(res[keep]))
            keep = np.abs(res) <= max(sigmas * sigma, min_resid)
        self.inliers = int(keep.sum())
        self.rms = float(np.sqrt(np.mean(res[keep] ** 2)))

    def _design(self, cols, rows):
        return _poly((np.asarray(cols, float) - self.c0) / self.s, (np.asarray(rows, float) - self.r0) / self.s,
                     self.degree)

    def __call__(self, cols, rows) -> np.ndarray:
        return self._design(cols, rows) @ self.coef


class SeedlingAnalyzer:
    """One calibration's rectification, search range and geometry; ``process(pair)`` per pair."""

    def __init__(self, rect: Rectifier, settings: SeedlingSettings | None = None):
        self.rect = rect
        self.s = settings or SeedlingSettings()
        cam_z = camera_height(rect.calib)
        self.world_from_rect = rect.world_from_rectified()
        if rect.calib.world_from_left is None:  # a height alone: the cameras look straight down (paper 003's rig)
            self.world_from_rect = nadir_pose(cam_z) @ self.world_from_rect
        zmin = max(0.05, cam_z - self.s.max_top_m)
        zmax = max(zmin + 0.05, cam_z - self.s.min_ground_m)
        w = rect.calib.image_size[0]
        self.binning = 2 if w > self.s.match_width_px else 1
        lo, num = rect.disparity_range(zmin, zmax)
        step = 16 * self.binning
        self.lo, self.num = lo, int(math.ceil(num / step) * step)
        self.f = rect.focal_px
        self.fb = rect.focal_px * rect.baseline_m
        self.cx, self.cy = float(rect.P1[0, 2]), float(rect.P1[1, 2])
        self.cam_z = cam_z
        self.debug: dict | None = None  # set to a dict to collect the instance step's fragments and gaps

    # -- geometry
    def points(self, cols, rows, disp) -> np.ndarray:
        """Rectified-left 3D points of pixels with disparities (Q's arithmetic, vectorised)."""
        Z = self.fb / disp
        return np.column_stack([(cols - self.cx) * Z / self.f, (rows - self.cy) * Z / self.f, Z])

    def to_world(self, pts: np.ndarray) -> np.ndarray:
        return cloud.transform(pts, self.world_from_rect)

    # -- the steps
    def process(self, pair: StereoPair, timings: dict) -> dict:
        s = self.s
        t = time.perf_counter()
        left, right = self.rect.rectify(pair.left, pair.right)
        t = _tick(timings, "rectify", t)
        filled, disp = _disparity(left, right, self.lo, self.num, self.binning)
        t = _tick(timings, "disparity", t)
        plant = leaf_mask(left)
        plant = _drop_specks(plant, 200)
        t = _tick(timings, "segment", t)
        view = {"left": left, "disparity": filled, "checked": disp, "mask": plant}
        with np.errstate(divide="ignore", invalid="ignore"):
            zs = self.fb / disp[plant & np.isfinite(disp) & (disp > 0)]
        px_m = float(np.median(zs)) / self.f if len(zs) else 0.0
        planes = self.reference_planes(disp, plant, px_m)
        t = _tick(timings, "planes", t)
        if not plant.any() or px_m <= 0:
            view.update(leaves=[], instances=np.zeros(plant.shape, np.int32), planes=planes, px_m=float("nan"))
            return view
        blade = self.blade_mask(plant, px_m)
        inst = self.instances(blade, disp, px_m)
        t = _tick(timings, "instances", t)
        leaves = []
        for k in range(1, int(inst.max()) + 1):
            rows, cols = np.nonzero(inst == k)
            if len(rows) * px_m**2 < s.min_leaf_area_m2 * 0.5:
                continue
            leaf = self.leaf(rows, cols, disp, inst.shape)
            if leaf is not None and leaf["area"] >= s.min_leaf_area_m2:
                leaf["instance"] = k
                leaves.append(leaf)
        t = _tick(timings, "surfaces", t)
        if s.shape_traits:
            for leaf in leaves:
                try:
                    leaf["shape"] = self.flat_shape(leaf, inst == leaf["instance"], px_m)
                except (ValueError, np.linalg.LinAlgError):
                    leaf["shape"] = None
            _tick(timings, "shape", t)
        view.update(leaves=leaves, instances=inst, planes=planes, px_m=px_m, blade=blade)
        return view

    def blade_mask(self, plant: np.ndarray, px_m: float) -> np.ndarray:
        """The plant without petioles and stem (step 3).

        The opening takes the petioles, and whatever else is narrower than its disc: marginal
        teeth and tips (short pieces, given back), and on a steep leaf, whose width the top view
        foreshortens, whole lobes joined to the petiole. Of the long pieces, only the pixels
        where the plant is at most ``petiole_max_width_m`` wide are petiole; the rest goes back.
        """
        s = self.s
        k = max(3, int(round(s.petiole_opening_m / px_m)) | 1)
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        m = plant.astype(np.uint8)
        opened = cv2.morphologyEx(m, cv2.MORPH_OPEN, disc)
        residue = (m > 0) & (opened == 0)
        _, lab, stats, _ = cv2.connectedComponentsWithStats(residue.astype(np.uint8), connectivity=8)
        long_px = np.hypot(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
        long = long_px * px_m > s.petiole_min_length_m
        long[0] = False
        half = s.petiole_max_width_m / 2 / px_m  # px
        dt = cv2.distanceTransform(m, cv2.DIST_L2, 3)
        r = max(1, int(round(half)))
        local_half = cv2.dilate(dt, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        petiole = long[lab] & (local_half <= half + 0.5)
        return (opened > 0) | (residue & ~petiole)

    def instances(self, blade: np.ndarray, disp: np.ndarray, px_m: float) -> np.ndarray:
        """Label image of leaves (step 4): 0 nothing, 1.. leaves."""
        s = self.s
        with np.errstate(divide="ignore", invalid="ignore"):
            Z = np.where(np.isfinite(disp) & (disp > 0), self.fb / disp, np.nan).astype(np.float32)
        valid = blade & np.isfinite(Z)
        sigma = max(1.0, s.depth_scale_m / px_m)
        weight = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), sigma)
        Zs = cv2.GaussianBlur(np.where(valid, Z, 0).astype(np.float32), (0, 0), sigma) / np.maximum(weight, 1e-6)
        Zs[weight < 0.3] = 0  # too far from any valid depth to judge
        step = max(2, int(round(s.depth_scale_m / px_m)))
        edge = np.zeros(blade.shape, bool)
        for axis in (0, 1):
            fwd = np.roll(Zs, -step, axis=axis)
            bwd = np.roll(Zs, step, axis=axis)
            second = np.abs(fwd + bwd - 2 * Zs)
            ok = (fwd > 0) & (bwd > 0) & (Zs > 0)
            edge |= ok & (second > s.depth_edge_m)
        edge &= blade
        inner = blade & ~edge
        n, frag = cv2.connectedComponents(inner.astype(np.uint8), connectivity=4)
        # hand the edge pixels (and any tiny fragment) to the nearest fragment
        sizes = np.bincount(frag.ravel(), minlength=n)
        small = sizes < s.min_fragment_px
        small[0] = True
        seeds = np.where(small[frag], 0, frag)
        frag = _grow(seeds, blade)
        if self.debug is not None:
            self.debug["fragments"] = frag.copy()
            self.debug["edge"] = edge
        ids = np.unique(frag[frag > 0])
        if len(ids) <= 1:
            return _relabel(frag)
        # merge fragments whose fitted surfaces meet along their common border
        rows, cols = np.nonzero(frag > 0)
        labs = frag[rows, cols]
        fits = {}
        for i in ids:
            sel = labs == i
            d = disp[rows[sel], cols[sel]]
            ok = np.isfinite(d) & (d > 0)
            if ok.sum() >= 30:
                fit = SurfaceFit(cols[sel][ok], rows[sel][ok], d[ok], degree=2)
                if fit.inliers >= s.reliable_share * sel.sum():
                    fits[i] = fit  # else too few pixels with a depth it agrees with: judged by its neighbours
        pairs = _border_pairs(frag)
        longest: dict[int, tuple[int, int]] = {}  # fragment -> (border length, neighbour)
        for (a, b), (pr, _) in pairs.items():
            for x, y in ((a, b), (b, a)):
                if len(pr) > longest.get(x, (0, 0))[0]:
                    longest[x] = (len(pr), y)
        parent = {i: i for i in ids}

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for (a, b), (pr, pc) in pairs.items():
            if a not in fits or b not in fits:  # an unreliable fragment joins its longest-bordering neighbour
                if (a not in fits and longest[a][1] == b) or (b not in fits and longest[b][1] == a):
                    parent[find(a)] = find(b)
                continue
            da, db = fits[a](pc, pr), fits[b](pc, pr)
            with np.errstate(divide="ignore", invalid="ignore"):
                gap = np.abs(self.fb / da - self.fb / db)
            if self.debug is not None:
                self.debug.setdefault("gaps", []).append((a, b, len(pr), float(np.nanmedian(gap))))
            if np.nanmedian(gap) <= s.merge_m:
                parent[find(a)] = find(b)
        roots = np.zeros(int(frag.max()) + 1, np.int32)
        for i in ids:
            roots[i] = find(i)
        return _relabel(roots[frag])

    def leaf(self, rows, cols, disp, shape) -> dict | None:
        """Surface, lifted points and area of one leaf (steps 5-6)."""
        d = disp[rows, cols]
        ok = np.isfinite(d) & (d > 0)
        if ok.sum() < 30:
            return None
        fit = SurfaceFit(cols[ok], rows[ok], d[ok], degree=self.s.surface_degree)
        dl = fit(cols, rows)
        if not np.all(dl > 0):
            return None
        P = self.points(cols.astype(float), rows.astype(float), dl)
        grid = -np.ones(shape, np.int64)
        grid[rows, cols] = np.arange(len(rows))
        tris = _lattice_triangles(grid, rows, cols)
        if len(tris) == 0:
            return None
        a, b, c = P[tris[:, 0]], P[tris[:, 1]], P[tris[:, 2]]
        mesh_area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
        area = mesh_area * 2 * len(np.unique(tris)) / len(tris)
        return {"rows": rows, "cols": cols, "points": P, "area": area, "mesh_area": mesh_area, "fit": fit,
                "triangles": len(tris)}

    def leaf_top(self, leaf: dict, disp: np.ndarray, n: np.ndarray, d: float, px_m: float) -> float:
        """Height of the leaf's highest point above the plane n.x + d = 0: a quadratic refitted to the
        measured disparities within ``top_radius_m`` of the whole-leaf surface's highest pixel (the
        cubic over the whole leaf rounds a sharp crest off by a few mm on steep young leaves)."""
        h = self.to_world(leaf["points"]) @ n + d
        i = int(np.argmax(h))
        rows, cols = leaf["rows"], leaf["cols"]
        near = np.hypot(rows - rows[i], cols - cols[i]) * px_m <= self.s.top_radius_m
        r, c = rows[near], cols[near]
        dd = disp[r, c]
        ok = np.isfinite(dd) & (dd > 0)
        if ok.sum() < 30:
            return float(h[i])
        local = SurfaceFit(c[ok], r[ok], dd[ok], degree=2)
        P = self.points(c.astype(float), r.astype(float), local(c, r))
        return float(max(h[i], (self.to_world(P) @ n + d).max())) if np.all(local(c, r) > 0) else float(h[i])

    def reference_planes(self, disp: np.ndarray, plant: np.ndarray, px_m: float = 0.0) -> dict:
        """Soil plane and pot rim plane in the world frame (step 7), each (normal, d, inliers) or None.

        The soil is the dominant plane among the background pixels near the plant (within
        ``soil_margin_m`` of its convex hull: beyond the pot, the belt lies outside the depths
        searched and its disparities are junk); the rim is the dominant plane parallel to it,
        ``rim_min_m`` to ``rim_max_m`` above it, among all background pixels.
        """
        s = self.s
        out = {"soil": None, "rim": None}
        bg = ~cv2.dilate(plant.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        sub = np.zeros_like(bg)
        sub[::4, ::4] = True
        with np.errstate(invalid="ignore"):
            sel = bg & sub & np.isfinite(disp) & (disp > self.lo) & (disp < self.lo + self.num - 1)
        near = np.ones(plant.shape, bool)
        if plant.any() and px_m > 0:  # on a 4x coarser grid: the margin is ~100 px at full size
            small = plant[::4, ::4].astype(np.uint8)
            pr, pc = np.nonzero(small)
            hull_img = np.zeros_like(small)
            cv2.fillConvexPoly(hull_img, cv2.convexHull(np.column_stack([pc, pr]).astype(np.int32)), 1)
            m = max(1, int(round(s.soil_margin_m / px_m / 4)))
            hull_img = cv2.dilate(hull_img, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1, 2 * m + 1)))
            near = np.zeros(plant.shape, bool)
            near[::4, ::4] = hull_img > 0
        rng = np.random.default_rng(0)

        def world(mask, limit=20_000):  # RANSAC scores every hypothesis on every point: 20 k are plenty
            rows, cols = np.nonzero(mask)
            if len(rows) > limit:
                pick = rng.choice(len(rows), limit, replace=False)
                rows, cols = rows[pick], cols[pick]
            return self.to_world(self.points(cols.astype(float), rows.astype(float), disp[rows, cols].astype(float)))

        soil_pts = world(sel & near)
        if len(soil_pts) < 100:
            return out
        try:
            n, d, inl = cloud.fit_plane_ransac(soil_pts, s.plane_threshold_m, 1000, max_tilt_deg=20.0, rng=rng)
        except ValueError:
            return out
        out["soil"] = (n, d, int(inl.sum()))
        pts = world(sel, 60_000)
        h = pts @ n + d
        above = pts[(h > s.rim_min_m) & (h < s.rim_max_m)]
        if len(above) >= 100:
            try:
                n2, d2, inl2 = cloud.fit_plane_ransac(above, 0.0015, 1000, max_tilt_deg=8.0, axis=n, rng=rng)
                if inl2.sum() >= 50:
                    out["rim"] = (n2, d2, int(inl2.sum()))
            except ValueError:
                pass
        return out

    def flat_shape(self, leaf: dict, mask: np.ndarray, px_m: float) -> dict:
        """The 19 traits of the leaf's mask mapped onto its best-fit plane (step 8)."""
        P = leaf["points"]
        centroid = P.mean(axis=0)
        _, vecs = np.linalg.eigh(np.cov((P - centroid).T))
        frame = vecs[:, ::-1].copy()
        frame[:, 2] = np.cross(frame[:, 0], frame[:, 1])
        local = (P - centroid) @ frame
        uv, w = local[:, :2], local[:, 2]
        scale = np.abs(uv).max()
        deg = 3 if len(uv) > 200 else 1
        A = _poly(uv[:, 0] / scale, uv[:, 1] / scale, deg)
        coef, *_ = np.linalg.lstsq(A, w, rcond=None)
        cell = self.s.shape_pixel_m or px_m
        lo, hi = uv.min(axis=0) - 3 * cell, uv.max(axis=0) + 3 * cell
        gu = np.arange(lo[0], hi[0], cell)
        gv = np.arange(lo[1], hi[1], cell)
        U, V = np.meshgrid(gu, gv)
        uu, vv = U.ravel(), V.ravel()
        ww = _poly(uu / scale, vv / scale, deg) @ coef
        X = centroid + np.column_stack([uu, vv, ww]) @ frame.T
        c = self.f * X[:, 0] / X[:, 2] + self.cx
        r = self.f * X[:, 1] / X[:, 2] + self.cy
        # bilinear, then half-way: the edge keeps the image's sub-pixel position (nearest would stair-step it)
        flat = cv2.remap(mask.astype(np.float32), c.reshape(U.shape).astype(np.float32),
                         r.reshape(U.shape).astype(np.float32), cv2.INTER_LINEAR, borderValue=0.0) >= 0.5
        return leaf_shape.mask_traits(flat, cell)


def camera_height(calib) -> float:
    """The cameras' height above the belt (m): from the calibration's world_from_left, else its camera_height_m;
    without either the depth range cannot be known, and that is an error naming both."""
    if calib.world_from_left is not None:
        return float(calib.world_from_left[2, 3])
    if calib.camera_height_m is not None:
        return float(calib.camera_height_m)
    raise UserError("the calibration has neither world_from_left nor camera_height_m: the seedling analysis needs "
                    "the cameras' height above the belt (add \"camera_height_m\": metres to calibration.json)")


def nadir_pose(height_m: float) -> np.ndarray:
    """world_from_left of a camera looking straight down from ``height_m`` above the ground (z up, world x along
    the image rows, world y against the image columns' direction)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = height_m
    return T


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


def _drop_specks(mask: np.ndarray, min_px: int) -> np.ndarray:
    _, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_px
    keep[0] = False
    return keep[lab]


def _grow(seeds: np.ndarray, region: np.ndarray) -> np.ndarray:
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


def _relabel(lab: np.ndarray) -> np.ndarray:
    ids = np.unique(lab)
    ids = ids[ids > 0]
    lut = np.zeros(int(lab.max()) + 1, np.int32)
    lut[ids] = np.arange(1, len(ids) + 1)
    return lut[lab]


def _border_pairs(frag: np.ndarray) -> dict:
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


def _lattice_triangles(grid: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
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

def pair_traits(view: dict, analyzer: SeedlingAnalyzer, sample: str, leaf_names: list[str],
                classifier=None) -> tuple[list, dict]:
    """Trait rows of one pair: the plant and each leaf; with a ``classifier`` (analysis.shape_classifier's
    ShapeClassifier) each leaf's shape class and the plant's too."""
    T = Trait
    out: list = []
    diag: dict = {}
    planes = view["planes"]
    leaves = view["leaves"]
    area_method = "Delaunay mesh of the leaf pixels lifted onto a cubic disparity surface, outline-corrected"
    ref = planes["rim"] or planes["soil"]
    if ref is not None and leaves:
        n, d, _ = ref
        top = max(analyzer.leaf_top(lf, view["checked"], n, d, view["px_m"]) for lf in leaves)
        what = "pot rim" if planes["rim"] else "soil (no pot rim found)"
        out.append(T(f"{sample}/plant", "plant_height", top, "m",
                     f"highest leaf point above the {what} plane (RANSAC), along its normal"))
        diag["reference"] = what
    out.append(T(f"{sample}/plant", "leaf_area", float(sum(lf["area"] for lf in leaves)), "m2",
                 "sum over leaves of the " + area_method))
    out.append(T(f"{sample}/plant", "leaf_count", float(len(leaves)), "1",
                 "blade regions after the petiole opening, split at depth jumps"))
    for leaf, name in zip(leaves, leaf_names):
        out.append(T(f"{sample}/{name}", "leaf_area", leaf["area"], "m2", area_method))
        if leaf.get("shape"):
            for k in leaf_shape.FEATURES:
                out.append(T(f"{sample}/{name}", k, leaf["shape"][k], leaf_shape.unit(k),
                             "paper 003 trait of the leaf mask mapped onto its best-fit plane"))
    if classifier is not None:
        out += classifier.trait_rows(leaves, leaf_names, sample)
    return out, diag


def leaf_names(view: dict) -> list[str]:
    """Names of the pair's leaves, by decreasing area: leaf_00 the largest."""
    order = np.argsort([-lf["area"] for lf in view["leaves"]], kind="stable")
    names = [""] * len(order)
    for rank, i in enumerate(order):
        names[i] = f"leaf_{rank:02d}"
    return names


class PairJob:
    """One worker's seedling analysis of a pair (analysis.pairpool): its trait rows, diagnostics, leaf points,
    what scoring needs (the plant mask packed, each leaf's pixels) and, for the rrd, the view; only these cross
    back to analyze_log."""

    def __init__(self, calibration, settings: SeedlingSettings | None, rrd: bool):
        self.rect = Rectifier.from_calibration(calibration)
        self.analyzer = SeedlingAnalyzer(self.rect, settings)
        self.classifier = None
        if self.analyzer.s.shape_traits and self.analyzer.s.shape_classes:
            from .shape_classifier import ShapeClassifier

            self.classifier = ShapeClassifier.load()
        self.rrd = rrd

    def __call__(self, pair, timings: dict) -> dict:
        view = self.analyzer.process(pair, timings)
        sample = f"pair_{pair.sequence:04d}"
        names = leaf_names(view)
        rows, d = pair_traits(view, self.analyzer, sample, names, self.classifier)
        order = sorted(range(len(names)), key=names.__getitem__)
        evidence = {"sample": sample, "sequence": pair.sequence, "mask": evaluation.pack_mask(view["mask"]),
                    "leaves": [(names[i], view["leaves"][i]["rows"].astype(np.uint16),
                                view["leaves"][i]["cols"].astype(np.uint16)) for i in order]}
        pts = [self.analyzer.to_world(lf["points"]) for lf in view["leaves"]]
        cols = [view["left"][lf["rows"], lf["cols"]] for lf in view["leaves"]]
        points = np.concatenate(pts) if pts else np.zeros((0, 3))
        colours = np.concatenate(cols) if cols else np.zeros((0, 3), np.uint8)
        if self.rrd:
            view["points"], view["colors"] = points[::4], colours[::4]
        return {"sample": sample, "rows": rows, "reference": d.get("reference"), "evidence": evidence,
                "points": points, "colours": colours, "view": view if self.rrd else None}


def analyze_log(reader: LogReader, info, out: Path, rrd: bool = True,
                settings: SeedlingSettings | None = None, workers: int | None = None) -> Result:
    """`phenorig analyze` of a seedling log (analysis/pipeline.py dispatches here); the pairs are analysed on
    ``workers`` processes (default: every core; analysis.pairpool)."""
    out = Path(out)
    try:
        camera_height(info.calibration)
    except UserError as e:
        raise LogError(f"{reader.path}: {e}") from None
    rect = Rectifier.from_calibration(info.calibration)
    timings: dict = {}
    rec = None
    if rrd:
        from .rrd import AnalysisRecording

        rec = AnalysisRecording(out / "analysis.rrd", rect)
    measured, evidence, diag = [], [], {"segmentation_accuracy": [], "reference": []}
    clouds, colours = [], []
    n = 0
    for pair, res in analysed_pairs(PairJob, (info.calibration, settings, rrd), reader.pairs(truth=False), workers,
                                    timings):
        measured += res["rows"]
        diag["reference"].append(res["reference"])
        if info.sim_truth is not None:  # what the scoring step needs; kept only when there is truth to score
            evidence.append(res["evidence"])
        if len(res["points"]):
            clouds.append(res["points"])
            colours.append(res["colours"])
        if rec:
            rec.log_view(n, pair, res["view"])
        n += 1
    if n == 0:
        raise LogError(f"{reader.path}: the log has no complete stereo pairs")
    write_traits_csv(out / "traits.csv", measured)
    if clouds:
        cloud.write_ply(out / "cloud.ply", np.concatenate(clouds), np.concatenate(colours))
    result = Result(measured, timings=timings, pairs=n, diagnostics=diag)
    if info.sim_truth is not None:
        result.truth_rows = evaluation.score_seedling(reader, info, rect, measured, evidence, out, diag)
    if rec:
        rec.close()
    return result
