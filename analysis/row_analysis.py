"""`phenorig analyze` of a side-view field pass along a row (papers 001 and 002): traits per plant and per leaf.

A pass is many distance-triggered pairs; each plant is in several of them.
Choice: every pair is analysed on its own and each plant's traits are taken
from the pair where it is seen whole and most centred (paper 002 works per
image too), except what one side view cannot see whole: the top and the
edges across the row do not depend on where along the row the head was, so
height and width combine all the pairs that see the plant whole (a top hidden
behind leaves in one view shows in another; the single most extreme view is
skipped, it may hold a neighbour's leaf), and the height also the pairs that
cut the plant only at the image's sides, well below its top; the hull volume
is that of the plant's points from all those pairs, each moved so its stem
meets the chosen view's stem (the stem does not sway: a per-pair rigid
correction finer than the odometry), and the surface area is the chosen
view's mesh area scaled by the share of 1 cm voxels the other views add. The
leaves sway between pairs (0.13 s apart at 1.5 m/s), so merged views blur
them a little: the leaf traits stay per view. The odometry (good to centimetres, coarser than a stem) is used
to recognise the same plant in different pairs (stem position along the row =
position in the head's frame + the pair's ``distance_m``).

Per pair (paper 001's preprocessing, in its order): rectify, SGBM, reproject
into the head's frame (the calibration's ``world_from_left``: x along travel,
z up, y from the camera path to the row); background row removed by horizontal
distance (paper 001: Z < 2.0 m, the midpoint between the front and the first
background row; here ``background_cut_m``); plant-coloured pixels only (the
HSV window and 5x5 median of ``segment.plant_mask``, with the blades seen
edge-on, 1-2 px wide, that the median removes given back); 1 cm voxel grid; RANSAC ground
plane (normal within 20 deg of vertical, 3 cm inliers) removed; statistical
outliers (50 neighbours, 1 sigma; rejected voxels that continue the kept
cloud voxel by voxel, thin leaf tips, are grown back); Euclidean clusters (5 cm, at least 400
voxels). Plants along the row: stems are found as tall vertical columns of
points just above the ground (a RANSAC line each), and every voxel goes to
the stem it reaches by the shortest path through the cloud (geodesic
multi-source Dijkstra), so touching leaves of neighbours split where they meet.
The straight part of every measured leaf (the RANSAC inliers along C-M below)
seeds its plant too: a blade whose base is hidden still starts from its own
plant. The top of a plant is usually the arch of a long leaf standing over a
neighbour's stem (10-30 cm along the row from its own), where shortest paths
from the stems give it to the neighbour (in a single view the blade is often
cut from its stem by a nearer leaf); so each measured leaf is also followed
from its straight part through the voxels in its vertical plane
(``row.trace_leaf``, over gaps up to 6 cm), the voxels it runs through are
given to its plant (for its height only: a strayed path must not grow its
hull). Then each plant's top blade (the highest voxel, or a piece of the
cloud no stem reached) is followed down both ways in its vertical plane: the
tip hangs free, the other way comes down onto a stem line at a collar (with
the cloud going on down the stem there, not in the air above a shorter
plant), and that plant owns the blade (``claim_tops``). A blade's top stretch
that the outlier filter rejected whole, because the blade's middle is hidden,
comes back as loose voxels for this only (``rejected_pieces``), followed across
longer hidden stretches to its stem. The plant's height is the highest of its
view heights (of the views whose top is 10 cm or more out from the stem along
the row, if any; the highest view skipped with 4 or more) and of its leaves' tops
(each leaf's upper median over the pairs that followed it), a leaf's top
counting only up to 20 % above the views' height and only if its collar is
at least 40 % of that height up the stem (otherwise its path strayed onto a
neighbour's blade). The wind moves a top by about 3 % between pairs, so
the height is compared with the truth of the pair its value came from (the
truth at the chosen pair is kept in the diagnostics); the other plant traits
keep the chosen pair's truth. A second "stem" beside a plant's in one or two
pairs (a leaf's upright base) is dropped as an echo of that plant.

Leaves (paper 002): C-M-S keypoint triplets in the rectified left image come
from a ``KeypointSource``. The one here, ``AnnotationKeypoints``, is the
simulator's annotation: the truth triplet of every leaf projected into the
image, kept when it is visible (what an annotator, or a detector, would
mark); a detector can replace it. Only the 2D keypoints are used: the 3D
lines are RANSAC fits to the stereo points along C-M and C-S (5 mm inliers,
both must score above 0.8, paper 002). C-S is at most 4 cm of stem, too short
for its direction to hold to a degree in stereo depth, so the stem direction
is the plant's stem line (RANSAC over its lowest 30 cm) when the leaf's plant
is known. Node height: where C's viewing ray passes the stem axis, above the
RANSAC ground.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from protocol import topics

from . import cloud, row, segment
from .logread import LogError, LogReader, StereoPair
from . import row_keypoints, row_truth
from .row_keypoints import (AnnotationKeypoints, KeypointSource, PairContext, StemBladeKeypoints,  # noqa: F401
                            Triplet)
from .pairpool import analysed_pairs
from .results import Result, truth_rows, write_truth_csv
from .stereo import Rectifier, SgbmParams, sgbm_disparity
from .traits import Trait, write_traits_csv


@dataclass
class RowSettings:
    background_cut_m: float = 0.93  # keep points nearer the camera path than this (midpoint of 0.55 m and 1.31 m rows)
    near_m: float = 0.15  # and farther than this
    sgbm_depth_range_m: tuple = (0.22, 2.0)  # depths matched (nearest leaf ~0.2 m; beyond the background row)
    voxel_m: float = 0.01  # paper 001
    ground_threshold_m: float = 0.03  # paper 001
    ground_max_tilt_deg: float = 20.0  # paper 001
    sor_neighbours: int = 50  # paper 001
    sor_std_ratio: float = 1.0  # paper 001
    sor_regrow_m: float = 0.018  # outlier-rejected voxels this close to a kept one come back (a 1 cm grid's diagonal)
    sor_regrow_steps: int = 12  # ... repeatedly: a thin leaf tip is sparse, not stray; a floating stray stays out
    sor_piece_voxels: int = 20  # rejected pieces (linked at sor_regrow_m) of this many voxels come back loose (0: none)
    sor_piece_gap_m: float = 0.06  # ... when this near a kept cluster: a blade whose middle is hidden, not a stray
    cluster_tolerance_m: float = 0.05  # paper 001
    min_cluster_voxels: int = 400  # paper 001
    stem_band_m: tuple = (0.04, 0.30)  # heights where stems are looked for
    stem_cell_m: float = 0.02
    stem_min_level_share: float = 0.75  # a stem fills at least this share of the band's 1 cm levels
    stem_line_threshold_m: float = 0.008
    stem_max_tilt_deg: float = 15.0
    stem_merge_m: float = 0.045  # stems whose feet are this close are one (a leaf's upright base beside its stem)
    stem_seed_radius_m: float = 0.015
    stem_seed_top_m: float = 0.30  # voxels this near the stem line and below this height seed its plant
    stem_diameter_band_m: tuple = (0.05, 0.15)  # heights of the image rows the stem's width is measured on
    graph_edge_m: float = 0.025  # voxels this close are neighbours (the 26-neighbourhood of a 1 cm grid, and more)
    normal_penalty: float = 20.0  # path steps between voxels of differing normals cost (1 + this x (1 - |cos|))
    leaf_seeds: bool = True  # a measured leaf's midrib voxels start its plant's shortest paths too
    trace_leaves: bool = True  # follow each measured leaf beyond its straight part to its highest point
    trace_slab_m: float = 0.04  # ... through voxels this near its vertical plane
    trace_max_gap_m: float = 0.06  # ... over hidden stretches this long
    trace_claim_m: float = 0.012  # voxels this near a followed midrib are the leaf's plant's, for its height (0: none)
    trace_tops: bool = True  # each plant's top blade followed down both ways; the stem one way comes down onto owns it
    top_end_stem_m: float = 0.035  # ... a way that comes this near a stem line (horizontally) has met that stem
    top_min_drop_m: float = 0.08  # ... after coming down at least this far from the top
    top_collar_min_share: float = 0.3  # ... at a collar at least this share of the top's height (not the stem's foot)
    top_unassigned: bool = True  # ... also from pieces of the cloud no stem reached (a blade's base hidden)
    top_loose_gap_m: float = 0.20  # ... a loose piece's blade followed over hidden stretches this long
    top_max_blades_per_plant: int = 4  # ... and no more than this many blades followed per plant in the pair
    track_tolerance_m: float = 0.06  # a stem this close along the row to one seen in another pair is the same plant
    image_margin_px: int = 4  # a plant touching the image border (or SGBM's empty left band) is not whole
    height_above_cut_m: float = 0.05  # a plant cut only by the image's sides still gives its height, if its top is
    # this far above every cut pixel (negative: only whole views give heights)
    mesh_step_px: int = 2
    mesh_max_stretch: float = 4.0  # a mesh edge longer than this many pixel footprints spans a depth jump
    mls_neighbours: int = 24
    line_threshold_m: float = 0.005  # paper 002
    line_min_score: float = 0.8  # paper 002
    keypoint_band_px: int = 1  # pixels either side of the C-M segment sampled (a blade seen obliquely changes depth fast)
    stem_band_px: int = 2  # and of the C-S segment
    midrib_min_extent_m: float = 0.025  # a midrib fit's inliers span at least this
    midrib_max_miss_m: float = 0.01  # and its line passes this close to C's viewing ray
    default_stem_radius_px: float = 12.0  # when the plant's stem was not measured
    colour_mask: bool = True  # plant pixels must be plant-coloured (analysis.segment's HSV window)
    colour_keep_thin: bool = True  # ... with the thin blades and stem edges its 5x5 median removes given back
    min_intensity: float = 12.0  # pixels darker than this (5x5 mean, grey levels) are unlit background: no points
    leaf_merge_m: float = 0.01  # measurements of one plant's collars closer than this in height are one leaf
    views_skip_highest: int = 1  # plant height and width over a plant's whole views: skip this many extreme views
    leaf_top_max_rise: float = 0.20  # a followed leaf's top raises a plant's height at most this share over its
    # views' height (higher, the path strayed onto a neighbour's blade); negative: no limit
    top_min_from_stem_m: float = 0.10  # a view whose top is nearer its stem than this along the row gives the
    # plant's height only if every view's is (the top is a leaf's arch out to the side); 0: every view counts
    leaf_top_min_node: float = 0.4  # a followed leaf's top counts only if its collar is at least this share of the
    # views' height up the stem (a low leaf's path that reaches the top has strayed); 0: every leaf counts
    keypoints: str = "detector"  # the leaves' C-M-S keypoints: "detector" (from the images) or "annotations"
    # (the simulator's truth: an oracle for the 3D stage's upper bound, never a measurement)
    hull_from_views: bool = True  # convex hull over the plant's points of all its whole views, aligned on its stem
    area_from_views: bool = True  # surface area scaled by the 1 cm voxels the other whole views add to the best one


# ---------------------------------------------------------------- one pair

@dataclass
class PlantView:
    """One plant as one pair sees it."""

    x_head: float  # stem position along travel in the head's frame at this pair (m)
    centring_px: float  # |stem column - image centre|
    whole: bool  # nowhere touching the image border or SGBM's empty band
    traits: dict  # trait -> value (SI); a view that is not whole gives plant_height at most
    stem_radius: float
    stem_line: row.Line3D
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


class RowPairProcessor:
    """Paper 001's preprocessing and the per-plant traits of one stereo pair."""

    def __init__(self, rect: Rectifier, settings: RowSettings, keypoints: KeypointSource | None = None):
        if rect.calib.world_from_left is None:
            raise ValueError("the calibration has no world_from_left: a row analysis needs the head's pose above the row")
        self.rect, self.s = rect, settings
        self.keypoints = keypoints
        self.wfr = rect.world_from_rectified()
        lo, num = rect.disparity_range(*settings.sgbm_depth_range_m)
        self.sgbm = SgbmParams(min_disparity=lo, num_disparities=num)
        self.valid_from_col = lo + num  # SGBM leaves the columns left of this empty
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
        ground = row.GroundPlane(normal, d)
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

    def find_stems(self, pts: np.ndarray, ground: row.GroundPlane) -> list[row.Line3D]:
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
            ln = row.fit_line_ransac(p[near], s.stem_line_threshold_m, 200, rng=k)
            up = row.oriented(ln.direction, ground.normal)
            if math.degrees(math.acos(min(1.0, float(up @ ground.normal)))) > s.stem_max_tilt_deg:
                continue
            span = np.ptp(hb[near][ln.inliers]) if ln.inliers.sum() > 1 else 0.0
            if ln.inliers.sum() < 30 or span < 0.4 * (hi - lo):
                continue
            lines.append(row.Line3D(ln.point, up, ln.inliers, ln.score))
        # two detections of one stem (a cell gap in the middle) are one
        lines.sort(key=lambda ln: ln.point[0])
        merged = []
        for ln in lines:
            if merged and np.linalg.norm(_foot(ln, ground)[:2] - _foot(merged[-1], ground)[:2]) < s.stem_merge_m:
                if ln.inliers.sum() > merged[-1].inliers.sum():
                    merged[-1] = ln
                continue
            merged.append(ln)
        return merged

    def assign_plants(self, V: np.ndarray, ground: row.GroundPlane, stems: list[row.Line3D],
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
                     ground: row.GroundPlane, stem: row.Line3D, radius: float | None = None) -> tuple[dict, float, bool, float]:
        """(traits, stem radius, whole, centring) of one plant from its pixels (flat indices); the stem radius
        is measured here unless given."""
        s = self.s
        w = self.size[0]
        pts = P.reshape(-1, 3)[plant_pix]
        rows, cols = np.divmod(plant_pix, w)
        m = s.image_margin_px
        whole = bool(cols.min() > self.valid_from_col + m and cols.max() < w - 1 - m and rows.min() > m)
        mid = stem_point_at(stem, ground, 0.5 * sum(s.stem_diameter_band_m))
        u_mid = self._project(mid[None])[0]
        if radius is None:
            radius = self.stem_radius(colour, P, ground, stem)
        if not whole:  # never the view a plant's traits come from; its stem still serves its leaves
            top = height_cut_at_sides(ground.height(pts), rows, cols, self.valid_from_col + m, w - 1 - m, m,
                                      s.height_above_cut_m)
            return ({} if top is None else {"plant_height": top}), radius or 0.0, whole, float(abs(u_mid[0] - self.cx))
        foot = _foot(stem, ground)
        hull_pts = np.vstack([pts, foot])  # the stem stands on the ground (its lowest 3 cm went with it)
        traits = {
            "plant_height": row.plant_height(pts, ground),
            "plant_width": row.plant_width(pts, ground),
            "convex_hull_volume": row.convex_hull_volume(hull_pts),
            "surface_area": self.surface_area(P, plant_pix, stem, radius),
        }
        if radius is not None:
            traits["stem_diameter"] = 2 * radius
        return traits, radius or 0.0, whole, float(abs(u_mid[0] - self.cx))

    def surface_area(self, P: np.ndarray, plant_pix: np.ndarray, stem: row.Line3D, radius: float | None) -> float:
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
        flat[sel] = row.mls_project(flat[sel], s.mls_neighbours)
        rng = np.linalg.norm(flat - self.origin, axis=1).reshape(mask.shape)
        footprint = rng * step / self.rect.focal_px
        weights = np.ones(mask.shape)
        r = radius if radius is not None else 0.01
        stem_pts = (stem.distance(flat) < r + 0.004).reshape(mask.shape) & mask
        weights[stem_pts] = 2.0
        return row.grid_mesh_area(grid, mask, s.mesh_max_stretch * footprint, weights)

    def stem_radius(self, colour: np.ndarray | None, P: np.ndarray, ground: row.GroundPlane,
                    stem: row.Line3D) -> float | None:
        """Stem radius from its silhouette on the image rows of the diameter band (paper 001 measures the stem's
        width in the image, then scales it by its disparity). The stem's centre line is the projection of
        its fitted line; in each row the plant-coloured run around it gives both edges (median half-width of
        each side over the rows: a leaf touching one side in a row does not count); the radius is the distance
        of the edge rays to the stem axis (``row.stem_radius_from_edges``)."""
        s = self.s
        w, h = self.size
        if colour is None:
            return None
        lo, hi = s.stem_diameter_band_m
        heights = np.arange(lo, hi + 1e-9, 0.0025)
        uv = self._project(np.array([stem_point_at(stem, ground, z) for z in heights]))
        inside = (uv[:, 1] >= 0) & (uv[:, 1] < h) & (uv[:, 0] >= self.valid_from_col) & (uv[:, 0] < w)
        uv = uv[inside]
        if len(uv) < 5:
            return None
        rows, cols = np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)
        half = row.silhouette_half_widths(colour, rows, cols)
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
        front = row.fit_line_ransac(centre_pts, s.line_threshold_m, 200, rng=1)
        front = row.Line3D(front.point, row.oriented(front.direction, ground.normal), front.inliers, front.score)
        return row.stem_radius_from_edges(self.origin, np.array(left), np.array(right), front)

    def _ray(self, u: float, v: float) -> np.ndarray:
        f, cx, cy = self.rect.P1[0, 0], self.rect.P1[0, 2], self.rect.P1[1, 2]
        return self.wfr[:3, :3] @ np.array([(u - cx) / f, (v - cy) / f, 1.0])

    def _project(self, world_pts: np.ndarray) -> np.ndarray:
        inv = np.linalg.inv(self.wfr)
        pr = cloud.transform(world_pts, inv)
        hom = np.c_[pr, np.ones(len(pr))] @ self.rect.P1.T
        return hom[:, :2] / hom[:, 2:3]

    # -- leaves ---------------------------------------------------------------------------
    def measure_leaf(self, P: np.ndarray, trip: Triplet, ground: row.GroundPlane, stem_axis: row.Line3D | None = None,
                     radius: float = 0.0, stem_radius_px: float | None = None):
        """(leaf angle deg, collar 3D, (midrib score, stem score), flat pixels of the midrib line's inliers) from
        the stereo points along the triplet's C-M and C-S segments (paper 002), or None when a line fit scores
        below line_min_score."""
        s = self.s
        pm, tm, uvm = _segment_points(P, trip.c, trip.m, 0.05, 1.0, s.keypoint_band_px)
        flat_m = (uvm[:, 1] * P.shape[1] + uvm[:, 0]).astype(np.int64)
        ps, _, _ = _segment_points(P, trip.c, trip.s, 0.2, 1.0, s.stem_band_px)
        # the midrib leaves the collar on the stem's surface: skip its pixels that show the stem
        if stem_axis is not None:
            off_stem = stem_axis.distance(pm) > radius + 0.004
        else:
            r_px = stem_radius_px if stem_radius_px else s.default_stem_radius_px
            off_stem = np.linalg.norm(uvm - trip.c, axis=1) > r_px + 3
        pm, tm, flat_m = pm[off_stem], tm[off_stem], flat_m[off_stem]
        if len(pm) < 10 or len(ps) < 10:
            return None
        lm = row.fit_line_ransac(pm, s.line_threshold_m, 300, rng=2)
        ls = row.fit_line_ransac(ps, s.line_threshold_m, 300, rng=3)
        if lm.score <= s.line_min_score or ls.score <= s.line_min_score:
            return None
        # a midrib line worth its name spans a few centimetres and starts at C (its line passes C's ray)
        extent = np.ptp((pm[lm.inliers] - lm.point) @ lm.direction) if lm.inliers.sum() > 1 else 0.0
        # ... and its inliers cover most of C-M in the image (a leaf crossing in front is a short stretch of it)
        if extent < s.midrib_min_extent_m or np.ptp(tm[lm.inliers]) < 0.5 or row.ray_line_distance(
                self.origin, self._ray(*trip.c)[None], lm.point, lm.direction)[0] > s.midrib_max_miss_m:
            return None
        up = row.oriented(ls.direction, ground.normal)
        if stem_axis is not None:
            # C-S is at most 4 cm of stem, too short for its direction to hold to a degree in stereo depth; the
            # plant's stem line (fitted over its whole low band) gives the stem direction, C-S the fit score
            up = row.oriented(stem_axis.direction, ground.normal)
        # the midrib runs from C to M: its direction is the one whose image points from C towards M
        ends = self._project(np.array([lm.point, lm.point + 0.01 * lm.direction]))
        midrib = lm.direction if float((ends[1] - ends[0]) @ (np.asarray(trip.m) - trip.c)) >= 0 else -lm.direction
        angle = row.leaf_angle_deg(up, midrib)
        if stem_axis is None:  # no measured radius: the C-S line (the stem's front) stands in for the axis
            stem_axis, radius = row.Line3D(ls.point, up, ls.inliers, ls.score), 0.0
        # the collar is where C's viewing ray passes the stem axis (paper 002: C's height above the ground)
        collar = row.ray_line_closest(self.origin, self._ray(*trip.c), stem_axis.point, stem_axis.direction)
        return angle, collar, (lm.score, ls.score), flat_m[lm.inliers]

    # -- the whole pair ---------------------------------------------------------------------
    def points(self, pair: StereoPair, timings: dict, diag: dict):
        """(rectified left, points image, colour mask, (pixels, their voxel, voxels, ground) or the reason
        there is nothing to measure): stereo and paper 001's preprocessing of one pair."""
        t = time.perf_counter()
        left, right = self.rect.rectify(pair.left, pair.right)
        gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) if left.ndim == 3 else left
        gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY) if right.ndim == 3 else right
        t = _tick(timings, "rectify", t)
        disp = sgbm_disparity(gl, gr, self.sgbm)
        t = _tick(timings, "disparity", t)
        disp[cv2.blur(gl, (5, 5)) < self.s.min_intensity] = np.nan  # the unlit sky matches its noise
        P = self.points_image(disp)
        colour = (segment.plant_mask(left, keep_thin=self.s.colour_keep_thin)
                  if self.s.colour_mask and left.ndim == 3 else None)
        try:
            pre = self.preprocess(P, seed=pair.sequence, diag=diag, colour_mask=colour)
        except ValueError as e:  # no ground in view (an empty or black pair): nothing to measure here
            pre = str(e)
        _tick(timings, "preprocess", t)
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
        t = _tick(timings, "stems", t)
        # the leaves first: each measured midrib leaves its own plant's stem, so it seeds that plant's voxels
        measured, rejected = [], 0
        if self.keypoints is not None:
            ctx = PairContext(pair, self.rect, left, P, pix[~loose[pix_vox]], stems, radii, ground, self.origin,
                              self.wfr, pair_truth)
            trips = self.keypoints.triplets(ctx)
            diag["triplets"] = len(trips)
            for trip in trips:
                k = self._plant_of_pixel(trip.c, stems)
                axis, r_px = None, None
                if k is not None and radii[k]:
                    axis = stem_axis(stems[k], radii[k], self.origin)
                    dist = float(np.linalg.norm(axis.point - self.origin))
                    r_px = radii[k] * self.rect.focal_px / dist
                res = self.measure_leaf(P, trip, ground, axis, radii[k] if axis is not None else 0.0, r_px)
                if res is None or k is None:
                    rejected += 1
                    continue
                path = self.leaf_path(P.reshape(-1, 3)[res[3]], res[1], V, ground) if self.s.trace_leaves else None
                measured.append((k, trip, res, path))
        t = _tick(timings, "leaves", t)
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
        t = _tick(timings, "plants", t)
        plants = []
        order = np.argsort(pix_plant, kind="stable")
        bounds = np.searchsorted(pix_plant[order], np.arange(len(stems) + 1))
        for k, stem in enumerate(stems):
            own = pix[order[bounds[k]:bounds[k + 1]]]
            if len(own) < 200:
                plants.append(None)
                continue
            tr, radius, whole, centring = self.plant_traits(P, own, colour, ground, stem, radii[k])
            x_stem = float(stem_point_at(stem, ground, 0.1)[0])
            top_from_stem = math.nan
            if "plant_height" in tr:
                top_pix = pix[vox_top[pix_vox] == k] if self.s.trace_claim_m > 0 else own
                if len(top_pix) <= 11:
                    top_pix = own
                top_pts = P.reshape(-1, 3)[top_pix]
                if top_pix is not own:
                    tr["plant_height"] = row.plant_height(top_pts, ground)
                top_from_stem = abs(float(row.top_point(top_pts, ground)[0]) - x_stem)
            across = row.trimmed_range(P.reshape(-1, 3)[own] @ ground.across(), 5) if whole else None
            axis = stem_axis(stem, radius, self.origin) if radius else stem
            foot = stem_point_at(axis, ground, 0.0)
            plants.append(PlantView(x_stem, centring, whole, tr, radius, stem, across, top_from_stem,
                                    (float(foot[0]), float(foot[1]))))
        t = _tick(timings, "plant_traits", t)
        leaves = []
        for k, trip, (angle, collar, scores, mid_pix), path in measured:
            if plants[k] is None:
                rejected += 1
                continue
            top, midrib = math.nan, None
            if path is not None:
                midrib = np.vstack([P.reshape(-1, 3)[mid_pix], path])
                top = float(ground.height(midrib).max())
            leaves.append(LeafView(k, angle, float(ground.height(collar[None])[0]), float(abs(trip.c[0] - self.cx)),
                                   scores, trip.ref, top, midrib, collar, trip))
        if self.keypoints is not None:
            diag["triplets_rejected"] = rejected
        keep = pix_plant >= 0
        return PairResult(pair.sequence, plants, leaves, diag, P.reshape(-1, 3)[pix[keep]][::4], pix_plant[keep][::4])

    def leaf_path(self, midrib_pts: np.ndarray, collar: np.ndarray, V: np.ndarray,
                  ground: row.GroundPlane) -> np.ndarray | None:
        """A leaf's midrib beyond its measured straight part, followed through the pair's voxels
        (``row.trace_leaf``); None for a blade too upright to have a vertical plane. The top of an arching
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
        return row.trace_leaf(V, start, t, lateral, slab=self.s.trace_slab_m, max_gap=self.s.trace_max_gap_m)

    def _plant_of_pixel(self, uv, stems) -> int | None:
        """The plant whose stem passes nearest the pixel's viewing ray (within 4 cm)."""
        if not stems:
            return None
        ray = self._ray(*uv)
        d = [float(row.ray_line_distance(self.origin, ray[None], ln.point, ln.direction)[0]) for ln in stems]
        k = int(np.argmin(d))
        return k if d[k] < 0.04 else None


