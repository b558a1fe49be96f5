"""Paper 003's scene: a potted rape seedling on the conveyor, seen by two parallel top-view cameras.

``build(sim)`` (``[sim] scene = "seedling"``) gives the scene and its rig. The
world frame: origin on the conveyor belt under the pot's axis, z up, metres;
the cameras look straight down with parallel optical axes, their image planes
level, the baseline along world x (paper 003, Fig. 1).

The rig follows paper 003: 2452 x 2056 pixels, an 8 mm lens on 3.45 um pixels
(Stingray F-504), 0.2188 mm per pixel at the pot rim (so the rim is 0.507 m
below the lenses and the view 537 x 450 mm there). The baseline is not given;
ours is 50 mm. The light is the two constant LED lamps: the LED bank is lit
for the whole exposure ([trigger] strobe_width_us covers it), no strobe timing.

The seedling (about 30 days after sowing): a short hypocotyl, 3 to 6 true
leaves on petioles in a 137.5 deg spiral, older leaves lower, flatter and
larger; each blade is a flat outline of the plant's shape class (paper 003's
mosaic, semi-mosaic and round leaves: deep, shallow and no sinuses, all with
small marginal teeth; some leaves carry insect holes), bent along the midrib,
rolled and cupped across it, and leaves may overlap seen from above. The pot is
paper 003's 23.5 cm plastic pot with soil 2 cm below the rim.

Truth (``truth()``), from the meshes the renderer casts rays at:
- ``plant_height``: paper 003, "vertical distance from the edge of a plastic pot
  to the tip of longest leaf": the highest point of the plant (leaves and
  petioles) minus the rim's top, in z.
- ``leaf_area``: one-sided area of all blades (petioles excluded), the sum of
  the 3D triangle areas.
- per leaf: its area, its shape class, and the 19 shape traits of its flat
  outline (the blade as cut off and laid flat, as the agronomists judged the
  leaves; analysis measures the visible blade projected onto its fitted plane,
  which equals the flat outline for a flat, unoccluded leaf), worked out on the
  generator's polygon by hil_sim.blade_traits.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from matplotlib.path import Path as MplPath
from scipy.spatial import Delaunay, cKDTree

from hil_sim import textures as tex
from hil_sim.optics import RIGHT_ROTVEC_DEG, SimStereoRig, camera_matrix
from hil_sim.scene import Scene, Surface, disc_surface, grid_faces, revolve
from protocol import labels as L
from protocol.shape_traits import CLASSES

# ---------------------------------------------------------------- rig (paper 003)
SENSOR_SIZE = (2452, 2056)
PIXEL_PITCH_M = 3.45e-6
FOCAL_LENGTH_M = 0.008
FOCAL_PX = FOCAL_LENGTH_M / PIXEL_PITCH_M  # 2318.8 px
RESOLUTION_AT_RIM_M = 0.2188e-3  # paper 003: 0.2188 mm per pixel
BASELINE_M = 0.05  # not given by the paper
LEFT_D = (-0.04, 0.008, 0.0003, -0.0002, 0.0)
RIGHT_D = (-0.042, 0.009, -0.0002, 0.0003, 0.0)
LEFT_PP_OFFSET = (4.1, -3.2)  # principal point off the sensor centre (px at full size)
RIGHT_PP_OFFSET = (-2.7, 5.3)

# ---------------------------------------------------------------- pot and belt (m)
POT_TOP_RADIUS = 0.1175  # paper 003: 23.5 cm pots
POT_BOTTOM_RADIUS = 0.09
POT_HEIGHT = 0.19  # ~6 L of soil below the rim, as paper 003's pots hold
RIM_WIDTH = 0.008  # the flat rolled lip
SOIL_BELOW_RIM = 0.02
RIM_Z = POT_HEIGHT
SOIL_Z = POT_HEIGHT - SOIL_BELOW_RIM
CAMERA_Z = RIM_Z + RESOLUTION_AT_RIM_M * FOCAL_PX  # 0.697 m above the belt
BELT_HALF = (0.6, 0.45)

# ---------------------------------------------------------------- plant
HYPOCOTYL_RANGE = (0.008, 0.02)
STEM_RADIUS = 0.002
PETIOLE_WIDTH_RANGE = (0.0016, 0.0024)
LEAF_SPACING = 0.0012  # mesh point spacing inside a blade
OUTLINE_POINTS = 500  # per side of a blade
CLEARANCE = 0.003  # leaf-leaf, leaf-rim and leaf-soil distance kept
MIN_NECK_HALF_WIDTH = 0.0032  # blade half-width kept at the deepest sinus (an opening of 4.5 mm keeps it)
SHAPE_CLASSES = CLASSES  # paper 003's (protocol.shape_traits)

# Per class: length / width, sinuses per side, sinus depth (share of the local half-width), widest point.
CLASS_PARAMS = {
    "mosaic": {"aspect": (1.35, 2.1), "sinuses": (2, 4), "depth": (0.38, 0.85), "power": (1.1, 1.6)},
    "semi_mosaic": {"aspect": (1.15, 1.7), "sinuses": (1, 3), "depth": (0.14, 0.45), "power": (1.0, 1.5)},
    "round": {"aspect": (0.95, 1.35), "sinuses": (0, 1), "depth": (0.0, 0.16), "power": (0.9, 1.3)},
}


def seedling_rig(width: int = SENSOR_SIZE[0], height: int = SENSOR_SIZE[1]) -> SimStereoRig:
    """Paper 003's two parallel top-view cameras (scaled K for other image sizes, same field of view)."""
    w0, h0 = SENSOR_SIZE
    Kl = camera_matrix(FOCAL_PX, FOCAL_PX, (w0 - 1) / 2 + LEFT_PP_OFFSET[0], (h0 - 1) / 2 + LEFT_PP_OFFSET[1])
    Kr = camera_matrix(FOCAL_PX * 1.0012, FOCAL_PX * 1.0012, (w0 - 1) / 2 + RIGHT_PP_OFFSET[0],
                       (h0 - 1) / 2 + RIGHT_PP_OFFSET[1])
    wfl = np.eye(4)
    wfl[:3, :3] = np.column_stack([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # looking down, x = world x
    wfl[:3, 3] = [-BASELINE_M / 2, 0.0, CAMERA_Z]
    R, _ = cv2.Rodrigues(np.deg2rad(np.array(RIGHT_ROTVEC_DEG)))
    T = -R @ np.array([BASELINE_M, 0.0, 0.0])
    rig = SimStereoRig(SENSOR_SIZE, Kl, LEFT_D, Kr, RIGHT_D, R, T, wfl)
    return rig.scaled(width, height) if (width, height) != SENSOR_SIZE else rig


# ---------------------------------------------------------------- blade outlines

def blade_outline(rng: np.random.Generator, shape_class: str, length: float, holes: bool = True,
                  look: str = "main") -> dict:
    """A flat blade of the class: x along the midrib from the base (0) to the tip (length), y across.

    Returns ``outer`` (N, 2), ``holes`` (list of (M, 2)), ``width`` and the drawn parameters.
    The half-width is a rounded profile sin(pi s^a)^q (widest beyond the middle for a > 1,
    obovate as rape leaves are), cut by Gaussian sinuses on each side (lyrate lobing) and
    ruffled by small teeth (look "second": coarse teeth, hil_sim/looks.py, from the same draws).
    """
    if shape_class not in CLASS_PARAMS:
        raise ValueError(f"unknown leaf shape class '{shape_class}' (known: {', '.join(SHAPE_CLASSES)})")
    c = CLASS_PARAMS[shape_class]
    aspect = rng.uniform(*c["aspect"])
    width = length / aspect
    a = rng.uniform(*c["power"])
    q = rng.uniform(0.45, 0.75)
    s = 0.5 * (1 - np.cos(np.linspace(0.0, np.pi, OUTLINE_POINTS)))  # denser at base and tip
    base = np.sin(np.pi * s**a) ** q
    base /= base.max()
    n_sin = int(rng.integers(c["sinuses"][0], c["sinuses"][1] + 1))
    centres = np.sort(rng.uniform(0.15, 0.72, n_sin)) if n_sin else np.zeros(0)
    if n_sin > 1:  # spread them out along the lower blade
        centres = np.linspace(0.15, 0.15 + 0.14 * n_sin, n_sin) + rng.uniform(-0.03, 0.03, n_sin)
    depths = rng.uniform(*c["depth"], n_sin)
    widths_s = rng.uniform(0.025, 0.06, n_sin)
    n_teeth = int(rng.integers(14, 30))
    tooth_amp = rng.uniform(0.006, 0.02)
    if look == "second":
        from hil_sim.looks import seedling_teeth

        n_teeth, tooth_amp = seedling_teeth(n_teeth, tooth_amp)
    sides = []
    for side in (1, -1):
        cut = np.ones_like(s)
        for cs, d, ws in zip(centres + rng.uniform(-0.02, 0.02, n_sin), depths * rng.uniform(0.85, 1.15, n_sin),
                             widths_s):
            cut -= min(d, 0.92) * np.exp(-(((s - cs) / ws) ** 2))
        phase = rng.uniform(0, 1)
        teeth = 1 + tooth_amp * (2 * np.abs(((s * n_teeth + phase) % 1.0) - 0.5) - 0.5)
        half = 0.5 * width * base * teeth
        floor = np.minimum(MIN_NECK_HALF_WIDTH, half)  # never cut deeper than the neck (nor widen the taper)
        half = np.maximum(half * cut, floor)
        sides.append(half * side)
    right = np.column_stack([s * length, sides[0]])
    left = np.column_stack([s * length, sides[1]])[::-1]
    outer = np.concatenate([right[:-1], left[:-1]])  # base and tip once each (half-width 0 there)
    hole_list = []
    if holes and rng.random() < 0.3:
        for _ in range(int(rng.integers(1, 3))):
            for _try in range(20):
                r = rng.uniform(0.0008, 0.0025)
                hs = rng.uniform(0.3, 0.8)
                half_at = np.interp(hs, s, np.minimum(np.abs(sides[0]), np.abs(sides[1])))
                room = half_at - r - 0.002
                if room <= 0:
                    continue
                hy = rng.uniform(-room, room)
                centre = np.array([hs * length, hy])
                if all(np.linalg.norm(centre - h.mean(axis=0)) > 2.5 * r + 0.004 for h in hole_list):
                    t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
                    hole_list.append(centre + r * np.column_stack([np.cos(t), np.sin(t)]))
                    break
    return {"outer": outer, "holes": hole_list, "width": float(2 * max(np.abs(sides[0]).max(), np.abs(sides[1]).max())),
            "length": float(length), "params": {"aspect": aspect, "power": a, "bluntness": q, "sinuses": n_sin,
                                                "sinus_depths": depths.tolist(), "teeth": n_teeth}}


def flat_blade_mesh(outer: np.ndarray, holes: list, spacing: float = LEAF_SPACING) -> tuple[np.ndarray, np.ndarray]:
    """Triangles covering the blade: the outline and hole points plus a lattice inside, Delaunay,
    triangles outside the blade or in a hole dropped. Outline points are denser than the lattice,
    so the triangulation follows every sinus."""
    boundary = [outer] + list(holes)
    edge = np.concatenate([_resample(b, spacing / 2) for b in boundary])
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
    ys = np.arange(lo[1] + spacing / 2, hi[1], spacing * math.sqrt(3) / 2)
    gx, gy = np.meshgrid(xs, ys)
    gx = gx + (np.arange(len(ys))[:, None] % 2) * spacing / 2  # hexagonal lattice
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    inside = MplPath(outer).contains_points(grid)
    for h in holes:
        inside &= ~MplPath(h).contains_points(grid)
    grid = grid[inside]
    if len(grid):
        d, _ = cKDTree(edge).query(grid)
        grid = grid[d > 0.45 * spacing]
    pts = np.concatenate([edge, grid])
    tri = Delaunay(pts).simplices
    cent = pts[tri].mean(axis=1)
    keep = MplPath(outer).contains_points(cent)
    for h in holes:
        keep &= ~MplPath(h).contains_points(cent)
    tri = tri[keep]
    used, inv = np.unique(tri, return_inverse=True)
    return pts[used], inv.reshape(-1, 3)


def _resample(p: np.ndarray, step: float) -> np.ndarray:
    """The closed polyline's vertices plus points no farther apart than step."""
    q = np.roll(p, -1, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(q - p, axis=1) / step).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    i = np.repeat(np.arange(len(p)), n)
    return p[i] + t[:, None] * (q[i] - p[i])


# ---------------------------------------------------------------- 3D placement

def midrib_frame(arc: np.ndarray, attach, azimuth: float, inclination: float, bend_per_m: float):
    """Points, tangent angles of a midrib leaving ``attach`` at ``azimuth``, rising at ``inclination``
    and bending down by ``bend_per_m`` radians per metre of arc (exact arcs)."""
    a = inclination - bend_per_m * arc
    if abs(bend_per_m) < 1e-9:
        hor, up = arc * math.cos(inclination), arc * math.sin(inclination)
    else:
        hor = (math.sin(inclination) - np.sin(a)) / bend_per_m
        up = (np.cos(a) - math.cos(inclination)) / bend_per_m
    d = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    pts = np.asarray(attach, float) + hor[:, None] * d + up[:, None] * np.array([0.0, 0.0, 1.0])
    return pts, a


def place(flat: np.ndarray, offset: float, attach, azimuth: float, inclination: float, bend_per_m: float,
          roll: float, cup: float, half_width: float) -> np.ndarray:
    """3D points of flat (x along the midrib from the blade base, y across) on the bent, rolled midrib.

    The midrib arc at blade point x is offset + x (the petiole comes first). Across, y runs along the
    horizontal lateral direction turned by ``roll`` about the midrib, lifted along the local normal by
    cup * y^2 / half_width (cupped up for cup > 0).
    """
    arc = offset + flat[:, 0]
    mid, a = midrib_frame(arc, attach, azimuth, inclination, bend_per_m)
    d = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    e = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])
    normal = -np.sin(a)[:, None] * d + np.cos(a)[:, None] * np.array([0.0, 0.0, 1.0])
    lateral = math.cos(roll) * e + math.sin(roll) * normal
    up = -math.sin(roll) * e[None, :] + math.cos(roll) * normal
    y = flat[:, 1:2]
    return mid + y * lateral + (cup * y**2 / half_width) * up


