"""The field scene: rows of young maize plants beside a vehicle's camera path, leaves moving in the wind.

Frame (metres): origin on the ground directly below the left camera centre when
the vehicle has travelled 0 m; x along the direction of travel, z up, y = z x x
from the camera path towards the row (the row is on the vehicle's left). The
ground is z = 0, so a height above the ground is a z coordinate. The head at
travelled distance s is ``SimStereoRig.field_side_view()`` moved by (s, 0, 0):
``StereoRenderer.render(0.0, exposure_s, ..., rig_offset_m=(s, 0, 0),
surfaces=scene.at_time(t_s))``. All surfaces are world-fixed (``rotates=False``).

Labels (protocol/labels.py): the ground is SOIL, the sky BACKGROUND, every stem
STEM and leaf k of a plant (k = 0 the lowest) ``L.leaf(k)`` = 10 + k. Which plant
a stem or leaf pixel belongs to is the separate plant-id image
(``CameraRender.plant_ids``): 0 no plant, 1..n_plants the front row in order of
x, n_plants + 1..2 n_plants the background row. (plant id, label) is distinct for
every stem and leaf.

The plant is a V6-V10 maize plant (0.6-0.95 m): a tapering vertical stem, strap
leaves on two ranks (~180 deg apart, with a twist per node and some jitter),
each leaf leaving its collar straight at the leaf angle and arching over past
the first STRAIGHT_FRACTION of its length. The straight start makes paper 002's
collar-midrib-stem (C-M-S) triplet exact: M is the end of the straight part, S
lies on the vertical below C, so the triplet's angle is the leaf angle.

Wind is a deterministic sway per leaf: its leaf angle, azimuth and arching
oscillate with amplitudes proportional to wind_m_s and a phase and frequency
drawn from the seed. Stems stay rigid (young maize stems are stiff; collars,
hence node heights, do not move). Truth is computed from the meshes at the
instant asked for.

Per-plant truth of paper 001's traits, from the meshes at that instant:
plant_height (top vertex, the ground is z = 0), plant_width (extent across the
row, along y: paper 001's PPW = Z_max - Z_min, its Z pointing from the camera to
the row), convex_hull_volume (hull of all the plant's vertices), surface_area
(the stem's lateral mesh area plus one side of every leaf: paper 001's manual
reference, leaf area plus stem cylinders) and stem_diameter (the mean diameter
over STEM_DIAMETER_BAND_M above the ground; the stem tapers linearly, so it is
the diameter at the band's middle). ``pair_truth(t, travel)`` is the truth a
simulated camera records with each pair: the instant, the rig's true travel and
the front-row plants near the head.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import ConvexHull

from hil_sim import looks
from hil_sim import textures as tex
from hil_sim.scene import Scene, Surface, grid_faces, revolve
from protocol import labels as L

ROW_SPACING_M = 0.76  # maize rows; PhenoBot 3.0 drives between 0.76 m rows (paper 002)
GROUND_TILE_M = 0.3  # soil texture tile (0.6 mm per texel, ~1 pixel at the row)
GROUND_NEAR_Y_M = -1.0  # the ground starts under the vehicle
FAR_Y_M = 6.0  # the sky plane; beyond it nothing is drawn
SKY_TOP_Z_M = 12.0
PASS_MARGIN_M = 8.0  # ground and sky reach this far beyond the rows along x, for the wide lens
SKY_RGB = (0.62, 0.72, 0.86)

CAMERA_CLEARANCE_M = 0.2  # no leaf comes closer than this to the camera path (y), at any wind phase
MIN_LEAF_Z_M = 0.01  # no leaf touches the ground
MAX_PLANT_TOP_Z_M = 0.95  # the default head sees ~1 m high at the row
MIN_NODE_GAP_M = 0.015
STRAIGHT_FRACTION = 0.2  # of the leaf's length, straight from the collar
STEM_SEGMENT_M = 0.04  # |CS| of the truth triplet (less when the node below is closer)
MAIZE_LEAF_GRID = (40, 4)  # cells along the midrib, across
MIDRIB_POINT_ROW = round(STRAIGHT_FRACTION * MAIZE_LEAF_GRID[0])  # grid row of M
assert MIDRIB_POINT_ROW == STRAIGHT_FRACTION * MAIZE_LEAF_GRID[0], "M must fall on a grid row"
STEM_SEGMENTS = 24
STEM_DIAMETER_BAND_M = (0.05, 0.15)  # heights above the ground over which stem_diameter is the mean diameter
PAIR_TRUTH_HALF_WIDTH_M = 1.6  # pair_truth lists the front-row plants this close to the head along x

LEAF_TEXTURE_SHAPE = (64, 512)  # rows across, columns along the blade
STEM_TEXTURE_SHAPE = (512, 64)  # rows along the stem, columns around it
SOIL_TEXTURE_SHAPE = (512, 512)
N_LEAF_TEXTURES = 16  # pooled: one texture per leaf would overflow the renderer's 32 k-row atlas
N_STEM_TEXTURES = 4
N_SOIL_TEXTURES = 2

# Wind amplitude per m/s of wind, for the leaf that moves most (gain 1).
WIND_ANGLE_DEG_PER_M_S = 2.5
WIND_AZIMUTH_DEG_PER_M_S = 4.0
WIND_BEND_DEG_PER_M_S = 6.0
WIND_FREQ_RANGE_HZ = (0.5, 1.5)
MAX_WIND_M_S = 6.0


@dataclass
class PlantSurface(Surface):
    """A stem or leaf mesh that knows its plant (the renderer's plant-id image)."""

    plant_id: int = 0


@dataclass(frozen=True)
class MaizeLeaf:
    """One leaf's shape at rest and its wind sway; angles in degrees."""

    index: int  # 0 = lowest; label L.leaf(index)
    node_height: float  # collar height above the ground (m)
    azimuth_deg: float  # horizontal direction the blade leaves the stem
    leaf_angle_deg: float  # straight part of the midrib from the vertical stem
    length: float  # along the midrib (m)
    width: float  # widest (m)
    bend_deg: float = 0.0  # how far the midrib turns down over the arching part
    cup: float = 0.0  # margins lifted by cup x half-width (a V-shaped blade)
    texture_index: int = 0
    flip_v: bool = False
    wind_gain: float = 0.0  # 0..1: the share of the wind amplitudes this leaf sways with
    wind_freq_hz: float = 1.0
    wind_phase: tuple[float, float, float] = (0.0, 0.0, 0.0)  # angle, azimuth, bend (rad)


@dataclass(frozen=True)
class MaizePlant:
    plant_id: int  # 1..255, the plant-id image value
    x: float
    y: float
    stem_radius_base: float
    stem_radius_top: float
    stem_top_z: float  # tip of the whorl
    leaves: tuple[MaizeLeaf, ...]
    row: int = 0  # 0 front, 1 background
    stem_texture_index: int = 0

    def stem_radius(self, z):
        return self.stem_radius_base + (self.stem_radius_top - self.stem_radius_base) * np.asarray(z) / self.stem_top_z


def maize_outline(s: np.ndarray) -> np.ndarray:
    """Half-width along the blade, max 1: narrow at the collar, a long parallel-sided strap, tapering tip."""
    s = np.asarray(s, float)
    widening = 0.55 + 0.45 * np.sin(np.clip(s / 0.25, 0.0, 1.0) * np.pi / 2)
    tip = np.clip((1.0 - s) / 0.4, 0.0, 1.0) ** 0.7
    return np.where(s < 0.6, widening, tip)


def maize_leaf_texture(rng: np.random.Generator, shape=LEAF_TEXTURE_SHAPE) -> np.ndarray:
    """Green blade with parallel veins (streaks along u), mottling, fine grain and a pale midrib at v = 0.5."""
    h, w = shape
    base = np.array([0.16, 0.40, 0.09]) * rng.uniform(0.88, 1.12, 3)
    streaks = tex.fbm(rng, h, w, cells=(8, 4, 2), aspect=10.0)
    mottle = tex.fbm(rng, h, w, cells=(32, 16, 8))
    grain = tex.fbm(rng, h, w, cells=(4, 2), persistence=0.8)
    img = base * (1.0 + 0.10 * streaks + 0.12 * mottle + 0.08 * grain)[..., None]
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    uu, vv = np.meshgrid(u, v)
    midrib = np.exp(-((np.abs(vv - 0.5) * 2 / (0.08 * (1.0 - 0.7 * uu) + 0.02)) ** 2))[..., None]
    img = img * (1 - 0.6 * midrib) + np.array([0.45, 0.60, 0.30]) * 0.6 * midrib
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def leaf_state(leaf: MaizeLeaf, t_s: float, wind_m_s: float) -> tuple[float, float, float]:
    """(leaf angle, azimuth, bend) in radians at time t_s: the rest shape plus the wind sway."""
    w = 2 * math.pi * leaf.wind_freq_hz * t_s
    a = leaf.wind_gain * wind_m_s
    pa, pz, pb = leaf.wind_phase
    return (math.radians(leaf.leaf_angle_deg + a * WIND_ANGLE_DEG_PER_M_S * math.sin(w + pa)),
            math.radians(leaf.azimuth_deg + a * WIND_AZIMUTH_DEG_PER_M_S * math.sin(w + pz)),
            math.radians(leaf.bend_deg + a * WIND_BEND_DEG_PER_M_S * math.sin(w + pb)))


def leaf_geometry(plant: MaizePlant, leaf: MaizeLeaf, angle: float, azimuth: float, bend: float) -> dict:
    """Vertex grid ((nu+1)(nv+1), 3), row-major, rows along the midrib from the collar, and the C-M-S triplet.

    The midrib is straight at ``angle`` from the vertical for STRAIGHT_FRACTION of the length, then
    turns down at constant curvature by ``bend`` (exact integral of the unit tangent).
    """
    nu, nv = MAIZE_LEAF_GRID
    s = np.linspace(0.0, 1.0, nu + 1)
    arc = s * leaf.length
    a0 = STRAIGHT_FRACTION * leaf.length
    e0 = math.pi / 2 - angle  # elevation above horizontal of the straight part
    curved = arc > a0
    elev = np.full_like(s, e0)
    hor, up = arc * math.cos(e0), arc * math.sin(e0)
    if abs(bend) > 1e-12:
        kappa = bend / (leaf.length - a0)
        elev = np.where(curved, e0 - kappa * (arc - a0), e0)
        hor = np.where(curved, a0 * math.cos(e0) + (math.sin(e0) - np.sin(elev)) / kappa, hor)
        up = np.where(curved, a0 * math.sin(e0) + (np.cos(elev) - math.cos(e0)) / kappa, up)
    d = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    lateral = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])
    zhat = np.array([0.0, 0.0, 1.0])
    h = leaf.node_height
    collar = np.array([plant.x, plant.y, h]) + float(plant.stem_radius(h)) * d  # on the stem surface
    mid = collar + hor[:, None] * d + up[:, None] * zhat
    normal = -np.sin(elev)[:, None] * d + np.cos(elev)[:, None] * zhat
    half = 0.5 * leaf.width * maize_outline(s)
    t = np.linspace(-1.0, 1.0, nv + 1)
    lat = half[:, None] * t[None, :]
    lift = leaf.cup * lat**2 / (0.5 * leaf.width)
    verts = mid[:, None, :] + lat[..., None] * lateral + lift[..., None] * normal[:, None, :]
    below = [lf.node_height for lf in plant.leaves if lf.node_height < h]
    segment = min(STEM_SEGMENT_M, 0.5 * (h - max(below, default=0.0)))
    return {"vertices": verts.reshape(-1, 3), "collar": collar, "midrib": mid[MIDRIB_POINT_ROW],
            "stem": collar - segment * zhat}


