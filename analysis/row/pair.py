"""One stereo pair of a row pass: paper 001's preprocessing, the plants along the row, their traits, and
the leaves measured from their C-M-S keypoints (paper 002)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree


from .. import cloud, segment
from ..logread import StereoPair
from ..results import tick
from ..disparity import compute_disparity
from ..stereo import Rectifier
from . import geometry
from .keypoints import KeypointSource, PairContext, Triplet, project_rectified
from .settings import RowSettings
from .voxels import (claim_tops, height_cut_at_sides, regrow, rejected_pieces, segment_points, stem_foot,
                     voxel_normals, voxelize)


@dataclass
class PlantView:
    """One plant as one pair sees it."""

    x_head: float  # stem position along travel in the head's frame at this pair (m)
    centring_px: float  # |stem column - image centre|
    whole: bool  # nowhere touching the image border or SGBM's empty band
    traits: dict  # trait -> value (SI); a view that is not whole gives plant_height at most
    stem_radius: float
    stem_line: geometry.Line3D
    across_m: tuple | None = None  # (nearest, farthest) extent across the row of its points (trimmed), whole views
    top_from_stem_m: float = math.nan  # along the row, from the stem to the top its plant_height was measured at
    base: tuple = (math.nan, math.nan)  # the stem axis's foot on the ground, (x, y) in the head's frame (m)


@dataclass
class LeafView:
    plant: int  # index into the pair's plants
    leaf_angle: float  # deg
    node_height: float  # m
    centring_px: float
    scores: tuple
    ref: object
    top: float = math.nan  # height of the leaf's highest point, followed from its straight part (m)
    path: np.ndarray | None = None  # its midrib's points, straight part and followed (head frame)
    collar: np.ndarray | None = None  # the collar's 3D point on the stem axis (head frame)
    triplet: Triplet | None = None  # the keypoints it was measured from (rectified left pixels)


@dataclass
class PairResult:
    sequence: int
    plants: list[PlantView]
    leaves: list[LeafView]
    diagnostics: dict = field(default_factory=dict)
    points: np.ndarray | None = None  # the plants' voxels in the head's frame (for the row cloud)
    point_plant: np.ndarray | None = None
    triplets: list = field(default_factory=list)  # every triplet the keypoint source gave, measured or not


class RowPairProcessor:
    """Paper 001's preprocessing and the per-plant traits of one stereo pair."""

    def __init__(self, rect: Rectifier, settings: RowSettings, keypoints: KeypointSource | None = None):
        if rect.calib.world_from_left is None:
            raise ValueError("the calibration has no world_from_left: a row analysis needs the head's pose above the row")
        self.rect, self.s = rect, settings
        self.keypoints = keypoints
        self.wfr = rect.world_from_rectified()
        lo, num = rect.disparity_range(*settings.sgbm_depth_range_m)
        self.stereo = settings.stereo(lo, num)
        self.valid_from_col = lo + num  # the columns left of this may have no match in the right image
        w, h = rect.calib.image_size
        self.size = (w, h)
        self.origin = self.wfr[:3, 3]
        f, cx, cy = rect.P1[0, 0], rect.P1[0, 2], rect.P1[1, 2]
        self.cx = cx
        uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        rays = np.stack([(uu - cx) / f, (vv - cy) / f, np.ones_like(uu)], -1) @ self.wfr[:3, :3].T
        self.rays = rays  # HxWx3 viewing rays (vehicle frame, z = 1 in the rectified camera)

    # -- steps, each testable on its own ------------------------------------------------
    def points_image(self, disparity: np.ndarray) -> np.ndarray:
        """HxWx3 points in the head's frame (NaN where there is no disparity)."""
        pts, (rows, cols) = cloud.reproject(disparity, self.rect.Q)
        img = np.full((*disparity.shape, 3), np.nan)
        img[rows, cols] = cloud.transform(pts, self.wfr)
        return img

    def preprocess(self, P: np.ndarray, seed: int = 0, diag: dict | None = None, colour_mask: np.ndarray | None = None):
        """Paper 001's chain on the points image: (flat pixel indices kept, their voxel, voxel centroids,
        ground plane, loose voxels). Voxels are those left after ground, outliers and small clusters are
        removed, and the loose ones: pieces the outlier filter rejected that come back for plant heights
        only (``rejected_pieces``; none when ``sor_piece_voxels`` is 0).

        colour_mask (HxW, plant-coloured pixels): when given, only those pixels can be plant. SGBM's
        border bleeding gives soil and sky pixels next to a leaf the leaf's disparity; colour tells them apart.
        """
        s = self.s
        flat = P.reshape(-1, 3)
        idx = np.flatnonzero(np.isfinite(flat[:, 0]))
        pts = flat[idx]
        keep = (pts[:, 1] >= s.near_m) & (pts[:, 1] <= s.background_cut_m)  # paper 001's Z < 2.0 m
        idx, pts = idx[keep], pts[keep]
        if len(pts) < 3:
            raise ValueError(f"only {len(pts)} points within {s.near_m}..{s.background_cut_m} m of the camera path")
        _, Vall = voxelize(pts, s.voxel_m)
        normal, d, inl = cloud.fit_plane_ransac(Vall, s.ground_threshold_m, 1000, s.ground_max_tilt_deg, rng=seed)
        ground = geometry.GroundPlane(normal, d)
        above = ground.height(pts) > s.ground_threshold_m  # the ground's inliers go
        if colour_mask is not None:
            above &= colour_mask.reshape(-1)[idx]
        idx, pts = idx[above], pts[above]
        if len(pts) == 0:
            return idx, np.zeros(0, np.int64), np.zeros((0, 3)), ground, np.zeros(0, bool)
        vox_of, V = voxelize(pts, s.voxel_m)
        keep_v = regrow(V, cloud.statistical_outlier_mask(V, s.sor_neighbours, s.sor_std_ratio), s.sor_regrow_m,
                        s.sor_regrow_steps)
        sel = np.flatnonzero(keep_v)
        labels = cloud.euclidean_clusters(V[sel], s.cluster_tolerance_m, min_size=s.min_cluster_voxels)
        keep_v[sel[labels < 0]] = False
        loose = (rejected_pieces(V, keep_v, s.sor_regrow_m, s.sor_piece_voxels, s.sor_piece_gap_m)
                 if s.sor_piece_voxels > 0 else np.zeros(len(V), bool))
        keep_v |= loose
        if diag is not None:
            diag.update(points=int(keep.sum()), voxels=len(Vall), ground_voxels=int(inl.sum()),
                        plant_voxels=int(keep_v.sum()), loose_voxels=int(loose.sum()))
        # renumber the kept voxels 0..k-1
        new = np.full(len(V), -1)
        new[keep_v] = np.arange(int(keep_v.sum()))
        pix_vox = new[vox_of]
        ok = pix_vox >= 0
        return idx[ok], pix_vox[ok], V[keep_v], ground, loose[keep_v]

    def find_stems(self, pts: np.ndarray, ground: geometry.GroundPlane) -> list[geometry.Line3D]:
        """Stems: horizontal cells whose points fill most 1 cm levels of the low band, each refined to a
        RANSAC line near vertical. Sorted along travel (x)."""
        s = self.s
        hgt = ground.height(pts)
        lo, hi = s.stem_band_m
        band = (hgt >= lo) & (hgt < hi)
        p, hb = pts[band], hgt[band]
        if len(p) < 50:
            return []
        cell = np.floor(p[:, :2] / s.stem_cell_m).astype(np.int64)
        level = np.floor((hb - lo) / 0.01).astype(np.int64)
        c0 = cell.min(axis=0)
        cell -= c0
        dims = cell.max(axis=0) + 1
        cid = cell[:, 0] * dims[1] + cell[:, 1]
        n_levels = math.ceil((hi - lo) / 0.01)
        occupied = np.unique(cid * n_levels + level)
        counts = np.bincount(occupied // n_levels, minlength=int(dims.prod())).reshape(dims)
        stem_cells = counts >= s.stem_min_level_share * n_levels
        n, comp = cv2.connectedComponents(stem_cells.astype(np.uint8), connectivity=8)
        lines = []
        for k in range(1, n):
            cells = np.argwhere(comp == k)
            centre = (cells.mean(axis=0) + c0 + 0.5) * s.stem_cell_m
            near = np.linalg.norm(p[:, :2] - centre, axis=1) < 0.025
            if near.sum() < 30:
                continue
            ln = geometry.fit_line_ransac(p[near], s.stem_line_threshold_m, 200, rng=k)
            up = geometry.oriented(ln.direction, ground.normal)
            if math.degrees(math.acos(min(1.0, float(up @ ground.normal)))) > s.stem_max_tilt_deg:
                continue
            span = np.ptp(hb[near][ln.inliers]) if ln.inliers.sum() > 1 else 0.0
            if ln.inliers.sum() < 30 or span < 0.4 * (hi - lo):
                continue
            lines.append(geometry.Line3D(ln.point, up, ln.inliers, ln.score))
        # two detections of one stem (a cell gap in the middle) are one
        lines.sort(key=lambda ln: ln.point[0])
        merged = []
        for ln in lines:
            if merged and np.linalg.norm(stem_foot(ln, ground)[:2] - stem_foot(merged[-1], ground)[:2]) < s.stem_merge_m:
                if ln.inliers.sum() > merged[-1].inliers.sum():
                    merged[-1] = ln
                continue
            merged.append(ln)
        return merged

    def assign_plants(self, V: np.ndarray, ground: geometry.GroundPlane, stems: list[geometry.Line3D],
                      extra_seeds: list | None = None, loose: np.ndarray | None = None) -> np.ndarray:
        """Plant (index into stems) of each voxel: the stem it reaches by the shortest path through the
        cloud; -1 for voxels no stem reaches. extra_seeds: (voxel indices, plant) known to be that plant's
        (a measured leaf's midrib leaving its stem): paths start there too. ``loose`` voxels (a blade piece
        apart from its plant) get -1 and carry no path: a path over one would link two plants' leaves."""
        if loose is not None and loose.any():
            sub = np.flatnonzero(~loose)
            inner = np.full(len(V), -1)
            inner[sub] = np.arange(len(sub))
            extra = [(inner[np.asarray(v, np.int64)], k) for v, k in extra_seeds or []]
            out = np.full(len(V), -1)
            out[sub] = self.assign_plants(V[sub], ground, stems, [(v[v >= 0], k) for v, k in extra])
            return out
        s = self.s
        out = np.full(len(V), -1)
        if not stems or len(V) == 0:
            return out
        hgt = ground.height(V)
        seeds, seed_plant = [], []
        for k, ln in enumerate(stems):
            near = np.flatnonzero((ln.distance(V) < s.stem_seed_radius_m) & (hgt < s.stem_seed_top_m))
            seeds.append(near)
            seed_plant.append(np.full(len(near), k))
        for vox, k in extra_seeds or []:
            seeds.append(np.asarray(vox, np.int64))
            seed_plant.append(np.full(len(vox), k))
        seeds, first = np.unique(np.concatenate(seeds), return_index=True)  # a voxel seeds one plant
        seed_plant = np.concatenate(seed_plant)[first]
        if len(seeds) == 0:
            return out
        pairs = cKDTree(V).query_pairs(s.graph_edge_m, output_type="ndarray")
        w = np.linalg.norm(V[pairs[:, 0]] - V[pairs[:, 1]], axis=1) + 1e-6
        if s.normal_penalty > 0:  # where two leaves cross, the path turns sharply: make that step dear
            n = voxel_normals(V, 12)
            w = w * (1.0 + s.normal_penalty * (1.0 - np.abs(np.einsum("ij,ij->i", n[pairs[:, 0]], n[pairs[:, 1]]))))
        g = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(len(V), len(V))).tocsr()
        dist, _, sources = dijkstra(g, directed=False, indices=seeds, min_only=True, return_predecessors=True)
        reached = np.isfinite(dist)
        plant_of_seed = dict(zip(seeds.tolist(), seed_plant.tolist()))
        out[reached] = [plant_of_seed[int(q)] for q in sources[reached]]
        out[seeds] = seed_plant
        return out

    # -- per plant ------------------------------------------------------------------------
    def plant_traits(self, P: np.ndarray, plant_pix: np.ndarray, colour: np.ndarray | None,
                     ground: geometry.GroundPlane, stem: geometry.Line3D, radius: float | None = None) -> tuple[dict, float, bool, float]:
        """(traits, stem radius, whole, centring) of one plant from its pixels (flat indices); the stem radius
        is measured here unless given."""
        s = self.s
        w = self.size[0]
        pts = P.reshape(-1, 3)[plant_pix]
        rows, cols = np.divmod(plant_pix, w)
        m = s.image_margin_px
        whole = bool(cols.min() > self.valid_from_col + m and cols.max() < w - 1 - m and rows.min() > m)
        mid = geometry.stem_point_at(stem, ground, 0.5 * sum(s.stem_diameter_band_m))
        u_mid = self._project(mid[None])[0]
        if radius is None:
            radius = self.stem_radius(colour, P, ground, stem)
        if not whole:  # never the view a plant's traits come from; its stem still serves its leaves
            top = height_cut_at_sides(ground.height(pts), rows, cols, self.valid_from_col + m, w - 1 - m, m,
                                      s.height_above_cut_m)
            return ({} if top is None else {"plant_height": top}), radius or 0.0, whole, float(abs(u_mid[0] - self.cx))
        foot = stem_foot(stem, ground)
        hull_pts = np.vstack([pts, foot])  # the stem stands on the ground (its lowest 3 cm went with it)
        traits = {
            "plant_height": geometry.plant_height(pts, ground),
            "plant_width": geometry.plant_width(pts, ground),
            "convex_hull_volume": geometry.convex_hull_volume(hull_pts),
            "surface_area": self.surface_area(P, plant_pix, stem, radius),
        }
        if radius is not None:
            traits["stem_diameter"] = 2 * radius
        return traits, radius or 0.0, whole, float(abs(u_mid[0] - self.cx))

    def surface_area(self, P: np.ndarray, plant_pix: np.ndarray, stem: geometry.Line3D, radius: float | None) -> float:
        """Paper 001's PSA: MLS smoothing of the plant's points, then a mesh over the image grid (every
        mesh_step_px pixels; edges longer than mesh_max_stretch footprints span depth jumps and go). The stem
        is a cylinder of which one side is seen: its triangles count twice."""
        s = self.s
        w, h = self.size
        step = s.mesh_step_px
        mask = np.zeros(h * w, bool)
        mask[plant_pix] = True
        mask = mask.reshape(h, w)[::step, ::step]
        grid = P[::step, ::step].copy()
        sel = np.flatnonzero(mask.ravel())
        if len(sel) < 3:
            return 0.0
        flat = grid.reshape(-1, 3)
        flat[sel] = geometry.mls_project(flat[sel], s.mls_neighbours)
        rng = np.linalg.norm(flat - self.origin, axis=1).reshape(mask.shape)
        footprint = rng * step / self.rect.focal_px
        weights = np.ones(mask.shape)
        r = radius if radius is not None else 0.01
        stem_pts = (stem.distance(flat) < r + 0.004).reshape(mask.shape) & mask
        weights[stem_pts] = 2.0
        return geometry.grid_mesh_area(grid, mask, s.mesh_max_stretch * footprint, weights)

    def stem_radius(self, colour: np.ndarray | None, P: np.ndarray, ground: geometry.GroundPlane,
                    stem: geometry.Line3D) -> float | None:
        """Stem radius from its silhouette on the image rows of the diameter band (paper 001 measures the stem's
        width in the image, then scales it by its disparity). The stem's centre line is the projection of
        its fitted line; in each row the plant-coloured run around it gives both edges (median half-width of
        each side over the rows: a leaf touching one side in a row does not count); the radius is the distance
        of the edge rays to the stem axis (``geometry.stem_radius_from_edges``)."""
        s = self.s
        w, h = self.size
        if colour is None:
            return None
        lo, hi = s.stem_diameter_band_m
        heights = np.arange(lo, hi + 1e-9, 0.0025)
        uv = self._project(np.array([geometry.stem_point_at(stem, ground, z) for z in heights]))
        inside = (uv[:, 1] >= 0) & (uv[:, 1] < h) & (uv[:, 0] >= self.valid_from_col) & (uv[:, 0] < w)
        uv = uv[inside]
        if len(uv) < 5:
            return None
        rows, cols = np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)
        half = geometry.silhouette_half_widths(colour, rows, cols)
        if half is None:
            return None
        left = [self._ray(c - half[0], r) for r, c in zip(rows, cols)]
        right = [self._ray(c + half[1], r) for r, c in zip(rows, cols)]
        # the front line: the stem's points near its centre column in those rows
        centre_pts = np.concatenate([P[r, max(0, c - 2):c + 3] for r, c in zip(rows, cols)])
        centre_pts = centre_pts[np.isfinite(centre_pts[:, 0])]
        centre_pts = centre_pts[stem.distance(centre_pts) < 0.02]
        if len(centre_pts) < 10:
            return None
        front = geometry.fit_line_ransac(centre_pts, s.line_threshold_m, 200, rng=1)
        front = geometry.Line3D(front.point, geometry.oriented(front.direction, ground.normal), front.inliers, front.score)
        return geometry.stem_radius_from_edges(self.origin, np.array(left), np.array(right), front)

    def _ray(self, u: float, v: float) -> np.ndarray:
        f, cx, cy = self.rect.P1[0, 0], self.rect.P1[0, 2], self.rect.P1[1, 2]
        return self.wfr[:3, :3] @ np.array([(u - cx) / f, (v - cy) / f, 1.0])

    def _project(self, world_pts: np.ndarray) -> np.ndarray:
        return project_rectified(world_pts, self.wfr, self.rect.P1)

    # -- leaves ---------------------------------------------------------------------------
    def measure_leaf(self, P: np.ndarray, trip: Triplet, ground: geometry.GroundPlane, stem_axis: geometry.Line3D | None = None,
                     radius: float = 0.0, stem_radius_px: float | None = None):
        """(leaf angle deg, collar 3D, (midrib score, stem score), flat pixels of the midrib line's inliers) from
        the stereo points along the triplet's C-M and C-S segments (paper 002), or why not (a short phrase)."""
        s = self.s
        pm, tm, uvm = segment_points(P, trip.c, trip.m, 0.05, 1.0, s.keypoint_band_px)
        flat_m = (uvm[:, 1] * P.shape[1] + uvm[:, 0]).astype(np.int64)
        ps, _, _ = segment_points(P, trip.c, trip.s, 0.2, 1.0, s.stem_band_px)
        # the midrib leaves the collar on the stem's surface: skip its pixels that show the stem
        if stem_axis is not None:
            off_stem = stem_axis.distance(pm) > radius + 0.004
        else:
            r_px = stem_radius_px if stem_radius_px else s.default_stem_radius_px
            off_stem = np.linalg.norm(uvm - trip.c, axis=1) > r_px + 3
        pm, tm, flat_m = pm[off_stem], tm[off_stem], flat_m[off_stem]
        if len(pm) < 10 or len(ps) < 10:
            return "too few stereo points along C-M or C-S"
        lm = geometry.fit_line_ransac(pm, s.line_threshold_m, 300, rng=2)
        ls = geometry.fit_line_ransac(ps, s.line_threshold_m, 300, rng=3)
        if lm.score <= s.line_min_score:
            return "no midrib line fits"
        if ls.score <= s.line_min_score:
            return "no stem line fits"
        # a midrib line worth its name spans a few centimetres and starts at C (its line passes C's ray)
        extent = np.ptp((pm[lm.inliers] - lm.point) @ lm.direction) if lm.inliers.sum() > 1 else 0.0
        # ... and its inliers cover most of C-M in the image (a leaf crossing in front is a short stretch of it)
        if extent < s.midrib_min_extent_m or np.ptp(tm[lm.inliers]) < 0.5 or geometry.ray_line_distance(
                self.origin, self._ray(*trip.c)[None], lm.point, lm.direction)[0] > s.midrib_max_miss_m:
            return "the midrib line is short or misses C"
        up = geometry.oriented(ls.direction, ground.normal)
        if stem_axis is not None:
            # C-S is at most 4 cm of stem, too short for its direction to hold to a degree in stereo depth; the
            # plant's stem line (fitted over its whole low band) gives the stem direction, C-S the fit score
            up = geometry.oriented(stem_axis.direction, ground.normal)
        # the midrib runs from C to M: its direction is the one whose image points from C towards M
        ends = self._project(np.array([lm.point, lm.point + 0.01 * lm.direction]))
        midrib = lm.direction if float((ends[1] - ends[0]) @ (np.asarray(trip.m) - trip.c)) >= 0 else -lm.direction
        angle = geometry.leaf_angle_deg(up, midrib)
        if stem_axis is None:  # no measured radius: the C-S line (the stem's front) stands in for the axis
            stem_axis, radius = geometry.Line3D(ls.point, up, ls.inliers, ls.score), 0.0
        # the collar is where C's viewing ray passes the stem axis (paper 002: C's height above the ground)
        collar = geometry.ray_line_closest(self.origin, self._ray(*trip.c), stem_axis.point, stem_axis.direction)
        return angle, collar, (lm.score, ls.score), flat_m[lm.inliers]

    # -- the whole pair ---------------------------------------------------------------------
    def points(self, pair: StereoPair, timings: dict, diag: dict):
        """(rectified left, points image, colour mask, (pixels, their voxel, voxels, ground) or the reason
        there is nothing to measure): stereo and paper 001's preprocessing of one pair."""
        t = time.perf_counter()
        left, right = self.rect.rectify(pair.left, pair.right)
        gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) if left.ndim == 3 else left
        gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY) if right.ndim == 3 else right
        t = tick(timings, "rectify", t)
        disp = compute_disparity(gl, gr, self.stereo)
        t = tick(timings, "disparity", t)
        disp[cv2.blur(gl, (5, 5)) < self.s.min_intensity] = np.nan  # the unlit sky matches its noise
        P = self.points_image(disp)
        colour = (segment.plant_mask(left, keep_thin=self.s.colour_keep_thin)
                  if self.s.colour_mask and left.ndim == 3 else None)
        try:
            pre = self.preprocess(P, seed=pair.sequence, diag=diag, colour_mask=colour)
        except ValueError as e:  # no ground in view (an empty or black pair): nothing to measure here
            pre = str(e)
        tick(timings, "preprocess", t)
        return left, P, colour, pre

    def process(self, pair: StereoPair, pair_truth: dict | None = None, timings: dict | None = None) -> PairResult:
        timings = {} if timings is None else timings
        diag: dict = {}
        left, P, colour, pre = self.points(pair, timings, diag)
        if isinstance(pre, str):
            diag["skipped"] = pre
            return PairResult(pair.sequence, [], [], diag)
        pix, pix_vox, V, ground, loose = pre
        t = time.perf_counter()
        stems = self.find_stems(P.reshape(-1, 3)[pix[~loose[pix_vox]]], ground)
        radii = [self.stem_radius(colour, P, ground, stem) for stem in stems]
        t = tick(timings, "stems", t)
        # the leaves first: each measured midrib leaves its own plant's stem, so it seeds that plant's voxels
        measured, why, trips = [], {}, []
        if self.keypoints is not None:
            ctx = PairContext(pair, self.rect, left, P, pix[~loose[pix_vox]], stems, radii, ground, self.origin,
                              self.wfr, pair_truth)
            trips = self.keypoints.triplets(ctx)
            diag["triplets"] = len(trips)
            for trip in trips:
                k = self._plant_of_pixel(trip.c, stems)
                axis, r_px = None, None
                if k is not None and radii[k]:
                    axis = geometry.stem_axis(stems[k], radii[k], self.origin)
                    dist = float(np.linalg.norm(axis.point - self.origin))
                    r_px = radii[k] * self.rect.focal_px / dist
                res = "no stem found near C" if k is None else self.measure_leaf(
                    P, trip, ground, axis, radii[k] if axis is not None else 0.0, r_px)
                if isinstance(res, str):
                    why[res] = why.get(res, 0) + 1
                    continue
                path = self.leaf_path(P.reshape(-1, 3)[res[3]], res[1], V, ground) if self.s.trace_leaves else None
                measured.append((k, trip, res, path))
        t = tick(timings, "leaves", t)
        extra = None
        if self.s.leaf_seeds and measured:
            vox_of_pixel = np.full(P.shape[0] * P.shape[1], -1)
            vox_of_pixel[pix] = pix_vox
            extra = []
            for k, _, res, path in measured:
                v = vox_of_pixel[res[3]]
                extra.append((v[v >= 0], k))
        vox_plant = self.assign_plants(V, ground, stems, extra, loose)
        vox_top = vox_plant.copy()  # for the plants' heights only: a followed leaf may stray, its hull would grow
        tree = cKDTree(V)
        if self.s.trace_claim_m > 0:  # the voxels a followed leaf runs through are its plant's
            for k, _, _, path in measured:
                if path is not None and len(path) > 1:
                    near = np.unique(np.concatenate(tree.query_ball_point(path[1:], self.s.trace_claim_m))).astype(int)
                    vox_top[near] = k
        if self.s.trace_tops and stems:
            claim_tops(V, ground, stems, vox_top, self.s, tree, loose)
        pix_plant = vox_plant[pix_vox]
        t = tick(timings, "plants", t)
        plants = []
        order = np.argsort(pix_plant, kind="stable")
        bounds = np.searchsorted(pix_plant[order], np.arange(len(stems) + 1))
        for k, stem in enumerate(stems):
            own = pix[order[bounds[k]:bounds[k + 1]]]
            if len(own) < 200:
                plants.append(None)
                continue
            tr, radius, whole, centring = self.plant_traits(P, own, colour, ground, stem, radii[k])
            x_stem = float(geometry.stem_point_at(stem, ground, 0.1)[0])
            top_from_stem = math.nan
            if "plant_height" in tr:
                top_pix = pix[vox_top[pix_vox] == k] if self.s.trace_claim_m > 0 else own
                if len(top_pix) <= 11:
                    top_pix = own
                top_pts = P.reshape(-1, 3)[top_pix]
                if top_pix is not own:
                    tr["plant_height"] = geometry.plant_height(top_pts, ground)
                top_from_stem = abs(float(geometry.top_point(top_pts, ground)[0]) - x_stem)
            across = geometry.trimmed_range(P.reshape(-1, 3)[own] @ ground.across(), 5) if whole else None
            axis = geometry.stem_axis(stem, radius, self.origin) if radius else stem
            foot = geometry.stem_point_at(axis, ground, 0.0)
            plants.append(PlantView(x_stem, centring, whole, tr, radius, stem, across, top_from_stem,
                                    (float(foot[0]), float(foot[1]))))
        t = tick(timings, "plant_traits", t)
        leaves = []
        for k, trip, (angle, collar, scores, mid_pix), path in measured:
            if plants[k] is None:
                why["its plant has too few pixels"] = why.get("its plant has too few pixels", 0) + 1
                continue
            top, midrib = math.nan, None
            if path is not None:
                midrib = np.vstack([P.reshape(-1, 3)[mid_pix], path])
                top = float(ground.height(midrib).max())
            leaves.append(LeafView(k, angle, float(ground.height(collar[None])[0]), float(abs(trip.c[0] - self.cx)),
                                   scores, trip.ref, top, midrib, collar, trip))
        if self.keypoints is not None:
            diag["triplets_rejected"] = sum(why.values())
            diag["triplets_rejected_by"] = why
        keep = pix_plant >= 0
        return PairResult(pair.sequence, plants, leaves, diag, P.reshape(-1, 3)[pix[keep]][::4], pix_plant[keep][::4],
                          trips)

    def leaf_path(self, midrib_pts: np.ndarray, collar: np.ndarray, V: np.ndarray,
                  ground: geometry.GroundPlane) -> np.ndarray | None:
        """A leaf's midrib beyond its measured straight part, followed through the pair's voxels
        (``geometry.trace_leaf``); None for a blade too upright to have a vertical plane. The top of an arching
        blade often stands over a neighbour, where no shortest path from its own stem gets to it."""
        if len(midrib_pts) < 5:
            return None
        c = midrib_pts.mean(axis=0)
        _, _, vt = np.linalg.svd(midrib_pts - c, full_matrices=False)
        t = vt[0] if float((c - collar) @ vt[0]) >= 0 else -vt[0]
        lateral = np.cross(ground.normal, t)
        if np.linalg.norm(lateral) < 0.05:  # an upright blade: no plane to follow it in
            return None
        start = midrib_pts[np.argmax((midrib_pts - c) @ t)]
        return geometry.trace_leaf(V, start, t, lateral, slab=self.s.trace_slab_m, max_gap=self.s.trace_max_gap_m)

    def _plant_of_pixel(self, uv, stems) -> int | None:
        """The plant whose stem passes nearest the pixel's viewing ray (within 4 cm)."""
        if not stems:
            return None
        ray = self._ray(*uv)
        d = [float(geometry.ray_line_distance(self.origin, ray[None], ln.point, ln.direction)[0]) for ln in stems]
        k = int(np.argmin(d))
        return k if d[k] < 0.04 else None
