"""A synthetic multiview scene: a stem with fruits at known nodes and divergence angles, seen as plant masks
from a circle of cameras (the ROMI scan's geometry by default), for choosing and checking the multiview
analysis's methods off the one real plant.

The plant: a stem (slightly leaning and bowed) with fruits on thin stalks. Each fruit leaves the stem at its
node on a stalk thinner than a pixel and a half, then runs straight, rising at its own angle from the stem;
the stalk is lost from the masks the way a median filter loses it (a 3 x 3 opening), so the carved fruits
stand apart from the stem as on the real scan. Masks are drawn at 4x and averaged down, so their edges are
right to a quarter pixel; ``pose_noise`` and ``edge_noise_px`` perturb poses and mask edges.

``hard=True`` adds what the real scan's lower stem shows and the plain scene lacks: the lowest organs crowded
within a few millimetres of each other, fruits hanging down or lying close along the stem, fruits bowed
along their length, pedicels long and thin enough that part of them stays in the masks, and a flat cauline
leaf beside the branch at each of the lowest nodes (one organ for a hand count: the leaf subtends it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from analysis.multiview.carve import View

GOLDEN_DEG = 137.5


@dataclass
class Scene:
    views: list
    box: tuple
    node_positions_m: np.ndarray  # arc length of each fruit's node along the stem, from the stem's base
    angles_deg: np.ndarray  # divergence angles in the spiral's own sense (len = fruits - 1)
    internodes_m: np.ndarray
    sense: str  # the spiral's turning sense seen from above ("ccw" or "cw")
    segments: list = field(default_factory=list)  # (a, b, radius, visible) cylinders, m


def _look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    forward = target - centre
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, down, forward])
    T[:3, 3] = centre
    return T


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) * angle)[0]


def _render(segments, K, pose, size, supersample: int = 4, stalk_open_px: int = 3) -> np.ndarray:
    """The plant mask of one view, drawn at ``supersample`` x over the plant's bounding box only."""
    w, h = size
    s = supersample
    cam = np.linalg.inv(pose)
    lines = []
    for a, b, r, visible in segments:
        n = max(2, int(np.linalg.norm(b - a) / 0.002) + 1)
        pts = a + np.linspace(0, 1, n)[:, None] * (b - a)
        pc = pts @ cam[:3, :3].T + cam[:3, 3]
        uv = (pc[:, :2] / pc[:, 2:3]) * K[0, 0] + K[:2, 2]
        for i in range(n - 1):
            z = 0.5 * (pc[i, 2] + pc[i + 1, 2])
            thick = max(1, int(round(2 * r * K[0, 0] / z * s)))
            lines.append((visible, np.round(uv[i] * s), np.round(uv[i + 1] * s), thick))
    # the canvas: the lines' bounding box (whole output pixels, a margin for thickness and the opening)
    ends = np.array([p for _, p0, p1, _ in lines for p in (p0, p1)])
    pad = max(t for *_, t in lines) + 4 * s
    x0, y0 = (np.clip(np.floor((ends.min(axis=0) - pad) / s), 0, [w, h])).astype(int)
    x1, y1 = (np.clip(np.ceil((ends.max(axis=0) + pad) / s), 0, [w, h])).astype(int)
    mask = np.zeros((h, w), bool)
    if x1 <= x0 or y1 <= y0:
        return mask
    off = np.array([x0 * s, y0 * s])
    canvases = {True: np.zeros(((y1 - y0) * s, (x1 - x0) * s), np.uint8),
                False: np.zeros(((y1 - y0) * s, (x1 - x0) * s), np.uint8)}
    for visible, p0, p1, thick in lines:
        cv2.line(canvases[visible], tuple(int(v) for v in p0 - off), tuple(int(v) for v in p1 - off), 255, thick)
    masks = {}
    for visible, c in canvases.items():
        masks[visible] = cv2.resize(c, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA) >= 128
    thin = masks[False].astype(np.uint8)
    kernel = np.ones((stalk_open_px, stalk_open_px), np.uint8)
    thin = cv2.morphologyEx(thin, cv2.MORPH_OPEN, kernel) > 0  # what a median keeps of a stalk: nothing
    mask[y0:y1, x0:x1] = masks[True] | thin
    return mask