def claim_tops(V: np.ndarray, ground: row.GroundPlane, stems: list[row.Line3D], vox_top: np.ndarray,
               s: RowSettings, tree: cKDTree | None = None, loose: np.ndarray | None = None) -> None:
    """Give each plant's top blade (in place, in ``vox_top``: plant of each voxel, -1 none) to the plant whose
    stem it comes from.

    The top is the arch of a blade that often stands over a neighbour's stem, where shortest paths through
    the cloud hand it to the neighbour. From the highest voxel the blade is followed down both ways in its
    vertical plane (``row.trace_leaf``): one end is the tip, hanging free; the other comes down onto its
    stem at a collar. When exactly one way meets a stem line (below the top, with the cloud going on down
    the stem there: ``_stem_below``), that plant owns the voxels along both ways. Plants are settled highest
    top first; a plant whose top was taken away is looked at again with its next highest voxel. A ``loose``
    top (a piece the outlier filter rejected, apart from its plant because the blade's middle is hidden) is
    followed over longer hidden stretches (``top_loose_gap_m``), and only the piece is claimed: its way
    crosses space where other plants' leaves may be. ``tree``: a cKDTree of V, if the caller has one."""
    hgt = ground.height(V)
    tree = tree if tree is not None else cKDTree(V)
    done = np.zeros(len(V), bool)  # voxels of blades already followed
    settled: set[int] = set()
    for _ in range(s.top_max_blades_per_plant * len(stems)):
        if len(settled) == len(stems):
            return
        cand = np.flatnonzero(((vox_top >= 0) | s.top_unassigned) & ~done & ~np.isin(vox_top, list(settled)))
        if not len(cand):
            return
        top = cand[np.argmax(hgt[cand])]
        k = int(vox_top[top])
        top_is_loose = loose is not None and bool(loose[top])
        owner, blade = _top_owner(V, hgt, tree, top, ground, stems, s,
                                  s.top_loose_gap_m if top_is_loose else s.trace_max_gap_m)
        blade = blade[~done[blade]]
        if top_is_loose:  # its way to the stem crossed hidden space: claim the piece only
            blade = blade[loose[blade]]
        done[blade] = True
        if owner is None:
            if k >= 0:
                settled.add(k)
            continue
        vox_top[blade] = owner
        settled.add(owner)


