"""Paper 002's C-M-S leaf keypoints of a side-view pair: the detector that measures them, and the annotation oracle.

A triplet is three rectified-left pixels per leaf: C, the collar, where the midrib leaves the stem's surface;
M, on the midrib at the end of its straight part; S, on the stem's centre line below C. The leaf angle and the
node height are measured from the stereo points along C-M and C-S (``analysis.row_analysis``), so a source only
has to say where a leaf is.

``StemBladeKeypoints`` (the default, ``--keypoints detector``) finds them from what the rig recorded: around
each stem the pair's stereo points found, the plant points a few centimetres out from the stem's surface fall
into blades (the stem itself taken away, the blades of one plant no longer touch); the straight start of each
blade is a RANSAC line that must come back to the stem, rising outwards, and where it meets the stem's surface
is C. M lies 8 cm out along that line (or where the blade's points on it end), S on the stem axis below C.

``AnnotationKeypoints`` (``--keypoints annotations``) projects the simulator's truth triplets instead: an oracle
for the 3D stage's upper bound, and the reference the detector is scored against. Only it reads truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .. import cloud
from . import geometry

DETECTOR, GEOMETRIC, ANNOTATIONS = "detector", "geometric", "annotations"


@dataclass
class Triplet:
    """Paper 002's C (collar), M (midrib) and S (stem) keypoints of one leaf, rectified-left pixels (u, v)."""

    c: np.ndarray
    m: np.ndarray
    s: np.ndarray
    ref: object = None  # the source's own id of the leaf (the annotation's (plant_id, leaf index)); None from a detector
    stem: int | None = None  # the pair's stem the detector found the leaf on


@dataclass
class PairContext:
    """What a keypoint source may look at in one pair: the rectified images and the pair's stereo geometry."""

    pair: object  # logread.StereoPair
    rect: object  # stereo.Rectifier
    left_rectified: np.ndarray
    points: np.ndarray | None = None  # HxWx3 stereo points, head frame (NaN: none)
    plant_pixels: np.ndarray | None = None  # flat pixel indices the preprocessing kept as plant
    stems: list = field(default_factory=list)  # geometry.Line3D per stem (front surface line, pointing up)
    radii: list = field(default_factory=list)  # measured stem radius per stem (m), or None
    ground: geometry.GroundPlane | None = None
    origin: np.ndarray | None = None  # the left camera centre, head frame
    world_from_rectified: np.ndarray | None = None
    pair_truth: dict | None = None  # the simulator's per-pair truth: for the annotation oracle only


class KeypointSource(Protocol):
    method: str  # said in every leaf trait's method

    def triplets(self, ctx: PairContext) -> list[Triplet]: ...


@dataclass
class BladeSettings:
    """The geometric detector's settings (``--set row.geometric.NAME=VALUE``)."""

    inner_gap_m: float = 0.006  # points this far out from the stem's surface and more are blade, not stem
    reach_m: float = 0.09  # ... up to this far out: the straight start of a blade
    default_radius_m: float = 0.011  # stem radius where the pair did not measure it
    cell_m: float = 0.004  # points thinned to one per cell of this size
    link_m: float = 0.009  # thinned points this close are one blade
    min_points: int = 25  # a blade has at least this many thinned points
    min_span_m: float = 0.02  # ... spanning this far out from the stem along its line
    line_m: float = 0.012  # RANSAC line threshold of a blade's straight start (about half a blade's width)
    max_miss_m: float = 0.008  # the line passes this close to the stem's surface
    angle_range_deg: tuple = (3.0, 88.0)  # from the stem's up direction, rising outwards
    straight_m: float = 0.08  # M this far from C along the blade's line (nearer where its points end)
    min_node_gap_m: float = 0.02  # two collars on one side of a stem closer than this in height are one leaf
    min_node_gap_across_m: float = 0.008  # ... and on opposite sides (a maize plant's two ranks of leaves)
    stem_segment_m: float = 0.04  # |CS|, at most half the gap to the collar below
    margin_px: int = 8  # keypoints this close to the image border are dropped