def _hard_organ(xr, node, t, out, tip_len: float, leaf: bool) -> list:
    """The segments of one organ of a hard scene: a fruit rising, standing out, hanging or lying along the stem,
    bowed, on a long thin pedicel partly seen; with ``leaf``, a flat cauline leaf beside it."""
    kind = xr.random()
    if kind < 0.1:
        rise = xr.uniform(100, 150)  # hanging down
    elif kind < 0.2:
        rise = xr.uniform(8, 18)  # lying close along the stem
    else:
        rise = xr.uniform(25, 80)
    bend = xr.normal(0, 25)  # the fruit's bow over its length, in its plane with the stem (deg)
    pedicel = xr.uniform(0.003, 0.01)
    pedicel_r = xr.uniform(0.0002, 0.00035)  # 1.5-2.7 px wide at 0.3 m: the masks keep some of it
    segs = []

    def heading(deg: float) -> np.ndarray:
        a = math.radians(deg)
        return math.cos(a) * t + math.sin(a) * out

    a = node + heading(rise) * pedicel
    segs.append((node, a, pedicel_r, False))
    for j in range(4):
        b = a + heading(rise + bend * (j + 0.5) / 4) * tip_len / 4
        segs.append((a, b, 0.0005, True))
        a = b
    if leaf:  # a blade 4-8 mm wide, 12-25 mm long, at about the fruit's azimuth, drawn as strips across it
        spin = _rot(t, math.radians(xr.normal(0, 15)))
        along = spin @ heading(xr.uniform(40, 80))
        across = np.cross(along, t)
        across /= np.linalg.norm(across)
        length, width = xr.uniform(0.012, 0.025), xr.uniform(0.004, 0.008)
        for f in np.linspace(-1, 1, 9):
            half = math.sqrt(max(0.0, 1 - f * f)) * 0.5 * length
            c = node + along * (0.5 * length + 0.001) + across * f * width / 2
            segs.append((c - along * half, c + along * half, width / 16, True))
    return segs