def _top_owner(V, hgt, tree, top: int, ground: row.GroundPlane, stems, s: RowSettings,
               max_gap: float) -> tuple[int | None, np.ndarray]:
    """(the one stem the blade through voxel ``top`` comes down onto, or None; the blade's voxels)."""
    up = ground.normal
    near = V[tree.query_ball_point(V[top], 0.04)]
    flat = near - np.outer((near - V[top]) @ up, up)  # the blade's horizontal direction at its arch
    if len(flat) < 5:
        return None, np.array([top])
    _, sv, vt = np.linalg.svd(flat - flat.mean(axis=0), full_matrices=False)
    along = vt[0] - (vt[0] @ up) * up
    if sv[0] < 0.01 or np.linalg.norm(along) < 0.5:  # no horizontal extent: a stem's end, not a blade's arch
        return None, np.array([top])
    along /= np.linalg.norm(along)
    lateral = np.cross(up, along)
    paths = [row.trace_leaf(V, V[top], sign * along, lateral, slab=s.trace_slab_m, max_gap=max_gap)
             for sign in (1.0, -1.0)]
    owners = set()
    for path in paths:  # the first stem line the blade comes down onto (it may run on over crossing leaves)
        h = ground.height(path)
        for q in np.flatnonzero((hgt[top] - h >= s.top_min_drop_m) & (h >= s.top_collar_min_share * hgt[top])):
            hits = [j for j, ln in enumerate(stems)
                    if np.linalg.norm((path[q] - stem_point_at(ln, ground, float(h[q])))[:2]) < s.top_end_stem_m
                    and _stem_below(V, hgt, ln, ground, float(h[q]), s.top_end_stem_m)]
            if hits:
                owners.add(hits[0])
                break
    blade = np.unique(np.concatenate([*tree.query_ball_point(np.vstack(paths), s.trace_claim_m), [top]]))
    return (owners.pop() if len(owners) == 1 else None), blade.astype(int)