def triplet_angle_deg(collar, midrib, stem) -> float:
    """Paper 002's leaf angle from a C-M-S triplet: the supplement of the angle MCS."""
    cm, cs = np.asarray(midrib) - collar, np.asarray(stem) - collar
    cos = float(np.dot(cm, cs) / (np.linalg.norm(cm) * np.linalg.norm(cs)))
    return 180.0 - math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def _mesh_area(verts: np.ndarray, faces: np.ndarray) -> float:
    v = verts[faces]
    return float(0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum())


# ---------------------------------------------------------------- drawing plants from a seed

def draw_plant(rng: np.random.Generator, plant_id: int, x: float, y: float, row: int, wind_m_s: float) -> MaizePlant:
    """A seeded V6-V10 plant; leaves are adjusted until they fit (above the ground, clear of the camera
    path and under MAX_PLANT_TOP_Z_M at every wind phase)."""
    n = int(rng.integers(7, 11))
    first, top_node = rng.uniform(0.03, 0.05), rng.uniform(0.30, 0.45)
    gaps = (1 + 1.2 * np.arange(n - 1) / max(n - 2, 1)) * rng.uniform(0.9, 1.1, n - 1)  # internodes lengthen upwards
    heights = first + np.concatenate([[0.0], np.cumsum(gaps)]) * (top_node - first) / gaps.sum()
    r0 = rng.uniform(0.009, 0.013)
    stem_top = top_node + rng.uniform(0.08, 0.14)
    lmax = rng.uniform(0.42, 0.58)
    rank = np.arange(n) / (n - 1)
    lengths = lmax * (0.5 + 0.5 * np.exp(-((rank - 0.7) / 0.4) ** 2)) * rng.uniform(0.95, 1.05, n)
    widths = np.clip(lengths * rng.uniform(0.10, 0.13, n), 0.03, 0.075)
    bottom, top = rng.uniform(50.0, 65.0), rng.uniform(15.0, 28.0)  # lower leaves are flatter
    angles = bottom + (top - bottom) * rank + rng.uniform(-3.0, 3.0, n)
    bends = np.clip(rng.uniform(40.0, 80.0, n) * lengths / 0.5, 20.0, 120.0)
    cups = rng.uniform(0.05, 0.15, n)
    plane = rng.uniform(-30.0, 30.0) + 180.0 * rng.integers(2)  # the ranks lie roughly along the row
    twist = rng.uniform(-5.0, 5.0)
    azimuths = plane + np.arange(n) * (180.0 + twist) + rng.uniform(-8.0, 8.0, n)
    tex_idx = rng.integers(0, N_LEAF_TEXTURES, n)
    flips = rng.random(n) < 0.5
    freqs = rng.uniform(*WIND_FREQ_RANGE_HZ, n)
    phases = rng.uniform(0.0, 2 * np.pi, (n, 3))
    gains = 0.5 + 0.5 * lengths / lengths.max()  # longer leaves sway more
    plant = MaizePlant(plant_id, x, y, r0, 0.55 * r0, stem_top, (), row, int(rng.integers(N_STEM_TEXTURES)))
    leaves = []
    for k in range(n):
        leaf = MaizeLeaf(k, float(heights[k]), float(azimuths[k]), float(angles[k]), float(lengths[k]),
                         float(widths[k]), float(bends[k]), float(cups[k]), int(tex_idx[k]), bool(flips[k]),
                         float(gains[k]), float(freqs[k]), tuple(float(p) for p in phases[k]))
        leaves.append(_fit_leaf(plant, leaf, wind_m_s))
    return replace(plant, leaves=tuple(leaves))