# ---------------------------------------------------------------- the scene

class SeedlingScene(Scene):
    """One pot on the conveyor under the cameras, with a seedling drawn from the seed."""

    def __init__(self, surfaces, params, leaves, plant):
        super().__init__(surfaces, params)
        self.leaves = leaves  # per leaf: class, flat outline, 3D mesh, ...
        self.plant = plant

    @classmethod
    def generate(cls, seed: int, n_leaves: int | None = None, shape_class: str | None = None,
                 look: str = "main") -> SeedlingScene:
        """Deterministic for (seed, n_leaves, shape_class, look); None draws them from the seed. look "second":
        hil_sim/looks.py's blade margins, leaf colours, soil and camera."""
        from hil_sim import looks

        second = looks.check(look) == "second"
        rng = np.random.default_rng([seed, 3003])
        n = int(rng.integers(3, 7)) if n_leaves is None else int(n_leaves)
        if not 1 <= n <= 12:
            raise ValueError("n_leaves must be within 1..12")
        cls_name = SHAPE_CLASSES[int(rng.integers(3))] if shape_class in (None, "any") else shape_class
        if cls_name not in SHAPE_CLASSES:
            raise ValueError(f"unknown leaf shape class '{cls_name}' (known: any, {', '.join(SHAPE_CLASSES)})")
        tex_rng = np.random.default_rng([seed, 3004])
        hypocotyl = rng.uniform(*HYPOCOTYL_RANGE)
        top_z = SOIL_Z + hypocotyl
        az0 = rng.uniform(0, 2 * np.pi)
        rank = np.arange(n) / max(n - 1, 1)  # 0 oldest .. 1 youngest
        lengths = rng.uniform(0.055, 0.085) * (1.0 - 0.45 * rank) * rng.uniform(0.9, 1.1, n)
        petioles = lengths * rng.uniform(0.35, 0.7, n)
        inclinations = np.radians(rng.uniform(14, 30, n) + 28 * rank)
        bends = np.radians(rng.uniform(20, 55, n) * (1 - 0.4 * rank))  # total over the leaf
        rolls = np.radians(rng.uniform(-12, 12, n))
        cups = rng.uniform(-0.06, 0.14, n)
        azimuths = az0 + np.radians(137.5) * np.arange(n) + np.radians(rng.uniform(-10, 10, n))
        leaves = []
        for k in range(n):
            blade = blade_outline(rng, cls_name, float(lengths[k]), look=look)
            flat, faces = flat_blade_mesh(blade["outer"], blade["holes"])
            leaf = {"index": k, "class": cls_name, "blade": blade, "flat": flat, "faces": faces,
                    "petiole": float(petioles[k]), "petiole_width": float(rng.uniform(*PETIOLE_WIDTH_RANGE)),
                    "attach": np.array([0.0, 0.0, top_z + 0.0015 * k]), "azimuth": float(azimuths[k]),
                    "inclination": float(inclinations[k]), "bend": float(bends[k]), "roll": float(rolls[k]),
                    "cup": float(cups[k]), "texture": tex.leaf_texture(tex_rng)}
            _fit(leaf, leaves)
            leaves.append(leaf)
        stem_texture = tex.stem_texture(tex_rng)
        surfaces = []
        for leaf in leaves:
            surfaces.append(_blade_surface(leaf))
            surfaces.append(_petiole_surface(leaf, stem_texture))
        prof = np.array([[STEM_RADIUS, SOIL_Z - 0.003], [STEM_RADIUS, top_z + 0.0015 * (n - 1)],
                         [0.0, top_z + 0.0015 * (n - 1) + 0.002]])
        v, f, uv = revolve(prof, 24)
        surfaces.append(Surface("hypocotyl", v, f, uv, L.STEM, stem_texture))
        surfaces += _pot_and_belt(tex_rng)
        params = {"seed": int(seed), "n_leaves": n, "shape_class": cls_name, "hypocotyl": float(hypocotyl),
                  "camera_z": CAMERA_Z, "rim_z": RIM_Z, "soil_z": SOIL_Z, "baseline": BASELINE_M}
        if not second:
            return cls(surfaces, params, leaves, {"top_z": top_z})
        out = cls(looks.Restyler(seed).surfaces(surfaces), {**params, "look": look}, leaves, {"top_z": top_z})
        out.camera_look = looks.CameraLook.second(seed)
        return out

    def truth(self) -> dict:
        """Plant and per-leaf truth (module docstring), JSON-serialisable."""
        from hil_sim.blade_traits import blade_shape_traits, polygon_area

        plant_pts = np.concatenate([s.vertices for s in self.surfaces if L.is_plant(s.label)])
        leaves = []
        for leaf, surf in zip(self.leaves, [s for s in self.surfaces if L.is_leaf(s.label)]):
            area, _ = surf.triangle_areas_normals()
            blade = leaf["blade"]
            leaves.append({"label": L.leaf(leaf["index"]), "index": leaf["index"], "shape_class": leaf["class"],
                           "leaf_area": float(area.sum()),
                           "flat_area": polygon_area(blade["outer"]) - sum(polygon_area(h) for h in blade["holes"]),
                           "length": leaf["blade"]["length"], "width": leaf["blade"]["width"],
                           "petiole_length": leaf["petiole"], "top_z": float(surf.vertices[:, 2].max()),
                           "shape": blade_shape_traits(blade["outer"], blade["holes"])})
        return {
            "scene": "seedling",
            "plant_height": float(plant_pts[:, 2].max() - RIM_Z),
            "leaf_area": float(sum(lf["leaf_area"] for lf in leaves)),
            "leaf_count": len(leaves),
            "shape_class": self.params["shape_class"],
            "rim_z": RIM_Z, "soil_z": SOIL_Z,
            "labels": "pot 2, soil 3, stem and petioles 4, leaf 10 + index (0 the oldest)",
            "leaves": leaves,
            "params": self.params,
        }


