"""One pair of a seedling log (paper 003): disparity, leaf instances, their surfaces, areas and heights."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np

from protocol.errors import UserError

from .. import cloud, leaf_shape
from ..logread import StereoPair
from ..results import tick
from ..stereo import Rectifier
from .masks import leaf_mask, drop_specks, grow, relabel, border_pairs, lattice_triangles
from .settings import SeedlingSettings



def _disparity(left: np.ndarray, right: np.ndarray, lo: int, num: int, binning: int) -> tuple[np.ndarray, np.ndarray]:
    """(filled, checked) disparity: the refined matcher's dense map, and its pixels that passed the
    left-right check (NaN elsewhere). Surfaces are fitted to the checked ones only: a filled value is
    a guess from the neighbours, and on a steep leaf next to the soil it is the soil's."""
    from ..disparity import DisparitySettings, compute_disparity_details

    # the seedling's figures were tuned with the full left-right check (a second SGBM pass)
    r = compute_disparity_details(left, right, DisparitySettings(min_disparity=lo, num_disparities=num,
                                                                 binning=binning, mode="sgbm", lr_check="full",
                                                                 edge_median_px=0))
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
        t = tick(timings, "rectify", t)
        filled, disp = _disparity(left, right, self.lo, self.num, self.binning)
        t = tick(timings, "disparity", t)
        plant = leaf_mask(left)
        plant = drop_specks(plant, 200)
        t = tick(timings, "segment", t)
        view = {"left": left, "disparity": filled, "checked": disp, "mask": plant}
        with np.errstate(divide="ignore", invalid="ignore"):
            zs = self.fb / disp[plant & np.isfinite(disp) & (disp > 0)]
        px_m = float(np.median(zs)) / self.f if len(zs) else 0.0
        planes = self.reference_planes(disp, plant, px_m)
        t = tick(timings, "planes", t)
        if not plant.any() or px_m <= 0:
            view.update(leaves=[], instances=np.zeros(plant.shape, np.int32), planes=planes, px_m=float("nan"))
            return view
        blade = self.blade_mask(plant, px_m)
        inst = self.instances(blade, disp, px_m)
        t = tick(timings, "instances", t)
        leaves = []
        for k in range(1, int(inst.max()) + 1):
            rows, cols = np.nonzero(inst == k)
            if len(rows) * px_m**2 < s.min_leaf_area_m2 * 0.5:
                continue
            leaf = self.leaf(rows, cols, disp, inst.shape)
            if leaf is not None and leaf["area"] >= s.min_leaf_area_m2:
                leaf["instance"] = k
                leaves.append(leaf)
        t = tick(timings, "surfaces", t)
        if s.shape_traits:
            for leaf in leaves:
                try:
                    leaf["shape"] = self.flat_shape(leaf, inst == leaf["instance"], px_m)
                except (ValueError, np.linalg.LinAlgError):
                    leaf["shape"] = None
            tick(timings, "shape", t)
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
        frag = grow(seeds, blade)
        if self.debug is not None:
            self.debug["fragments"] = frag.copy()
            self.debug["edge"] = edge
        ids = np.unique(frag[frag > 0])
        if len(ids) <= 1:
            return relabel(frag)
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
        pairs = border_pairs(frag)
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
        return relabel(roots[frag])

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
        tris = lattice_triangles(grid, rows, cols)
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