class StemBladeKeypoints:
    """The C-M-S triplets from the stems and blades in the pair's stereo points (see the module docstring)."""

    method = ("C-M-S keypoints detected from the stereo points: blade starts (RANSAC lines) leaving the stem's "
              "surface, C where they meet it, M 8 cm out along them")

    def __init__(self, settings: BladeSettings | None = None):
        self.s = settings or BladeSettings()

    def triplets(self, ctx: PairContext) -> list[Triplet]:
        if ctx.points is None or ctx.plant_pixels is None or not ctx.stems:
            return []
        s = self.s
        pts = ctx.points.reshape(-1, 3)[ctx.plant_pixels]
        axes, radii = [], []
        for ln, r in zip(ctx.stems, ctx.radii or [None] * len(ctx.stems)):
            r = r if r else s.default_radius_m
            axes.append(geometry.stem_axis(ln, r, ctx.origin))
            radii.append(r)
        rho = np.stack([ax.distance(pts) for ax in axes])  # distance from each stem's axis
        own = np.argmin(rho, axis=0)
        out = []
        h, w = ctx.points.shape[:2]
        for k, (ax, r) in enumerate(zip(axes, radii)):
            rk = rho[k]
            sel = (own == k) & (rk > r + s.inner_gap_m) & (rk < r + s.reach_m)
            sel &= ctx.ground.height(pts) > 0.02
            blades = self._blades(pts[sel], ax, r, ctx.ground)
            blades.sort(key=lambda b: b[0])
            kept: list = []
            for b in blades:  # one leaf per collar height (a blade split by a crossing leaf is found twice)
                if kept:
                    same_side = float((b[2] - b[1]) @ (kept[-1][2] - kept[-1][1])) > 0
                    if b[0] - kept[-1][0] < (s.min_node_gap_m if same_side else s.min_node_gap_across_m):
                        if b[3] > kept[-1][3]:
                            kept[-1] = b
                        continue
                kept.append(b)
            below = 0.0
            for hc, c3, m3, _ in kept:
                seg = min(s.stem_segment_m, 0.5 * (hc - below))
                below = hc
                s3 = geometry.stem_point_at(ax, ctx.ground, hc - seg)
                uv = project_rectified(np.array([c3, m3, s3]), ctx.world_from_rectified, ctx.rect.P1)
                if np.all((uv >= s.margin_px) & (uv < [w - s.margin_px, h - s.margin_px])):
                    out.append(Triplet(uv[0], uv[1], uv[2], stem=k))
        return out

    def _blades(self, pts: np.ndarray, axis: geometry.Line3D, r: float, ground: geometry.GroundPlane) -> list[tuple]:
        """(collar height, C, M, inlier count) of every blade start among one stem's points near it."""
        s = self.s
        if len(pts) < s.min_points:
            return []
        cells = np.floor(pts / s.cell_m).astype(np.int64)
        _, first = np.unique(cells, axis=0, return_index=True)
        q = pts[first]
        if len(q) < s.min_points:
            return []
        pairs = cKDTree(q).query_pairs(s.link_m, output_type="ndarray")
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(q), len(q)))
        n, label = connected_components(g, directed=False)
        out = []
        for lab in range(n):
            part = q[label == lab]
            rng = np.random.default_rng(lab)
            while len(part) >= s.min_points:
                found = self._blade(part, axis, r, ground, rng)
                if found is None:
                    break
                blade, inliers = found
                if blade is not None:
                    out.append(blade)
                part = part[~inliers]
        return out

    def _blade(self, part, axis, r, ground, rng):
        """One RANSAC line of the part: ((collar height, C, M, inliers) or None if it is no blade start, inlier
        mask), or None when no line holds enough of the part."""
        s = self.s
        ln = geometry.fit_line_ransac(part, s.line_m, 200, rng=rng)
        if ln.inliers.sum() < s.min_points:
            return None
        inl = part[ln.inliers]
        out_dir = _outwards(ln.direction, ln.point, axis)
        t = (inl - ln.point) @ out_dir
        span = float(np.ptp(t))
        up = axis.direction
        angle = math.degrees(math.acos(max(-1.0, min(1.0, float(out_dir @ up)))))
        line = geometry.Line3D(ln.point, out_dir, ln.inliers, ln.score)
        c3 = geometry.line_meets_cylinder(line, axis, r)
        miss = float(axis.distance(c3[None])[0]) - r
        lo, hi = s.angle_range_deg
        if span < s.min_span_m or not lo <= angle <= hi or miss > s.max_miss_m:
            return (None, ln.inliers)
        hc = float(ground.height(c3[None])[0])
        return ((hc, c3, c3 + self._straight(line, part, c3) * out_dir, int(ln.inliers.sum())), ln.inliers)

    def _straight(self, line: geometry.Line3D, part: np.ndarray, c3: np.ndarray) -> float:
        """How far from C to put M: ``straight_m``, or less where the blade's points on its line end."""
        t = (part[line.inliers] - c3) @ line.direction
        return min(self.s.straight_m, float(t.max())) if len(t) else 0.0