def height_cut_at_sides(hgt: np.ndarray, rows: np.ndarray, cols: np.ndarray, first_col: int, last_col: int,
                        top_row: int, above_cut_m: float) -> float | None:
    """A plant's height (5 extreme points skipped, as row.plant_height) from a view that cuts it only at the
    image's sides (columns at or beyond first_col / last_col), when its top stands more than above_cut_m over
    every cut pixel: a blade leaving the side would have to climb that far out of view to be higher. None if
    the image's top edge (rows at or above top_row) cuts it, or its top is nearer the cut (or above_cut_m < 0).

    Off-centre views see a plant's top from other sides; most of them cut off a leaf at the side, and
    without them a top hidden in the one or two whole views would be lost."""
    if above_cut_m < 0 or rows.min() <= top_row:
        return None
    cut = (cols <= first_col) | (cols >= last_col)
    top = row.trimmed_range(hgt, 5)[1]
    return top if not cut.any() or top - hgt[cut].max() > above_cut_m else None


def _stem_below(V, hgt, ln: row.Line3D, ground: row.GroundPlane, h: float, radius: float) -> bool:
    """Whether the cloud goes on down the stem line below height h (a collar), not empty air over a lower plant."""
    band = np.flatnonzero((hgt > h - 0.10) & (hgt < h - 0.02))
    if not len(band):
        return False
    off = V[band] - stem_point_at(ln, ground, 0.0)
    radial = off - np.outer(off @ ln.direction, ln.direction)
    return int((np.linalg.norm(radial, axis=1) < radius).sum()) >= 5