def _fit_leaf(plant: MaizePlant, leaf: MaizeLeaf, wind_m_s: float) -> MaizeLeaf:
    for _ in range(80):
        problem = _leaf_problem(plant, leaf, wind_m_s)
        if problem is None:
            return leaf
        if problem == "low":
            leaf = replace(leaf, bend_deg=leaf.bend_deg * 0.9, leaf_angle_deg=leaf.leaf_angle_deg * 0.98)
        elif problem == "near":  # turn towards the row direction (azimuth 0 or 180 deg)
            along = 180.0 * round(leaf.azimuth_deg / 180.0)
            leaf = replace(leaf, azimuth_deg=along + 0.8 * (leaf.azimuth_deg - along), length=leaf.length * 0.98)
        else:
            leaf = replace(leaf, length=leaf.length * 0.95)
    raise RuntimeError(f"plant {plant.plant_id} leaf {leaf.index}: does not fit ({problem})")


def _leaf_problem(plant: MaizePlant, leaf: MaizeLeaf, wind_m_s: float) -> str | None:
    """'low', 'near' or 'high' at the worst corner of the wind sway, or None."""
    a = leaf.wind_gain * wind_m_s
    for sa in (-1, 0, 1):
        for sz in (-1, 1):
            for sb in (-1, 1):
                v = leaf_geometry(plant, leaf, math.radians(leaf.leaf_angle_deg + sa * a * WIND_ANGLE_DEG_PER_M_S),
                                  math.radians(leaf.azimuth_deg + sz * a * WIND_AZIMUTH_DEG_PER_M_S),
                                  math.radians(leaf.bend_deg + sb * a * WIND_BEND_DEG_PER_M_S))["vertices"]
                if v[:, 2].min() < MIN_LEAF_Z_M:
                    return "low"
                if v[:, 1].min() < CAMERA_CLEARANCE_M:
                    return "near"
                if v[:, 2].max() > MAX_PLANT_TOP_Z_M:
                    return "high"
    return None