def _outwards(direction: np.ndarray, point: np.ndarray, axis: geometry.Line3D) -> np.ndarray:
    """The line's direction pointing away from the stem's axis."""
    d = direction / np.linalg.norm(direction)
    w = point - axis.point
    radial = w - (w @ axis.direction) * axis.direction
    return d if float(d @ radial) >= 0 else -d


def project_rectified(world: np.ndarray, world_from_rectified: np.ndarray, P1: np.ndarray) -> np.ndarray:
    """Pixels (u, v) in the rectified left image of points in the frame ``world_from_rectified`` maps to."""
    pr = cloud.transform(world, np.linalg.inv(world_from_rectified))
    hom = np.c_[pr, np.ones(len(pr))] @ P1.T
    return hom[:, :2] / hom[:, 2:3]


# ---------------------------------------------------------------- the oracle

class AnnotationKeypoints:
    """The simulator's annotation of the C-M-S triplets: the oracle, never the measuring default.

    The truth triplet of every front-row leaf, at the pair's instant, is projected into the rectified
    left image as an annotator marks it (paper 002): C at the collar, where the midrib leaves the stem's
    surface, M on the midrib at the end of its straight part, S on the stem's centre line (the stem
    axis at the triplet's S height). A triplet is kept when it is inside the image and visible: at least
    ``min_visible`` of the samples along C-M and along C-S show that surface in the simulator's depth truth
    (not hidden behind another leaf or stem).
    """

    method = "C-M-S keypoints from the simulator's annotations (truth triplets projected into the left image, visible ones)"

    def __init__(self, min_visible: float = 0.7, margin_px: int = 8, whole_in_image: bool = True):
        # whole_in_image False: a triplet whose collar is in the image counts even with its M or S outside it
        self.min_visible, self.margin, self.whole = min_visible, margin_px, whole_in_image

    def triplets(self, ctx: PairContext) -> list[Triplet]:
        pt = ctx.pair_truth
        if not pt or "left_depth" not in ctx.pair.truth:
            return []
        rect = ctx.rect
        left_from_world = np.linalg.inv(rect.calib.world_from_left)
        travel = np.array([pt["travel_m"], 0.0, 0.0])
        (m1, m2), _ = rect.maps
        depth = cv2.remap(ctx.pair.truth["left_depth"].astype(np.float32), m1, m2, cv2.INTER_NEAREST)
        h, w = depth.shape
        out = []
        for plant in pt["plants"]:
            x, y = plant["position"]
            for lf in plant["leaves"]:
                c3, m3 = np.array([x, y, lf["node_height"]]), np.array(lf["midrib"])
                s3 = np.array([x, y, lf["stem"][2]])
                collar = np.array(lf["collar"])
                cm = np.linspace(0.3, 1.0, 15)[:, None]
                pts = np.concatenate([[c3, m3, s3, collar], collar + cm * (m3 - collar),
                                      c3 + np.linspace(0.2, 1.0, 9)[:, None] * (s3 - c3)])
                cam = cloud.transform(pts - travel, left_from_world)  # left camera frame
                uv, z_rect = project_left_camera(cam, rect)
                inside = uv[:4] if self.whole else uv[3:4]
                if not (np.all(z_rect > 0) and np.all((inside >= self.margin) & (inside < [w - self.margin, h - self.margin]))):
                    continue
                # C where the annotator sees the midrib leave the stem: the collar on the stem's surface
                uv, cam = np.concatenate([uv[3:4], uv[1:3], uv[4:]]), np.concatenate([cam[3:4], cam[1:3], cam[4:]])
                ui = np.clip(np.rint(uv).astype(int), 0, [w - 1, h - 1])
                seen = depth[ui[:, 1], ui[:, 0]]
                r = 0.5 * plant["stem_diameter"]
                mid_ok = np.abs(seen[3:18] - cam[3:18, 2]) < 0.01  # the leaf surface itself
                stem_ok = np.abs(seen[18:] - (cam[18:, 2] - r)) < r + 0.005  # the stem's front, near the axis
                if mid_ok.mean() >= self.min_visible and stem_ok.mean() >= self.min_visible:
                    out.append(Triplet(uv[0], uv[1], uv[2], ref=(plant["plant_id"], lf["index"])))
        return out


def project_left_camera(cam_points: np.ndarray, rect) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (u, v) in the rectified left image of left-camera-frame points, and their rectified depth."""
    pr = cam_points @ rect.R1.T
    hom = np.c_[pr, np.ones(len(pr))] @ rect.P1.T
    return hom[:, :2] / hom[:, 2:3], pr[:, 2]