def stem_point_at(stem: row.Line3D, ground: row.GroundPlane, height: float) -> np.ndarray:
    """The stem line's point at that height above the ground."""
    h0 = float(ground.height(stem.point[None])[0])
    rate = float(stem.direction @ ground.normal)
    return stem.point + (height - h0) / rate * stem.direction


def _foot(stem: row.Line3D, ground: row.GroundPlane) -> np.ndarray:
    return stem_point_at(stem, ground, 0.0)


def stem_axis(front: row.Line3D, radius: float, origin: np.ndarray) -> row.Line3D:
    """The stem's axis: its front line moved back by the radius, away from the camera."""
    e = front.direction
    away = front.point - origin
    away = away - (away @ e) * e
    away /= np.linalg.norm(away)
    return row.Line3D(front.point + radius * away, e, front.inliers, front.score)


def regrow(V: np.ndarray, keep: np.ndarray, radius: float, steps: int) -> np.ndarray:
    """The kept mask grown back over rejected voxels within radius of a kept one, up to steps times.

    The statistical outlier filter (paper 001: 50 neighbours, 1 sigma) rejects what is sparse: SGBM strays, but
    also the thin, upright leaf tips at the top of a plant, whose 1 cm voxels form a chain one voxel wide. Those
    continue the kept blade voxel by voxel; a stray floats clear of it and stays out.
    """
    keep = np.asarray(keep, bool).copy()
    out = np.flatnonzero(~keep)
    if not len(out) or not keep.any() or steps <= 0:
        return keep
    near = cKDTree(V[out]).sparse_distance_matrix(cKDTree(V), radius, output_type="coo_matrix")
    adj = coo_matrix((np.ones(len(near.row)), (near.row, near.col)), shape=(len(out), len(V))).tocsr()
    for _ in range(steps):
        back = (adj @ keep.astype(float) > 0) & ~keep[out]
        if not back.any():
            break
        keep[out[back]] = True
    return keep


