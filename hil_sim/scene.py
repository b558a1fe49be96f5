"""The simulated scene: textured triangle meshes with labels, and a seeded potted plant on a turntable.

Truth is computed from the very meshes the renderer casts rays against, so a
trait measured from the rendered images can be compared with an exact answer.
Coordinates are the turntable frame (docs/architecture.md): origin at the
centre of the turntable top, z up, metres; surfaces with ``rotates=False``
(the backdrop) are given in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from protocol import labels as L
from hil_sim import textures as tex

# Fixed scene geometry (m).
TURNTABLE_RADIUS = 0.15
TURNTABLE_THICKNESS = 0.03
POT_HEIGHT = 0.12
POT_TOP_RADIUS = 0.07
POT_BOTTOM_RADIUS = 0.05
POT_WALL = 0.006
SOIL_BELOW_RIM = 0.01
SOIL_Z = POT_HEIGHT - SOIL_BELOW_RIM  # the stem base
STEM_RADIUS = 0.004
BACKDROP_Y = 0.5  # backdrop plane y = 0.5, behind the axis as seen from the cameras (they sit at y < 0)
BACKDROP_HALF_SIZE = 1.5

# Limits every generated plant keeps (checked, not hoped for).
MAX_PLANT_TOP_Z = 0.45  # the cameras frame z in [0, 0.45] m
MAX_PLANT_RADIUS = 0.2
MIN_LEAF_GAP = 0.025  # vertical distance between consecutive attachments
LEAF_CLEARANCE = 0.002  # extra distance between leaves (and leaf-pot) beyond the mesh resolution

# Ranges the seed draws from.
STEM_LENGTH_RANGE = (0.24, 0.27)
LEAF_LENGTH_RANGE = (0.10, 0.18)
LEAF_WIDTH_RANGE = (0.04, 0.07)
LEAF_INCLINATION_RANGE_DEG = (20.0, 55.0)
LEAF_BEND_RANGE_DEG = (8.0, 30.0)
LEAF_CUP_RANGE = (0.06, 0.16)
PHYLLOTAXIS_DEG = 137.5
LEAF_GRID = (48, 16)  # cells along the midrib, across

PLANT_PARAMS = (
    "stem_length", "phyllotaxis_deg", "azimuth0_deg", "attach_heights", "leaf_length", "leaf_width",
    "leaf_inclination_deg", "leaf_bend_deg", "leaf_cup",
)
PER_LEAF_PARAMS = ("attach_heights", "leaf_length", "leaf_width", "leaf_inclination_deg", "leaf_bend_deg", "leaf_cup")


@dataclass
class Surface:
    """One textured mesh with one label.

    ``grid = (rows, cols)`` marks a leaf mesh laid out row-major with rows along
    the midrib (row 0 at the base) and the midrib in the middle column; truth
    uses it for leaf length and width.
    """

    name: str
    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (M, 3) int
    uv: np.ndarray  # (N, 2): u -> texture columns, v -> rows, both in [0, 1]
    label: int
    texture: np.ndarray  # HxWx3 float32 albedo in [0, 1], sampled bilinearly
    rotates: bool = True
    grid: tuple[int, int] | None = None

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        self.uv = np.ascontiguousarray(self.uv, dtype=np.float64)
        self.texture = np.ascontiguousarray(self.texture, dtype=np.float32)
        n = len(self.vertices)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"{self.name}: vertices must be Nx3")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or self.faces.min() < 0 or self.faces.max() >= n:
            raise ValueError(f"{self.name}: faces must be Mx3 indices into the vertices")
        if self.uv.shape != (n, 2):
            raise ValueError(f"{self.name}: uv must be Nx2, one per vertex")
        if self.texture.ndim != 3 or self.texture.shape[2] != 3:
            raise ValueError(f"{self.name}: texture must be HxWx3")
        if not 0 <= self.label <= 254:
            raise ValueError(f"{self.name}: label {self.label} does not fit a uint8 label image")
        if self.grid is not None and self.grid[0] * self.grid[1] != n:
            raise ValueError(f"{self.name}: grid {self.grid} does not match {n} vertices")

    def triangle_areas_normals(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-face area (m2) and unit normal (zero for degenerate faces)."""
        v = self.vertices[self.faces]
        cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        norm = np.linalg.norm(cross, axis=1)
        normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
        return 0.5 * norm, normals

    def max_edge(self) -> float:
        v = self.vertices[self.faces]
        return float(max(np.linalg.norm(v[:, i] - v[:, (i + 1) % 3], axis=1).max() for i in range(3)))