def _leaf_points(leaf: dict, flat: np.ndarray | None = None, petiole: bool = False) -> np.ndarray:
    flat = leaf["flat"] if flat is None else flat
    if petiole:  # the blade and the petiole's midline
        flat = np.concatenate([flat, np.column_stack([np.linspace(-leaf["petiole"], 0.0, 40), np.zeros(40)])])
    total = leaf["petiole"] + leaf["blade"]["length"]
    return place(flat, leaf["petiole"], leaf["attach"], leaf["azimuth"], leaf["inclination"],
                 leaf["bend"] / total, leaf["roll"], leaf["cup"], 0.5 * leaf["blade"]["width"])


def _problem(pts: np.ndarray, others: list) -> str | None:
    r = np.hypot(pts[:, 0], pts[:, 1])
    inner = POT_TOP_RADIUS - RIM_WIDTH
    if np.any((r > inner - 0.004) & (pts[:, 2] < RIM_Z + CLEARANCE)):
        return "rim"
    if np.any(pts[:, 2] < SOIL_Z + CLEARANCE):
        return "soil"
    if np.any(r > 0.2):
        return "wide"
    for other in others:
        op = _leaf_points(other, petiole=True)
        tree = cKDTree(op[:, :2])
        d, j = tree.query(pts[:, :2], distance_upper_bound=0.0015)
        hit = np.isfinite(d)
        if not hit.any():
            continue
        dz = pts[hit, 2] - op[j[hit], 2]
        if dz.min() < CLEARANCE:  # a younger leaf passes over an older one, never through or under it
            return "overlap"
    return None