def rejected_pieces(V: np.ndarray, keep: np.ndarray, link: float, min_voxels: int, gap: float) -> np.ndarray:
    """Rejected voxels in pieces (linked at ``link``) of at least ``min_voxels`` that come within ``gap``
    of a kept voxel.

    A leaf's top stretch whose middle hides behind another blade is a chain of voxels the outlier filter
    rejects whole (its 50 neighbours reach far along the chain) and regrow cannot reach across the gap.
    SGBM's strays come in small clumps; a long chain next to the plant is leaf.
    """
    out = np.flatnonzero(~keep)
    back = np.zeros(len(V), bool)
    if not len(out) or not keep.any():
        return back
    comp = cloud.euclidean_clusters(V[out], link, min_size=min_voxels)
    cand = comp >= 0
    if not cand.any():
        return back
    d, _ = cKDTree(V[keep]).query(V[out[cand]], distance_upper_bound=gap)
    near = np.unique(comp[cand][np.isfinite(d)])
    back[out[np.isin(comp, near)]] = True
    return back


def voxel_normals(V: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normal of each point: the least-variance axis of its k nearest neighbours."""
    k = min(k, len(V))
    _, idx = cKDTree(V).query(V, k=k)
    nb = V[idx] - V[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vecs[:, :, 0]


def voxelize(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """(voxel of each point, voxel centroids): cloud.voxel_downsample's grid, keeping the point-to-voxel map."""
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    _, inverse = np.unique(np.ravel_multi_index(keys.T, dims), return_inverse=True)
    inverse = inverse.ravel()
    counts = np.bincount(inverse)
    cent = np.stack([np.bincount(inverse, weights=points[:, i]) for i in range(3)], axis=1) / counts[:, None]
    return inverse, cent


def _segment_points(P: np.ndarray, a, b, t0: float, t1: float, band: int):
    """Finite points of the pixels within ``band`` px of the image segment a->b, between t0 and t1 of it,
    their t and their pixel (u, v)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = np.linalg.norm(b - a)
    if length < 2:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2))
    d = (b - a) / length
    n = np.array([-d[1], d[0]])
    ts = np.arange(t0 * length, t1 * length + 1e-9, 0.5)
    offs = np.arange(-band, band + 0.5, 1.0)
    uv = a + ts[:, None, None] * d + offs[None, :, None] * n
    ui = np.rint(uv.reshape(-1, 2)).astype(int)
    h, w = P.shape[:2]
    ok = (ui[:, 0] >= 0) & (ui[:, 0] < w) & (ui[:, 1] >= 0) & (ui[:, 1] < h)
    ui = ui[ok]
    tt = np.repeat(ts / length, len(offs))[ok]
    flat = ui[:, 1] * w + ui[:, 0]
    flat, first = np.unique(flat, return_index=True)
    pts = P.reshape(-1, 3)[flat]
    good = np.isfinite(pts[:, 0])
    uv = np.stack([flat % w, flat // w], -1).astype(float)
    return pts[good], tt[first][good], uv[good]


def _tick(timings: dict, name: str, t0: float) -> float:
    t1 = time.perf_counter()
    timings.setdefault(name, []).append(t1 - t0)
    return t1


# ---------------------------------------------------------------- the pass

def read_pass_records(path: Path) -> tuple[dict[int, dict], dict[int, dict]]:
    """(/rig/pair record, /sim/pair_truth) of every pair, by sequence: for evaluation and benchmarks."""
    return LogReader(path, allow_damaged=True).records(topics.PAIR), row_truth.read_pair_truths(path)


@dataclass
class _Track:
    x_row: float
    views: list = field(default_factory=list)  # (pair index, plant index)


class RowPairJob:
    """One worker's RowPairProcessor (analysis.pairpool); the pass's per-pair truth only for the annotation oracle."""

    def __init__(self, calibration, settings: RowSettings, keypoints: KeypointSource, pair_truths: dict):
        self.proc = RowPairProcessor(Rectifier.from_calibration(calibration), settings, keypoints)
        self.pair_truths = pair_truths

    def __call__(self, pair, timings: dict) -> PairResult:
        return self.proc.process(pair, self.pair_truths.get(pair.sequence), timings)


def analyze_log(reader: LogReader, info, out: Path, rrd: bool = True, settings: RowSettings | None = None,
                keypoints: KeypointSource | None = None, workers: int | None = None) -> Result:
    """Traits per plant (plant_NN) and per leaf (plant_NN/leaf_MM) of a side-view pass; truth.csv from the
    simulator's per-pair truth when the log has it, joined after the measurement (``row_truth``). The pairs are
    processed on ``workers`` processes (default: every core; analysis.pairpool), then tracked and selected here."""
    settings = settings or RowSettings()
    try:
        keypoints = keypoints if keypoints is not None else row_keypoints.source(settings.keypoints)
    except ValueError as e:
        raise LogError(f"row.keypoints: {e}") from None
    rect = Rectifier.from_calibration(info.calibration)
    try:
        RowPairProcessor(rect, settings, keypoints)  # a settings error here, in one line, not in a worker
    except ValueError as e:
        raise LogError(f"{reader.path}: {e}") from None
    oracle = isinstance(keypoints, AnnotationKeypoints)
    timings: dict = {}
    results, offsets = [], []
    rec = _Recording(out / "analysis.rrd") if rrd else None
    job = (info.calibration, settings, keypoints, reader.records(topics.SIM_PAIR_TRUTH) if oracle else {})
    for pair, r in analysed_pairs(RowPairJob, job, reader.pairs(), workers, timings):
        results.append(r)
        offsets.append(float(pair.record.get("distance_m", 0.0)))
        if rec:
            rec.log_pair(len(results) - 1, r, offsets[-1])
    if not results:
        raise LogError(f"{reader.path}: the log has no complete stereo pairs")
    t = time.perf_counter()
    camera = info.calibration.world_from_left[:2, 3]
    tracks, measured, sources = select_pass(results, offsets, keypoints.method, settings, (camera[0], camera[1]))
    _tick(timings, "select", t)
    if not measured:
        raise LogError(f"{reader.path}: no plant found in its {len(results)} stereo pairs")
    write_traits_csv(out / "traits.csv", measured)
    pts = [r.points + [o, 0, 0] for r, o in zip(results, offsets) if r.points is not None and len(r.points)]
    if pts:
        cloud.write_ply(out / "cloud.ply", np.concatenate(pts))
    diag = {"pairs": len(results), "tracks": len(tracks),
            "triplets": sum(r.diagnostics.get("triplets", 0) for r in results),
            "triplets_rejected": sum(r.diagnostics.get("triplets_rejected", 0) for r in results),
            "per_pair": [r.diagnostics for r in results], "keypoints": settings.keypoints if keypoints is None else
            (row_keypoints.ANNOTATIONS if oracle else row_keypoints.DETECTOR)}
    result = Result(measured, timings=timings, pairs=len(results), diagnostics=diag)
    result.pair_results = results
    pair_truths = reader.records(topics.SIM_PAIR_TRUTH)
    if pair_truths:  # evaluation: the measured samples joined with the simulator's truth at their pairs
        truth, at_chosen = row_truth.truth_of(results, sources, pair_truths, rect)
        diag["plant_height_truth_at_chosen_pair"] = at_chosen
        result.truth_rows = truth_rows(measured, truth)
        write_truth_csv(out / "truth.csv", result.truth_rows)
    if rec:
        rec.close()
    return result


def select_pass(results: list[PairResult], offsets: list[float], kp_method: str, settings: RowSettings,
                camera: tuple = (0.0, 0.0)):
    """(tracks, trait rows, sources) of a pass's pair results: the plants tracked along the row, then each one's
    traits chosen over its views (also tests/bench/row_reselect.py). ``sources`` says which pair and view each
    sample's values came from, for the evaluation (``row_truth.truth_of``). ``camera``: the left camera's (x, y)
    in the head's frame, where the plants' positions are measured from (at the pass's first pair)."""
    tracks = _track_plants(results, offsets, settings.track_tolerance_m)
    start = camera[0] + (offsets[0] if offsets else 0.0)
    return (tracks, *_select(results, tracks, kp_method, settings, offsets, (start, camera[1])))


def _track_plants(results: list[PairResult], offsets: list[float], tol: float) -> list[_Track]:
    """Plants along the row: a stem is the plant of the nearest track within tol (stem x + odometry); a
    track seen in a third or less of the pairs of another within 2 tol is dropped (an echo of that one)."""
    tracks: list[_Track] = []
    for i, (r, off) in enumerate(zip(results, offsets)):
        for k, pv in enumerate(r.plants):
            if pv is None:
                continue
            x = pv.x_head + off
            near = [tr for tr in tracks if abs(tr.x_row - x) < tol and all(j != i for j, _ in tr.views)]
            if near:
                tr = min(near, key=lambda tr: abs(tr.x_row - x))
                tr.views.append((i, k))
                tr.x_row += (x - tr.x_row) / len(tr.views)
            else:
                tracks.append(_Track(x, [(i, k)]))
    tracks.sort(key=lambda tr: tr.x_row)
    # a second "stem" beside a plant's (a leaf's upright base) in one or two pairs is an echo of that plant, not
    # a plant: a real neighbour is seen in about as many pairs as the plant itself
    return [b for b in tracks if not any(a is not b and abs(a.x_row - b.x_row) < 2 * tol
                                         and len(a.views) >= 3 * len(b.views) for a in tracks)]


PLANT_METHODS = {
    "plant_height": ("m", ("paper 001 PPH: top of the plant's points above the RANSAC ground plane (5 extreme points "
                           "skipped) in each pair that sees the plant whole or cuts it only at the image's sides, over "
                           "5 cm below its top; of the views whose top is 10 cm or more from the stem along the row "
                           "(all if none is), the highest after skipping "
                           "the highest one (with 4 or more views); raised to the highest of its measured leaves' tops, "
                           "each leaf followed from its straight part through the cloud in its vertical plane (median "
                           "over the pairs that followed it), by at most 20 %, of the leaves whose collar is at least "
                           "40 % of that height up the stem")),
    "plant_width": ("m", ("paper 001 PPW: extent across the row (horizontal, perpendicular to travel) of the plant's "
                          "points (5 extreme points skipped), nearest and farthest edge each over the pairs that see "
                          "the plant whole (the most extreme view skipped with 4 or more); one side seen")),
    "convex_hull_volume": ("m3", ("Qhull convex hull of the plant's points and its stem's foot on the ground; with "
                                  "several whole views, of its points from all of them aligned on its stem (if larger)")),
    "surface_area": ("m2", ("paper 001 PSA: moving-least-squares smoothing (k=24 planes) then a mesh over the image "
                            "grid (2 px), depth jumps cut; stem triangles counted twice (one side of the cylinder seen); "
                            "with several whole views, scaled by the share of 1 cm voxels the other views (aligned on "
                            "its stem) add")),
    "stem_diameter": ("m", ("paper 001's image width scaled by distance, automated: the stem's plant-coloured "
                            "silhouette on the image rows 5-15 cm above the ground (median half-width per side), "
                            "radius = distance of the edge rays to the stem axis; median over the pairs that "
                            "measured the stem")),
}


POSITION_METHODS = {
    "along": ("paper 001's plant map: the stem axis's foot on the RANSAC ground, along the travel from the left "
              "camera at the pass's first pair (each pair placed by its distance_m; median over the plant's views)"),
    "across": ("horizontal distance of the stem axis's foot from the camera path, across the travel (median over "
               "the plant's views)"),
}


def _select(results, tracks, kp_method: str, s: RowSettings, offsets=None, start=(0.0, 0.0)):
    """Trait rows per plant and leaf, and where each sample's values came from: a plant's (pair, plant in it,
    the pair and plant its height came from), a leaf's (pair, leaf in it)."""
    measured, sources = [], {}
    n = 0
    for tr in tracks:
        # the plant's leaves, from every pair that measured them
        lv = [(results[j].leaves[q], j) for j, kk in tr.views for q in range(len(results[j].leaves))
              if results[j].leaves[q].plant == kk]
        whole = [(results[i].plants[k].centring_px, i, k) for i, k in tr.views if results[i].plants[k].whole]
        if not whole and not lv:
            continue
        name = f"plant_{n:02d}"
        n += 1
        lv.sort(key=lambda x: x[0].node_height)
        groups: list[list] = []  # one leaf measured in several pairs
        for leaf, j in lv:
            if groups and leaf.node_height - groups[-1][-1][0].node_height < s.leaf_merge_m:
                groups[-1].append((leaf, j))
            else:
                groups.append([(leaf, j)])
        if whole:  # plant traits only from a view that shows all of the plant
            _, i, k = min(whole)
            pv = results[i].plants[k]
            values = dict(pv.traits)
            views = [results[j].plants[q] for _, j, q in whole]
            # (height, pair, plant in that pair) of the views; and, as a top standing over a neighbour is reached by
            # following its leaf, not by paths from the stem, each leaf's top: the (upper) median over the pairs
            # that followed it (one may stray onto a crossing blade)
            hv = [(results[j].plants[q].traits["plant_height"], j, q, results[j].plants[q].top_from_stem_m)
                  for j, q in tr.views if "plant_height" in results[j].plants[q].traits]
            tops = [sorted((lf.top, j, lf.plant, lf.node_height) for lf, j in g if np.isfinite(lf.top)) for g in groups]
            values["plant_height"], hj, hq = height_over_views(hv, [t[len(t) // 2] for t in tops if t], s)
            radii = [results[j].plants[q].stem_radius for j, q in tr.views if results[j].plants[q].stem_radius > 0]
            if "stem_diameter" in values and radii:  # the stem does not sway: every pair that measured it counts
                values["stem_diameter"] = 2 * float(np.median(radii))
            values["plant_width"] = (_extreme([v.across_m[1] for v in views], s.views_skip_highest)
                                     + _extreme([-v.across_m[0] for v in views], s.views_skip_highest))
            if len(views) > 1 and (s.hull_from_views or s.area_from_views):
                merged, own = _merged_points(results, whole, pv, i, k)
                if s.hull_from_views and len(merged) >= 4:
                    values["convex_hull_volume"] = max(values["convex_hull_volume"], row.convex_hull_volume(merged))
                if s.area_from_views and len(own):
                    gain = len(np.unique(np.floor(merged / s.voxel_m).astype(np.int64), axis=0)) / len(
                        np.unique(np.floor(own / s.voxel_m).astype(np.int64), axis=0))
                    values["surface_area"] *= max(1.0, gain)
            for trait, value in values.items():
                unit, method = PLANT_METHODS[trait]
                measured.append(Trait(name, trait, float(value), unit, method))
            sources[name] = ("plant", i, k, hj, hq)
            bases = [(results[j].plants[q].base, (offsets or [0.0] * len(results))[j]) for j, q in tr.views]
            along = float(np.median([b[0] + off for b, off in bases])) - start[0]
            across = abs(float(np.median([b[1] for b, _ in bases])) - start[1])
            measured.append(Trait(name, "position_along_row", along, "m", POSITION_METHODS["along"]))
            measured.append(Trait(name, "position_across_row", across, "m", POSITION_METHODS["across"]))
        for q, grp in enumerate(groups):
            leaf, j = min(grp, key=lambda x: x[0].centring_px)
            lname = f"{name}/leaf_{q:02d}"
            measured.append(Trait(lname, "leaf_angle", leaf.leaf_angle, "deg",
                                  "paper 002: angle between the RANSAC 3D line (5 mm, score > 0.8) fitted to the stereo "
                                  "points along C-M and the plant's stem line (C-S fit must score > 0.8 too); "
                                  f"{kp_method}"))
            measured.append(Trait(lname, "node_height", leaf.node_height, "m",
                                  "paper 002: height above the RANSAC ground of the collar C (its viewing ray meeting "
                                  f"the stem axis); {kp_method}"))
            sources[lname] = ("leaf", j, results[j].leaves.index(leaf))
    return measured, sources


def _merged_points(results, whole, ref: PlantView, i: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(the plant's points from all its whole views, each moved so its stem meets ref's; ref's own points).

    The stem is the per-pair rigid correction: it does not sway, and its position in each pair's head frame
    places that pair along the row better than the odometry's centimetres."""
    pts, own = [], np.zeros((0, 3))
    for _, j, q in whole:
        r, pv = results[j], results[j].plants[q]
        if r.points is None:
            continue
        shift = np.array([ref.x_head - pv.x_head, ref.stem_line.point[1] - pv.stem_line.point[1], 0.0])
        pts.append(r.points[r.point_plant == q] + shift)
        if (j, q) == (i, k):
            own = pts[-1]
    return (np.concatenate(pts) if pts else np.zeros((0, 3))), own


def height_over_views(views: list[tuple], leaf_tops: list[tuple], s: RowSettings) -> tuple:
    """The plant's height as (value, pair, plant in that pair), from its views' (value, pair, plant, top's
    distance from the stem along the row) and its leaves' tops (value, pair, plant[, collar height]).

    The views whose top is at least ``top_min_from_stem_m`` out from the stem count (all of them if none is):
    a maize plant's top is the arch of a leaf out to the side, and a view whose top is over the stem has lost
    it behind a nearer leaf, or has a neighbour's leaf crossing above. Of those, the highest after skipping
    ``views_skip_highest`` as ``_extreme``, raised to the highest leaf top at most ``leaf_top_max_rise`` above
    it: a followed leaf reaches a top that no view's paths from the stem do, but one rising far over the views'
    height has strayed onto a neighbour's blade (a limit of 10 % would also drop real tops rising 10-19 %).

    A leaf's top counts only if its collar is at least ``leaf_top_min_node`` of the views' height up the stem: in
    the simulator's maize a leaf whose collar is below 20 % of the plant's height cannot reach 90 % of it even
    held straight, so a low leaf's path that gets there has strayed.
    """
    away = [v for v in views if not v[3] < s.top_min_from_stem_m] or views
    v = sorted(away, reverse=True)
    best = v[min(s.views_skip_highest, (len(v) - 1) // 3)][:3]
    limit = math.inf if s.leaf_top_max_rise < 0 else best[0] * (1 + s.leaf_top_max_rise)
    floor = s.leaf_top_min_node * best[0]
    return max([best] + [t[:3] for t in leaf_tops if t[0] <= limit and not (len(t) > 3 and t[3] < floor)])


def _extreme(values: list[float], skip: int) -> float:
    """The highest value after skipping the ``skip`` highest, with 4 or more values (3 or fewer: the highest).

    Each view sees the plant from a different place along the row, so its top (or far edge) may hide behind
    leaves in one view and show in another, while one view's segmentation may give it a neighbour's leaf."""
    v = sorted(values, reverse=True)
    return float(v[min(skip, (len(v) - 1) // 3)])  # 1-3 values: none skipped; 4-6: up to 1


class _Recording:
    """rerun recording: the plants' points of every pair, coloured by plant, along the row."""

    def __init__(self, path: Path):
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream("phenorig_row_analysis")
        self.rec.save(str(path))
        self.rec.log("row", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log_pair(self, index: int, r: PairResult, offset: float) -> None:
        if r.points is None or not len(r.points):
            return
        self.rec.set_time("pair", sequence=index)
        rng = np.random.default_rng(0)
        palette = rng.integers(40, 255, (max(1, len(r.plants)), 3)).astype(np.uint8)
        self.rec.log("row/plants", self.rr.Points3D(r.points + [offset, 0, 0], colors=palette[r.point_plant],
                                                     radii=0.003))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