# ---------------------------------------------------------------- the scene

class FieldScene(Scene):
    """Plants, soil and sky; ``surfaces`` is the scene at t = 0, ``at_time(t)`` at any instant."""

    def __init__(self, plants, row_offset_m: float = 0.55, wind_m_s: float = 0.0, seed: int = 0,
                 params: dict | None = None, look: str = "main"):
        if looks.check(look) == "second":  # broader, deeper-V blades on the same midribs
            shapes = np.random.default_rng([seed, 2000])
            plants = [replace(p, leaves=tuple(_fit_leaf(p, looks.maize_blade(lf, shapes), wind_m_s)
                                              for lf in p.leaves)) for p in plants]
        self.plants = list(plants)
        if not self.plants:
            raise ValueError("a field scene needs at least one plant")
        ids = [p.plant_id for p in self.plants]
        if len(set(ids)) != len(ids) or not all(1 <= i <= 255 for i in ids):
            raise ValueError("plant ids must be distinct and within 1..255")
        if any(lf.index + L.LEAF_BASE > 254 for p in self.plants for lf in p.leaves):
            raise ValueError("too many leaves for a uint8 label")
        if not 0 <= wind_m_s <= MAX_WIND_M_S:
            raise ValueError(f"wind_m_s must be within 0..{MAX_WIND_M_S}")
        self.row_offset_m = float(row_offset_m)
        self.wind_m_s = float(wind_m_s)
        rng = np.random.default_rng([seed, 1000])
        self._leaf_textures = [maize_leaf_texture(rng) for _ in range(N_LEAF_TEXTURES)]
        stem_textures = [tex.stem_texture(rng, STEM_TEXTURE_SHAPE) for _ in range(N_STEM_TEXTURES)]
        xs = [p.x for p in self.plants]
        x0, x1 = min(xs) - PASS_MARGIN_M, max(xs) + PASS_MARGIN_M
        static = _ground(rng, x0, x1) + [_sky(rng, x0, x1)]
        static += [_stem(p, stem_textures[p.stem_texture_index % N_STEM_TEXTURES]) for p in self.plants]
        self.camera_look = None
        if look == "second":  # hil_sim/looks.py: leaf colours, soil and camera
            restyle = looks.Restyler(seed)
            self._leaf_textures = restyle.leaves(self._leaf_textures)
            restyle.surfaces(static)
            self.camera_look = looks.CameraLook.second(seed)
            params = {**(params or {}), "look": look}
        self._static = static
        self._stems = {q.plant_id: q for q in static if isinstance(q, PlantSurface)}
        self._leaf_faces = grid_faces(MAIZE_LEAF_GRID[0] + 1, MAIZE_LEAF_GRID[1] + 1)
        nu, nv = MAIZE_LEAF_GRID
        uu, vv = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
        self._leaf_uv = {False: np.stack([uu.ravel(), vv.ravel()], -1), True: np.stack([uu.ravel(), 1 - vv.ravel()], -1)}
        base = {"seed": int(seed), "row_offset_m": self.row_offset_m, "wind_m_s": self.wind_m_s}
        super().__init__(self._surfaces_at(0.0), {**base, **(params or {})})

    @classmethod
    def generate(cls, seed: int, n_plants: int = 12, plant_spacing_m: float = 0.2, row_offset_m: float = 0.55,
                 background_row: bool = True, wind_m_s: float = 0.0, first_plant_x_m: float = 0.0,
                 row_spacing_m: float = ROW_SPACING_M, position_jitter_m: float = 0.02,
                 look: str = "main") -> FieldScene:
        """A row of n_plants along x from first_plant_x_m, row_offset_m from the camera path, and (by default) a
        second row row_spacing_m behind it, shifted by half a spacing. Deterministic for the arguments; look
        "second": hil_sim/looks.py's appearance."""
        if n_plants < 1 or 2 * n_plants > 255:
            raise ValueError("n_plants must be within 1..127 (plant ids are uint8)")
        if not 0.05 <= plant_spacing_m <= 2.0:
            raise ValueError("plant_spacing_m must be within 0.05..2 m")
        if row_offset_m < CAMERA_CLEARANCE_M + 0.15:
            raise ValueError(f"row_offset_m must be at least {CAMERA_CLEARANCE_M + 0.15} m (leaves reach ~0.3 m out)")
        jitter = min(position_jitter_m, 0.2 * plant_spacing_m)
        plants = []
        for row in (0, 1) if background_row else (0,):
            y_row = row_offset_m + row * row_spacing_m
            for i in range(n_plants):
                rng = np.random.default_rng([seed, row, i])
                x = first_plant_x_m + (i + 0.5 * row) * plant_spacing_m + rng.uniform(-jitter, jitter)
                y = y_row + rng.uniform(-0.5, 0.5) * jitter
                plants.append(draw_plant(rng, 1 + row * n_plants + i, float(x), float(y), row, wind_m_s))
        params = {"n_plants": int(n_plants), "plant_spacing_m": float(plant_spacing_m),
                  "background_row": bool(background_row), "first_plant_x_m": float(first_plant_x_m),
                  "row_spacing_m": float(row_spacing_m), "position_jitter_m": float(position_jitter_m)}
        return cls(plants, row_offset_m, wind_m_s, seed, params, look)

    @property
    def front_row_x_m(self) -> tuple[float, float]:
        """x of the first and last front-row plant: a pass covering it with the head's ~1.2 m wide view
        sees every plant."""
        xs = [p.x for p in self.plants if p.row == 0] or [p.x for p in self.plants]
        return min(xs), max(xs)

    def at_time(self, t_s: float) -> list[Surface]:
        """The surfaces at t_s (same order and topology as ``surfaces``): pass them to render(surfaces=...)."""
        if self.wind_m_s == 0.0:
            return list(self.surfaces)
        return self._surfaces_at(float(t_s))

    def _surfaces_at(self, t_s: float) -> list[Surface]:
        out = list(self._static)
        for p in self.plants:
            for lf in p.leaves:
                g = leaf_geometry(p, lf, *leaf_state(lf, t_s, self.wind_m_s))
                out.append(PlantSurface(
                    f"plant_{p.plant_id:03d}_leaf_{lf.index:02d}", g["vertices"], self._leaf_faces,
                    self._leaf_uv[lf.flip_v], L.leaf(lf.index), self._leaf_textures[lf.texture_index % N_LEAF_TEXTURES],
                    rotates=False, grid=(MAIZE_LEAF_GRID[0] + 1, MAIZE_LEAF_GRID[1] + 1), plant_id=p.plant_id))
        return out

    def truth(self, t_s: float = 0.0) -> dict:
        """Per plant at t_s: position, height, width, hull volume, surface area, stem diameter, leaf count and
        area; per leaf its instantaneous leaf angle, node height, area and the C-M-S triplet (3D points, paper
        002's annotation). JSON-serialisable."""
        plants = [self._plant_truth(p, t_s) for p in self.plants]
        return {"scene": "field", "time_s": float(t_s), "wind_m_s": self.wind_m_s, "row_offset_m": self.row_offset_m,
                "labels": "soil 3, stem 4, leaf 10 + index from the bottom; plant_ids image: 0 none, plant_id",
                "stem_diameter_band_m": list(STEM_DIAMETER_BAND_M), "plants": plants, "params": self.params}

    def pair_truth(self, t_s: float, travel_m: float, half_width_m: float = PAIR_TRUTH_HALF_WIDTH_M) -> dict:
        """What the simulator records with one stereo pair: the instant, the rig's true travel (the head is
        ``world_from_left`` moved by (travel_m, 0, 0)) and the truth at that instant of the front-row plants
        within half_width_m of the head along x (the leaves sway, so their angles differ from pair to pair)."""
        near = [p for p in self.plants if p.row == 0 and abs(p.x - travel_m) <= half_width_m]
        return {"scene": "field", "time_s": float(t_s), "travel_m": float(travel_m),
                "stem_diameter_band_m": list(STEM_DIAMETER_BAND_M),
                "plants": [self._plant_truth(p, t_s) for p in near]}

    def _plant_truth(self, p: MaizePlant, t_s: float) -> dict:
        stem = self._stems[p.plant_id]
        leaves, verts = [], [stem.vertices]
        for lf in p.leaves:
            angle, az, bend = leaf_state(lf, t_s, self.wind_m_s)
            g = leaf_geometry(p, lf, angle, az, bend)
            verts.append(g["vertices"])
            leaves.append({
                "label": L.leaf(lf.index), "index": lf.index, "leaf_angle_deg": math.degrees(angle),
                "node_height": float(g["collar"][2]), "area": _mesh_area(g["vertices"], self._leaf_faces),
                "length": lf.length, "width": lf.width, "azimuth_deg": math.degrees(az),
                "bend_deg": math.degrees(bend),
                "collar": g["collar"].tolist(), "midrib": g["midrib"].tolist(), "stem": g["stem"].tolist()})
        v = np.concatenate(verts)
        leaf_area = sum(lf["area"] for lf in leaves)
        lo, hi = STEM_DIAMETER_BAND_M
        return {
            "plant_id": p.plant_id, "row": "front" if p.row == 0 else "background", "position": [p.x, p.y],
            "plant_height": float(v[:, 2].max()), "plant_width": float(np.ptp(v[:, 1])),
            "convex_hull_volume": float(ConvexHull(v).volume),
            "surface_area": _mesh_area(stem.vertices, stem.faces) + leaf_area,
            "stem_diameter": float(2 * p.stem_radius(0.5 * (lo + hi))),
            "leaf_count": len(leaves), "leaf_area": leaf_area, "leaves": leaves}