def _fit(leaf: dict, others: list) -> None:
    """Adjust the leaf until it clears the rim, the soil and the older leaves (raise if it cannot)."""
    for _ in range(120):
        problem = _problem(_leaf_points(leaf, petiole=True), others)
        if problem is None:
            return
        if problem in ("rim", "soil"):
            leaf["bend"] *= 0.85
            leaf["inclination"] = min(math.radians(75), leaf["inclination"] + math.radians(2))
        elif problem == "wide":
            leaf["petiole"] *= 0.9
        else:
            leaf["inclination"] = min(math.radians(75), leaf["inclination"] + math.radians(3))
            leaf["bend"] *= 0.9
            leaf["attach"] = leaf["attach"] + [0.0, 0.0, 0.001]
    raise RuntimeError(f"leaf {leaf['index']}: does not fit ({problem})")


def _blade_surface(leaf: dict) -> Surface:
    flat = leaf["flat"]
    verts = _leaf_points(leaf)
    lo = flat.min(axis=0)
    span = flat.max(axis=0) - lo
    uv = np.column_stack([(flat[:, 0] - lo[0]) / span[0], (flat[:, 1] - lo[1]) / span[1]])
    return Surface(f"leaf_{leaf['index']:02d}", verts, leaf["faces"], uv, L.leaf(leaf["index"]), leaf["texture"])