def make_scene(seed: int = 0, fruits: int = 20, n_views: int = 60, image_size=(1440, 1080), focal_px: float = 1158.755,
               radius_m: float = 0.3, camera_z_m: float = 0.08, pose_noise: tuple = (0.0, 0.0),
               edge_noise_px: float = 0.0, permutations: int = 2, stalk_m: tuple = (0.002, 0.006),
               internodes_mm: tuple | None = None, hard: bool = False) -> Scene:
    """A scene. ``pose_noise``: (rotation deg, translation m) standard deviations of each view's pose error.
    ``permutations``: pairs of successive fruits swapped along the stem (the 2-alpha, -alpha, 2-alpha pattern
    of real Arabidopsis). ``internodes_mm``: (low, high) of uniform internodes; None: a gamma spread from 2 to
    40 mm (mean 10) like a real inflorescence's. ``hard``: the real lower stem's harder organs (see the module's
    docstring), drawn from a generator of their own, so the plain scene of a seed stays the same."""
    rng = np.random.default_rng(seed)
    xr = np.random.default_rng([seed, 1])
    base = np.array([rng.normal(0, 0.005), rng.normal(0, 0.005), -0.19])
    height = 0.28
    lean = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), 1.0])
    lean /= np.linalg.norm(lean)
    bow = rng.normal(0, 0.01, 2)

    def stem_at(s: float) -> np.ndarray:
        u = s / height
        return base + lean * s + np.array([bow[0], bow[1], 0.0]) * 4 * u * (1 - u)

    samples = np.linspace(0, height, 281)
    stem_pts = np.stack([stem_at(s) for s in samples])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(stem_pts, axis=0), axis=1))])
    segments = [(stem_pts[i], stem_pts[i + 1], 0.001 - 0.0004 * i / 280, True) for i in range(280)]
    if internodes_mm is None:
        internodes = np.clip(rng.gamma(2.0, 5.0, fruits - 1), 2.0, 40.0) / 1000.0
        if hard:  # nodes down to a millimetre apart, the lowest four crowded within a few
            internodes = np.clip(rng.gamma(2.0, 5.0, fruits - 1), 1.0, 40.0) / 1000.0
            internodes[:4] = xr.uniform(1.0, 5.0, 4) / 1000.0
    else:
        internodes = rng.uniform(*internodes_mm, fruits - 1) / 1000.0
    pos = 0.02 + np.concatenate([[0.0], np.cumsum(internodes)])
    pos = pos * min(1.0, (height - 0.015) / pos[-1])
    sense = "ccw" if rng.random() < 0.5 else "cw"
    spiral = np.cumsum(np.concatenate([[rng.uniform(0, 360)], rng.normal(GOLDEN_DEG, 8.0, fruits - 1)]))
    order = np.arange(fruits)
    for k in rng.choice(np.arange(1, fruits - 2), size=permutations, replace=False):
        order[[k, k + 1]] = order[[k + 1, k]]
    azimuth = spiral[order] * (1 if sense == "ccw" else -1)
    for k in range(fruits):
        s = pos[k]
        node = np.array([np.interp(s, samples, stem_pts[:, a]) for a in range(3)])
        t = stem_at(min(s + 0.001, height)) - stem_at(max(s - 0.001, 0))
        t /= np.linalg.norm(t)
        ref = np.cross(t, [0.0, 1.0, 0.0])
        ref /= np.linalg.norm(ref)
        out = _rot(t, math.radians(azimuth[k])) @ ref
        rise = math.radians(rng.uniform(25, 70))  # from the stem
        d = math.cos(rise) * t + math.sin(rise) * out
        stalk = rng.uniform(*stalk_m)
        tip_len = rng.uniform(0.01, 0.03) if s < height - 0.05 else rng.uniform(0.006, 0.012)
        if hard:
            segments += _hard_organ(xr, node, t, out, tip_len, leaf=k < 3)
            continue
        a = node + d * stalk
        b = a + d * tip_len
        segments.append((node, a, 0.0002, False))
        segments.append((a, b, 0.0005, True))
    ccw = np.diff(azimuth) % 360.0
    angles = ccw if sense == "ccw" else (360.0 - ccw) % 360.0
    centre = np.array([0.0, 0.0, camera_z_m])
    target = np.array([0.0, 0.0, camera_z_m - radius_m * math.tan(math.radians(20))])
    K = np.array([[focal_px, 0, image_size[0] / 2], [0, focal_px, image_size[1] / 2], [0, 0, 1.0]])
    views = []
    for k in range(n_views):
        phi = 2 * math.pi * k / n_views
        c = centre + radius_m * np.array([math.cos(phi), math.sin(phi), 0.0])
        pose = _look_at(c, target)
        mask = _render(segments, K, pose, image_size)
        if edge_noise_px > 0:
            field_ = cv2.GaussianBlur(rng.normal(0, 1, mask.shape).astype(np.float32), (0, 0), 6)
            field_ *= edge_noise_px / (field_.std() or 1.0)
            sd = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3) - \
                cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
            mask = sd < field_
        if pose_noise[0] or pose_noise[1]:
            err = np.eye(4)
            err[:3, :3] = _rot(rng.normal(0, 1, 3) / math.sqrt(3), math.radians(pose_noise[0]) * abs(rng.normal()))
            err[:3, 3] = rng.normal(0, pose_noise[1], 3)
            pose = pose @ err  # the pose the analysis is told: off from the one that drew the mask
        views.append(View(mask, K, np.zeros(5), pose))
    box = (-0.05, 0.05, -0.05, 0.05, -0.19, 0.1)
    nodes_arc = np.interp(pos, samples, arc)
    return Scene(views, box, nodes_arc, angles, np.diff(nodes_arc), sense, segments)