def _ground(rng: np.random.Generator, x0: float, x1: float) -> list[Surface]:
    """Flat soil at z = 0 in square tiles, each with a pooled texture in one of 8 orientations (no visible
    repeat along the epipolar lines, whose disparities are shorter than a tile)."""
    textures = [tex.soil_texture(rng, SOIL_TEXTURE_SHAPE) for _ in range(N_SOIL_TEXTURES)]
    xs = np.linspace(x0, x1, math.ceil((x1 - x0) / GROUND_TILE_M) + 1)  # edges: the ground meets the sky plane
    ys = np.linspace(GROUND_NEAR_Y_M, FAR_Y_M, math.ceil((FAR_Y_M - GROUND_NEAR_Y_M) / GROUND_TILE_M) + 1)
    gx, gy = np.meshgrid(xs[:-1], ys[:-1], indexing="ij")
    gx, gy = gx.ravel(), gy.ravel()
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    which = rng.integers(0, N_SOIL_TEXTURES, len(gx))
    orient = rng.integers(0, 8, len(gx))
    out = []
    for k, texture in enumerate(textures):
        sel = np.flatnonzero(which == k)
        if not len(sel):
            continue
        v = np.zeros((len(sel), 4, 3))
        v[..., 0] = gx[sel, None] + (xs[1] - xs[0]) * corners[:, 0]
        v[..., 1] = gy[sel, None] + (ys[1] - ys[0]) * corners[:, 1]
        uv = np.broadcast_to(corners, (len(sel), 4, 2)).copy()
        o = orient[sel]
        uv[o >= 4] = uv[o >= 4][..., ::-1]  # transpose
        for r in range(3):  # then 0-3 quarter turns
            turn = (o % 4) > r
            uv[turn] = np.stack([1 - uv[turn][..., 1], uv[turn][..., 0]], -1)
        faces = (np.arange(len(sel))[:, None, None] * 4 + np.array([[0, 1, 2], [0, 2, 3]])).reshape(-1, 3)
        out.append(Surface(f"soil_{k}", v.reshape(-1, 3), faces, uv.reshape(-1, 2), L.SOIL, texture, rotates=False))
    return out