def _petiole_surface(leaf: dict, texture: np.ndarray) -> Surface:
    """A narrow ribbon along the midrib from the stem to the blade base (slightly into it)."""
    nu = 24
    x = np.linspace(-leaf["petiole"], 0.002, nu + 1)  # flat x < 0: before the blade base
    w = leaf["petiole_width"] / 2
    flat = np.stack(np.meshgrid(x, [-w, 0.0, w], indexing="ij"), -1).reshape(-1, 2)
    total = leaf["petiole"] + leaf["blade"]["length"]
    verts = place(flat, leaf["petiole"], leaf["attach"], leaf["azimuth"], leaf["inclination"],
                  leaf["bend"] / total, leaf["roll"], 0.0, 1.0)
    verts[:, 2] -= 0.0004  # just under the blade where they meet
    uu, vv = np.meshgrid(np.linspace(0, 1, nu + 1), [0.0, 0.5, 1.0], indexing="ij")
    return Surface(f"petiole_{leaf['index']:02d}", verts, grid_faces(nu + 1, 3),
                   np.column_stack([vv.ravel(), uu.ravel()]), L.STEM, texture)


def _pot_and_belt(rng: np.random.Generator) -> list[Surface]:
    inner = POT_TOP_RADIUS - RIM_WIDTH
    soil_r = inner - (RIM_Z - SOIL_Z) * (POT_TOP_RADIUS - POT_BOTTOM_RADIUS) / POT_HEIGHT
    pot_tex = np.clip(tex.speckle_texture(rng, (256, 1024), grey=0.30, contrast=0.35) * [0.9, 0.95, 1.05], 0, 1)
    prof = np.array([[POT_BOTTOM_RADIUS, 0.0], [POT_TOP_RADIUS, RIM_Z], [inner, RIM_Z],
                     [soil_r, SOIL_Z - 0.002]])  # outer wall, lip, inner wall to below the soil
    v, f, uv = revolve(prof, 240)
    out = [Surface("pot", v, f, uv, L.POT, pot_tex.astype(np.float32))]
    out.append(disc_surface("soil", [0.0, 0.0, SOIL_Z], [0.0, 0.0, 1.0], soil_r, L.SOIL,
                            tex.soil_texture(rng, (512, 512)), rings=40, n_seg=240))
    hx, hy = BELT_HALF
    x, y = np.meshgrid(np.linspace(-hx, hx, 3), np.linspace(-hy, hy, 3))
    belt_tex = tex.speckle_texture(rng, (512, 512), grey=0.22, contrast=0.3)
    out.append(Surface("conveyor", np.stack([x.ravel(), y.ravel(), np.zeros(9)], -1), grid_faces(3, 3),
                       np.stack([(x.ravel() + hx) / (2 * hx), (y.ravel() + hy) / (2 * hy)], -1),
                       L.BACKGROUND, belt_tex))
    return out


def build(sim: dict):
    """``[sim] scene = "seedling"``: the pot under paper 003's rig (hil_sim/scenes.py)."""
    from hil_sim.scenes import SimSetup

    scene = SeedlingScene.generate(sim["seed"], n_leaves=min(int(sim["n_leaves"]), 12),
                                   shape_class=sim.get("leaf_shape", "any"), look=sim.get("look", "main"))
    return SimSetup(scene, seedling_rig(sim["width"], sim["height"]))