# ---------------------------------------------------------------- mesh helpers

def grid_faces(rows: int, cols: int) -> np.ndarray:
    """Two triangles per cell of a row-major vertex grid."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])


def revolve(profile_rz, n_seg: int):
    """Surface of revolution about z of a polyline of (r, z) points.

    Returns vertices, faces, and per vertex (angle fraction, profile arc-length
    fraction), the natural uv; the seam is duplicated so u runs 0..1.
    """
    prof = np.asarray(profile_rz, float)
    theta = np.linspace(0.0, 2 * np.pi, n_seg + 1)
    r, z = prof[:, 0:1], prof[:, 1:2]
    verts = np.stack([r * np.cos(theta), r * np.sin(theta), np.broadcast_to(z, (len(prof), n_seg + 1))], -1)
    seg = np.linalg.norm(np.diff(prof, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)]) / max(seg.sum(), 1e-12)
    uu, vv = np.meshgrid(theta / (2 * np.pi), arc)
    uv = np.stack([uu.ravel(), vv.ravel()], -1)
    return verts.reshape(-1, 3), grid_faces(len(prof), n_seg + 1), uv


def _basis(normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(helper, n)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1), n


def disc_surface(name, center, normal, radius, label, texture, rotates=True, rings=24, n_seg=180) -> Surface:
    """Flat disc (a polygon of n_seg sides), planar uv over its bounding square."""
    prof = np.stack([np.linspace(0.0, radius, rings + 1), np.zeros(rings + 1)], -1)
    v, f, _ = revolve(prof, n_seg)
    e1, e2, _ = _basis(normal)
    verts = np.asarray(center, float) + v[:, 0:1] * e1 + v[:, 1:2] * e2
    uv = 0.5 + v[:, :2] / (2 * radius)
    return Surface(name, verts, f, uv, label, texture, rotates)


def _outline(s: np.ndarray, shape: str) -> np.ndarray:
    """Half-width profile along the midrib, max 1: lanceolate (narrow base, widest at ~40 %, pointed tip)."""
    if shape == "rectangle":
        return np.ones_like(s)
    if shape == "obovate_serrated":  # the second look's (hil_sim/looks.py)
        from hil_sim.looks import obovate_serrated_outline

        return obovate_serrated_outline(s)
    if shape != "lanceolate":
        raise ValueError(f"unknown leaf outline '{shape}'")
    base = 0.08  # the blade is ~5 mm wide where it meets the stem

    def g(x):
        raw = x**0.7 * (1 - x) ** 0.9
        return base * (1 - x) + (1 - base) * raw / raw.max()

    return g(s) / g(np.linspace(0, 1, 2001)).max()


def leaf_surface(name, base, azimuth_rad, length, width, inclination_rad, bend_rad=0.0, cup=0.0, *,
                 label, texture, outline="lanceolate", grid=LEAF_GRID, rotates=True) -> Surface:
    """A leaf blade as a (cells_along+1) x (cells_across+1) vertex grid.

    The midrib leaves ``base`` horizontally at ``azimuth`` and rises at
    ``inclination`` above horizontal, bending down uniformly by ``bend`` over
    its arc length ``length``. The blade is lifted towards its margins along
    the local normal by ``cup`` x half-width at the widest point (a cupped
    cross-section). With bend = cup = 0 it is flat and its tilt equals the
    inclination exactly.
    """
    nu, nv = grid
    if nv % 2:
        raise ValueError("cells across the leaf must be even (the midrib is the middle column)")
    s = np.linspace(0.0, 1.0, nu + 1)
    a = inclination_rad - bend_rad * s
    if abs(bend_rad) < 1e-9:  # straight midrib
        hor, up = s * np.cos(inclination_rad), s * np.sin(inclination_rad)
    else:  # exact integral of the unit tangent (cos a, sin a)
        hor = (np.sin(inclination_rad) - np.sin(a)) / bend_rad
        up = (np.cos(a) - np.cos(inclination_rad)) / bend_rad
    d = np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0.0])
    e = np.array([-np.sin(azimuth_rad), np.cos(azimuth_rad), 0.0])
    zhat = np.array([0.0, 0.0, 1.0])
    normal = -np.sin(a)[:, None] * d + np.cos(a)[:, None] * zhat  # (nu+1, 3)
    half = 0.5 * width * _outline(s, outline)  # (nu+1,)
    t = np.linspace(-1.0, 1.0, nv + 1)
    lat = half[:, None] * t[None, :]  # (nu+1, nv+1)
    lift = cup * lat**2 / (0.5 * width)
    mid = np.asarray(base, float) + length * (hor[:, None] * d + up[:, None] * zhat)
    verts = mid[:, None, :] + lat[..., None] * e + lift[..., None] * normal[:, None, :]
    uu, vv = np.meshgrid(s, (t + 1) / 2, indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], -1)
    return Surface(name, verts.reshape(-1, 3), grid_faces(nu + 1, nv + 1), uv, label, texture, rotates, (nu + 1, nv + 1))


def backdrop_surface(rng: np.random.Generator | None = None) -> Surface:
    """The photo backdrop: a vertical plane behind the turntable facing the cameras, fixed in the world."""
    hs = BACKDROP_HALF_SIZE
    x, z = np.meshgrid(np.linspace(-hs, hs, 3), np.linspace(-hs, hs, 3))
    verts = np.stack([x.ravel(), np.full(x.size, BACKDROP_Y), z.ravel()], -1)
    uv = np.stack([(x.ravel() + hs) / (2 * hs), (z.ravel() + hs) / (2 * hs)], -1)
    texture = tex.plain_texture(tex.BACKDROP_RGB, rng)
    return Surface("backdrop", verts, grid_faces(3, 3), uv, L.BACKGROUND, texture, rotates=False)


# ---------------------------------------------------------------- scenes

class Scene:
    """A list of surfaces, and the truth computed from them."""

    def __init__(self, surfaces: list[Surface], params: dict | None = None):
        self.surfaces = list(surfaces)
        self.params = dict(params or {})

    @classmethod
    def textured_disc(cls, center, normal, radius, label=L.leaf(0), texture=None, seed=0,
                      rotates=True, backdrop=True) -> "Scene":
        """One flat disc (speckled unless a texture is given) and, by default, the backdrop: for exact tests."""
        rng = np.random.default_rng(seed)
        if texture is None:
            texture = tex.speckle_texture(rng, grey=0.4)
        surfaces = [disc_surface("disc", center, normal, radius, label, texture, rotates)]
        if backdrop:
            surfaces.append(backdrop_surface(rng))
        return cls(surfaces, {"disc_center": list(map(float, center)), "disc_normal": list(map(float, normal)),
                              "disc_radius": float(radius)})

    def truth(self) -> dict:
        """Plant traits from the meshes (definitions in docs/architecture.md), JSON-serialisable."""
        plant = [s for s in self.surfaces if L.is_plant(s.label)]
        if not plant:
            raise ValueError("the scene has no stem or leaf surfaces")
        pts = np.concatenate([s.vertices for s in plant])
        stems = [s.vertices for s in self.surfaces if s.label == L.STEM]
        base_z = float(np.concatenate(stems)[:, 2].min()) if stems else float(pts[:, 2].min())
        leaves = []
        tilt_sum = area_sum = 0.0
        for lab in sorted({s.label for s in plant if L.is_leaf(s.label)}):
            parts = [s for s in plant if s.label == lab]
            areas, normals = map(np.concatenate, zip(*(s.triangle_areas_normals() for s in parts)))
            tilt = np.degrees(np.arctan2(np.hypot(normals[:, 0], normals[:, 1]), np.abs(normals[:, 2])))
            area = float(areas.sum())
            leaf_tilt = float((areas * tilt).sum() / area) if area > 0 else 0.0
            length, width, attach_z = _leaf_extent(parts)
            obb_length, obb_width, centre = _leaf_obb(parts)
            leaves.append({"label": int(lab), "area": area, "tilt": leaf_tilt, "length": length,
                           "width": width, "attach_height": attach_z - base_z,
                           "obb_length": obb_length, "obb_width": obb_width, "centre": centre})
            tilt_sum += leaf_tilt * area
            area_sum += area
        try:
            volume = float(ConvexHull(pts).volume)
        except QhullError:  # flat or degenerate plant: no volume
            volume = 0.0
        attach = sorted(leaf["attach_height"] for leaf in leaves)
        surface = float(sum(s.triangle_areas_normals()[0].sum() for s in plant))
        return {
            "plant_height": float(pts[:, 2].max() - base_z),
            "plant_width": _footprint_diameter(pts),
            "surface_area": surface,  # one side of every leaf plus the stem's skin
            "internode_distances": np.diff(attach).tolist(),  # between consecutive attachments, along the stem
            "leaf_area": area_sum,
            "mean_tilt_angle": tilt_sum / area_sum if area_sum > 0 else 0.0,
            "convex_hull_volume": volume,
            "leaf_count": len(leaves),
            "leaves": leaves,
            "params": self.params,
        }


def _leaf_obb(parts: list[Surface]) -> tuple[float, float, list[float]]:
    """Paper 004's leaf box on the true mesh: extents along the first two eigenvectors of the
    area-weighted covariance, and the area-weighted centre."""
    v = np.concatenate([p.vertices for p in parts])
    tri = np.concatenate([p.vertices[p.faces] for p in parts])
    areas = np.concatenate([p.triangle_areas_normals()[0] for p in parts])
    cen = tri.mean(axis=1)
    centre = np.average(cen, axis=0, weights=areas)
    d = cen - centre
    # covariance of the area measure: face centroids plus each triangle's own spread
    e = tri - cen[:, None, :]
    cov = (np.einsum("f,fi,fj->ij", areas, d, d) + np.einsum("f,fki,fkj->ij", areas, e, e) / 12) / areas.sum()
    axes = np.linalg.eigh(cov)[1][:, ::-1]
    ext = np.ptp((v - centre) @ axes[:, :2], axis=0)
    return float(ext[0]), float(ext[1]), centre.tolist()


def _footprint_diameter(points: np.ndarray) -> float:
    """Largest horizontal distance between two points (the plant's width seen from above)."""
    from scipy.spatial.distance import pdist

    xy = points[:, :2]
    try:
        xy = xy[ConvexHull(xy).vertices]
    except QhullError:
        pass
    return float(pdist(xy).max()) if len(xy) > 1 else 0.0


def _leaf_extent(parts: list[Surface]) -> tuple[float, float, float]:
    """Length along the midrib, largest margin-to-margin chord, and z of the attachment point.

    Leaf grids give these exactly; other meshes fall back to principal-axis
    extents and the lowest point.
    """
    if len(parts) == 1 and parts[0].grid is not None:
        rows, cols = parts[0].grid
        g = parts[0].vertices.reshape(rows, cols, 3)
        midrib = g[:, cols // 2]
        length = float(np.linalg.norm(np.diff(midrib, axis=0), axis=1).sum())
        width = float(np.linalg.norm(g[:, -1] - g[:, 0], axis=1).max())
        return length, width, float(midrib[0, 2])
    v = np.concatenate([p.vertices for p in parts])
    c = v - v.mean(0)
    _, _, axes = np.linalg.svd(c, full_matrices=False)
    ext = np.ptp(c @ axes[:2].T, axis=0)
    return float(ext[0]), float(ext[1]), float(v[:, 2].min())


class PlantScene(Scene):
    """A potted plant on the turntable in front of the backdrop, generated from a seed."""

    @classmethod
    def generate(cls, seed: int, n_leaves: int = 8, look: str = "main", **params) -> "PlantScene":
        """Deterministic plant. Any of PLANT_PARAMS may be given (per-leaf ones as a scalar or one value
        per leaf); the rest are drawn from the seed. ``truth()['params']`` passed back as keyword
        arguments rebuilds the same plant. look "second": hil_sim/looks.py's leaves, soil and camera.
        """
        from hil_sim import looks

        second = looks.check(look) == "second"
        unknown = set(params) - set(PLANT_PARAMS)
        if unknown:
            raise TypeError(f"unknown plant parameters: {sorted(unknown)}")
        if n_leaves < 1:
            raise ValueError("n_leaves must be at least 1")
        n = int(n_leaves)
        p = _draw_params(np.random.default_rng([seed, 0]), n)
        given = set()
        for key, value in params.items():
            if key in PER_LEAF_PARAMS:
                arr = np.broadcast_to(np.asarray(value, float), (n,)) if np.ndim(value) == 0 else np.asarray(value, float)
                if arr.shape != (n,):
                    raise ValueError(f"{key} must be a number or {n} numbers, got {len(arr)}")
                p[key] = arr.astype(float).copy()
            else:
                p[key] = float(value)
            given.add(key)
        if "stem_length" not in given:  # room for n leaves even with the widest end margins
            p["stem_length"] = max(p["stem_length"], 0.045 + (n - 1) * MIN_LEAF_GAP + 0.015)
        if "attach_heights" not in given:
            p["attach_heights"] = _attach_heights(np.random.default_rng([seed, 3]), n, p["stem_length"])
        gaps = np.diff(p["attach_heights"])
        if np.any(gaps < MIN_LEAF_GAP - 1e-12) or p["attach_heights"][0] <= 0 or p["attach_heights"][-1] > p["stem_length"]:
            raise ValueError(f"{n} leaves do not fit on a {p['stem_length']:.3f} m stem with "
                             f"{MIN_LEAF_GAP} m between attachments")

        if SOIL_Z + p["stem_length"] > MAX_PLANT_TOP_Z - 0.01:
            raise ValueError(f"stem_length {p['stem_length']:.3f} m: the stem would leave the cameras' view")
        tex_rng = np.random.default_rng([seed, 1])
        surfaces = _fixed_parts(tex_rng, p["stem_length"])
        leaves: list[Surface] = []
        redraw_keys = {"leaf_inclination_deg", "leaf_bend_deg", "leaf_length"} - given
        for k in range(n):
            texture = tex.leaf_texture(np.random.default_rng([seed, 1, k]))
            retry = np.random.default_rng([seed, 2, k])
            for attempt in range(60):
                leaf = _make_leaf(k, p, texture, "obovate_serrated" if second else "lanceolate")
                problem = _leaf_conflict(leaf, leaves)
                if problem is None:
                    break
                if not redraw_keys:
                    raise ValueError(f"leaf {k}: {problem} (all its shape parameters were given)")
                _redraw_leaf(retry, p, k, n, redraw_keys)
            else:
                raise RuntimeError(f"seed {seed}: leaf {k} still conflicts after 60 draws: {problem}")
            leaves.append(leaf)
        record = {"seed": int(seed), "n_leaves": n}
        for key in PLANT_PARAMS:
            record[key] = p[key].tolist() if isinstance(p[key], np.ndarray) else float(p[key])
        if not second:
            return cls(surfaces + leaves, record)
        out = cls(looks.Restyler(seed).surfaces(surfaces + leaves), {**record, "look": look})
        out.camera_look = looks.CameraLook.second(seed)
        return out


def _draw_params(rng: np.random.Generator, n: int) -> dict:
    """All seeded draws in a fixed order, so giving one parameter does not change the others."""
    stem_length = rng.uniform(*STEM_LENGTH_RANGE)
    azimuth0 = rng.uniform(0.0, 360.0)
    lmax = rng.uniform(0.15, LEAF_LENGTH_RANGE[1])
    rank = np.arange(n) / max(n - 1, 1)
    length = np.clip(lmax * (1 - 0.3 * rank**2) * rng.uniform(0.95, 1.05, n), *LEAF_LENGTH_RANGE)  # smaller on top
    width = np.clip(length * rng.uniform(0.33, 0.42, n), *LEAF_WIDTH_RANGE)
    return {
        "stem_length": stem_length,
        "phyllotaxis_deg": PHYLLOTAXIS_DEG,
        "azimuth0_deg": azimuth0,
        "attach_heights": None,  # drawn once the stem length is final
        "leaf_length": length,
        "leaf_width": width,
        "leaf_inclination_deg": rng.uniform(*LEAF_INCLINATION_RANGE_DEG, n),
        "leaf_bend_deg": rng.uniform(*LEAF_BEND_RANGE_DEG, n),
        "leaf_cup": rng.uniform(*LEAF_CUP_RANGE, n),
    }


def _attach_heights(rng: np.random.Generator, n: int, stem_length: float) -> np.ndarray:
    """Heights above the stem base, evenly spread with a jitter that keeps every gap >= MIN_LEAF_GAP."""
    first = rng.uniform(0.03, 0.045)
    last = stem_length - rng.uniform(0.008, 0.015)
    if n == 1:
        return np.array([first])
    spacing = (last - first) / (n - 1)
    if spacing < MIN_LEAF_GAP:
        raise ValueError(f"{n} leaves do not fit on a {stem_length:.3f} m stem with {MIN_LEAF_GAP} m between them")
    h = first + spacing * np.arange(n)
    h[1:-1] += rng.uniform(-0.5, 0.5, n - 2) * (spacing - MIN_LEAF_GAP)
    return h


def _redraw_leaf(rng, p, k, n, keys):
    if "leaf_inclination_deg" in keys:
        p["leaf_inclination_deg"][k] = rng.uniform(*LEAF_INCLINATION_RANGE_DEG)
    if "leaf_bend_deg" in keys:
        p["leaf_bend_deg"][k] = rng.uniform(*LEAF_BEND_RANGE_DEG)
    if "leaf_length" in keys:  # a shorter leaf fits more easily
        p["leaf_length"][k] = max(LEAF_LENGTH_RANGE[0], p["leaf_length"][k] * 0.97)


def _make_leaf(k: int, p: dict, texture, outline: str = "lanceolate") -> Surface:
    az = np.radians(p["azimuth0_deg"] + k * p["phyllotaxis_deg"])
    z = SOIL_Z + p["attach_heights"][k]
    base = np.array([STEM_RADIUS * np.cos(az), STEM_RADIUS * np.sin(az), z])  # on the stem surface
    return leaf_surface(
        f"leaf_{k:02d}", base, az, p["leaf_length"][k], p["leaf_width"][k],
        np.radians(p["leaf_inclination_deg"][k]), np.radians(p["leaf_bend_deg"][k]), p["leaf_cup"][k],
        label=L.leaf(k), texture=texture, outline=outline,
    )


def _leaf_conflict(leaf: Surface, others: list[Surface]) -> str | None:
    """Why this leaf cannot be placed, or None.

    Two meshes cannot intersect if their closest vertices are farther apart
    than the sum of their longest edges, which is what is required here.
    """
    v = leaf.vertices
    r = np.hypot(v[:, 0], v[:, 1])
    if v[:, 2].max() > MAX_PLANT_TOP_Z:
        return f"reaches z = {v[:, 2].max():.3f} m, above {MAX_PLANT_TOP_Z} m"
    if r.max() > MAX_PLANT_RADIUS:
        return f"reaches {r.max():.3f} m from the axis"
    near_pot = (v[:, 2] < POT_HEIGHT + 0.01) & (r < POT_TOP_RADIUS + 0.01)
    if near_pot.any() or v[:, 2].min() < 0.01:
        return "touches the pot or the turntable"
    edge = leaf.max_edge()
    for other in others:
        d, _ = cKDTree(other.vertices).query(v, k=1)
        if d.min() <= edge + other.max_edge() + LEAF_CLEARANCE:
            return f"comes within {d.min() * 1000:.1f} mm of {other.name}"
    return None


def _fixed_parts(rng: np.random.Generator, stem_length: float) -> list[Surface]:
    """Turntable, pot, soil, stem and backdrop."""
    out = []
    # Turntable: speckled top (planar uv), darker side band.
    prof = np.stack([np.linspace(0, TURNTABLE_RADIUS, 9), np.zeros(9)], -1)
    v, f, _ = revolve(prof, 128)
    uv = 0.5 + v[:, :2] / (2 * TURNTABLE_RADIUS)
    out.append(Surface("turntable_top", v, f, uv, L.TURNTABLE, tex.speckle_texture(rng), True))
    v, f, uv = revolve([[TURNTABLE_RADIUS, 0.0], [TURNTABLE_RADIUS, -TURNTABLE_THICKNESS]], 128)
    out.append(Surface("turntable_side", v, f, uv, L.TURNTABLE,
                       tex.speckle_texture(rng, (32, 1024), grey=0.3, contrast=0.15), True))

    # Pot: outer wall, rim and inner wall down to the soil, one revolved profile.
    def r_out(z):
        return POT_BOTTOM_RADIUS + (POT_TOP_RADIUS - POT_BOTTOM_RADIUS) * z / POT_HEIGHT

    zs = np.linspace(0, POT_HEIGHT, 9)
    prof = [[r_out(z), z] for z in zs] + [[POT_TOP_RADIUS - POT_WALL, POT_HEIGHT], [r_out(SOIL_Z) - POT_WALL, SOIL_Z]]
    v, f, uv = revolve(prof, 128)
    out.append(Surface("pot", v, f, uv, L.POT, tex.terracotta_texture(rng), True))

    soil_r = r_out(SOIL_Z) - POT_WALL
    prof = np.stack([np.linspace(0, soil_r, 7), np.full(7, SOIL_Z)], -1)
    v, f, _ = revolve(prof, 128)
    out.append(Surface("soil", v, f, 0.5 + v[:, :2] / (2 * soil_r), L.SOIL, tex.soil_texture(rng), True))

    # Stem from the soil up, with a small conical tip.
    top = SOIL_Z + stem_length
    prof = [[STEM_RADIUS, z] for z in np.linspace(SOIL_Z, top, 25)] + [[0.0, top + 0.004]]
    v, f, uv = revolve(prof, 24)
    out.append(Surface("stem", v, f, uv, L.STEM, tex.stem_texture(rng), True))

    out.append(backdrop_surface(rng))
    return out