def _sky(rng: np.random.Generator, x0: float, x1: float) -> Surface:
    """A plain vertical plane at FAR_Y_M: the sky and anything far behind the rows."""
    x, z = np.meshgrid([x0, x1], [0.0, SKY_TOP_Z_M])
    verts = np.stack([x.ravel(), np.full(4, FAR_Y_M), z.ravel()], -1)
    uv = np.stack([(x.ravel() - x0) / (x1 - x0), z.ravel() / SKY_TOP_Z_M], -1)
    return Surface("sky", verts, grid_faces(2, 2), uv, L.BACKGROUND, tex.plain_texture(SKY_RGB, rng), rotates=False)


def _stem(p: MaizePlant, texture: np.ndarray) -> PlantSurface:
    """Tapering stem from the ground to the whorl, closed by a short cone."""
    zs = np.linspace(0.0, p.stem_top_z - 0.01, 30)
    prof = np.concatenate([np.stack([p.stem_radius(zs), zs], -1), [[0.0, p.stem_top_z]]])
    v, f, uv = revolve(prof, STEM_SEGMENTS)
    v = v + [p.x, p.y, 0.0]
    return PlantSurface(f"plant_{p.plant_id:03d}_stem", v, f, uv, L.STEM, texture, rotates=False, plant_id=p.plant_id)
