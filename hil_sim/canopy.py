"""The nadir canopy scene of paper 000: a wheat micro-plot on textured soil, seen from ~1 m above its top.

Frame (metres): z up, the soil is z = 0, origin on the soil below the left
camera. Rows run along x, ROW_SPACING_M apart (paper 000: 0.14 m). Every
surface is world-fixed (``rotates=False``).

Plants: tillers (a thin culm, 3-5 strap leaves on two ranks with varied
inclination, droop - some curled past the horizontal -, roll and length, lower
leaves sometimes senescent yellow) and, with ``spikes=True``, an ear on top of
most tillers (label ``SPIKE``). The tiller density is set so that the plot's
leaf area index is the one asked for (or drawn from the seed). Leaves overlap
and may interpenetrate (as dense foliage does at this mesh size); truth counts
every leaf triangle, hidden or not, which is what makes LAI from above an
underestimate, as paper 000 found.

Field effects that hurt paper 000: direct sun with hard shadows and white
specular highlights (``scene.sun``, hil_sim/render.py), saturation through
the exposure, wind (``at_time(t)`` sways every leaf; ``truth(t)`` is exact at
that instant; the logged scan renders the plot at rest, since its truth is
recorded once per session) and leaf overlap.

Optics (``nadir_rig``): paper 000's head: f = 16 mm on 10 um pixels (5 um
binned 2x2) = 1600 px at 1280x1024, 50 mm baseline, parallel axes, looking
down, tilted 2 deg off nadir (the paper's rig was not exactly nadir), the
left camera ``camera_height_m`` above the soil (canopy top + ~1 m).

Truth footprint (the sample every per-pair trait is about): the pyramid from
the left camera centre through the rectangle of the left image plane inset by
FOOTPRINT_MARGIN of its width and height on each side, under the pinhole model
of the left camera's K (distortion ignored; the inset keeps it inside the
rectified view). analysis/canopy/geometry.py uses the same definition from the
calibration alone. In it:

- ``leaf_area``: one-sided area of every leaf triangle, clipped exactly to the
  pyramid (Sutherland-Hodgman against its four side planes);
- ``lai``: sum of each clipped piece's area divided by the area of the
  pyramid's horizontal cross-section at the piece's centroid height
  (S(h) = S1 (Zc - h)^2): the leaf area per unit of the ground it stands over,
  for a pyramid instead of a vertical column (it equals the plot LAI in
  expectation; relative error of taking the centroid height < 1e-4);
- ``mean_tilt_angle`` and ``lad_<lo>_<hi>``: leaf-area-weighted tilt (angle
  of the normal from vertical) and its 5 deg class shares, over the same pieces
  (``leaf_area_delaunay``, ``lai_delaunay``, ``mean_tilt_angle_delaunay``: the
  same values, the truth of the rows paper 000's Delaunay method measures);
- ``plant_height``: the highest clipped plant (leaf, stem, spike) point;
- ``canopy_height_p50/p75/p95`` (and ``_sd``): heights of the visible plant
  surface, one ray per pixel of the left pinhole image inside the footprint
  (``spike_top_height``: per spike with at least MIN_SPIKE_PIXELS visible
  pixels the 95th percentile of its pixels' heights, then their mean);
- diagnostics: ``leaf_area_visible``, ``lai_visible`` and
  ``mean_tilt_angle_visible`` (only the leaf surface the left camera sees: what
  a perfect stereo surface could give), ``params.plot_lai`` (all leaves over
  the whole plot).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from hil_sim import looks
from hil_sim.canopy_textures import culm_texture, field_soil_texture, spike_texture, wheat_leaf_texture
from hil_sim.optics import RIGHT_ROTVEC_DEG, SimStereoRig, camera_matrix
from hil_sim.render import AMBIENT_DN_PER_S, Sun
from hil_sim.scene import Scene, Surface, grid_faces, revolve
from protocol import labels as L

ROW_SPACING_M = 0.14
PLANT_HALF_X_M, PLANT_HALF_Y_M = 0.95, 0.85  # plants cover this (beyond the view at the soil, for shadows)
SOIL_HALF_M = 1.5
SOIL_TILE_M = 0.3
CANOPY_CLEARANCE_M = 1.0  # default camera height above the canopy top (paper 000: ~1 m)
FOOTPRINT_MARGIN = 0.05  # share of the image width/height left out on each side of the footprint
MIN_SPIKE_PIXELS_1280 = 60  # a spike counts for spike_top_height with this many visible pixels (scaled with size)
LEAF_GRID = (16, 2)  # cells along the blade, across (midrib in the middle)
N_LEAF_TEXTURES, N_YELLOW_TEXTURES = 8, 2
LAI_RANGE = (1.0, 3.0)
CANOPY_TOP_RANGE_M = (0.30, 0.55)
BASELINE_M = 0.05
FOCAL_PX_1280 = 1600.0  # 16 mm / 10 um
NADIR_TILT_DEG = 2.0
# Sun and sky at the reference scale of the world's ambient term (AMBIENT_DN_PER_S at 500 lux).
REFERENCE_LUX = 500.0
WIND_DEG_PER_M_S = 3.0  # leaf elevation sway amplitude per m/s of wind (longest leaf)


def nadir_rig(width: int = 1280, height: int = 1024, camera_height_m: float = 1.5,
              tilt_deg: float = NADIR_TILT_DEG) -> SimStereoRig:
    """Paper 000's head looking down from camera_height_m, right camera +50 mm along image x (world +x)."""
    t = math.radians(tilt_deg)
    # optical frame in the world: x = +x, z = down tilted by t towards +y, y = z cross x
    z = np.array([0.0, math.sin(t), -math.cos(t)])
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    wfl = np.eye(4)
    wfl[:3, :3] = np.column_stack([x, y, z])
    wfl[:3, 3] = [0.0, 0.0, camera_height_m]
    R, _ = cv2.Rodrigues(np.deg2rad(np.array(RIGHT_ROTVEC_DEG)))
    T = -R @ np.array([BASELINE_M, 0.0, 0.0])
    Kl = camera_matrix(FOCAL_PX_1280, FOCAL_PX_1280, 642.7, 509.4)
    Kr = camera_matrix(FOCAL_PX_1280 * 1.002, FOCAL_PX_1280 * 1.002, 637.1, 513.8)
    rig = SimStereoRig((1280, 1024), Kl, (-0.02, 0.004, 0.0002, -0.0001, 0.0),
                       Kr, (-0.021, 0.005, -0.0001, 0.0002, 0.0), R, T, wfl)
    return rig.scaled(width, height) if (width, height) != (1280, 1024) else rig


def footprint_corner_rays(K: np.ndarray, image_size, margin: float = FOOTPRINT_MARGIN) -> np.ndarray:
    """(4, 3) rays (camera frame, z = 1) through the footprint rectangle's corners, in order around it.

    Same formula as analysis.canopy.geometry.footprint_corner_rays (the sim may not import analysis)."""
    w, h = image_size
    u0, u1 = margin * w - 0.5, (1 - margin) * w - 0.5
    v0, v1 = margin * h - 0.5, (1 - margin) * h - 0.5
    pix = np.array([[u0, v0, 1.0], [u1, v0, 1.0], [u1, v1, 1.0], [u0, v1, 1.0]])
    return pix @ np.linalg.inv(K).T


# ---------------------------------------------------------------- geometry

def _outline(s: np.ndarray) -> np.ndarray:
    """Half-width along a wheat blade, max 1: narrow at the ligule, parallel-sided, tapering over the last 30 %."""
    return np.where(s < 0.7, 0.6 + 0.4 * np.clip(s / 0.1, 0, 1), np.clip((1 - s) / 0.3, 0, 1) ** 0.8)


def leaf_vertices(base, azimuth, length, width, elevation, bend, roll, cup, outline=_outline) -> np.ndarray:
    """(N, (nu+1)*(nv+1), 3) vertex grids of N leaves, row-major, rows along the midrib from the base.

    The midrib leaves ``base`` at ``elevation`` above horizontal and turns down uniformly by ``bend``
    over its length (rad; bend > elevation curls the tip below horizontal); the blade is rolled by
    ``roll`` about the midrib and cupped by ``cup`` x half-width; ``outline(s)`` is the half-width profile.
    """
    nu, nv = LEAF_GRID
    s = np.linspace(0.0, 1.0, nu + 1)[None, :]
    e0, b, ln = elevation[:, None], bend[:, None], length[:, None]
    e = e0 - b * s
    small = np.abs(b) < 1e-6
    bb = np.where(small, 1.0, b)
    hor = np.where(small, s * np.cos(e0), (np.sin(e0) - np.sin(e)) / bb) * ln
    up = np.where(small, s * np.sin(e0), (np.cos(e) - np.cos(e0)) / bb) * ln
    c, sn = np.cos(azimuth)[:, None], np.sin(azimuth)[:, None]
    d = np.stack([c, sn, np.zeros_like(c)], -1)  # (N, 1, 3)
    lat0 = np.stack([-sn, c, np.zeros_like(c)], -1)
    zhat = np.array([0.0, 0.0, 1.0])
    n0 = -np.sin(e)[..., None] * d + np.cos(e)[..., None] * zhat  # (N, nu+1, 3)
    r = roll[:, None, None]
    lateral = np.cos(r) * lat0 + np.sin(r) * n0
    normal = -np.sin(r) * lat0 + np.cos(r) * n0
    mid = base[:, None, :] + hor[..., None] * d + up[..., None] * zhat  # (N, nu+1, 3)
    half = 0.5 * width[:, None] * outline(s)  # (N, nu+1)
    t = np.linspace(-1.0, 1.0, nv + 1)
    lat = half[..., None] * t  # (N, nu+1, nv+1)
    lift = cup[:, None, None] * lat**2 / (0.5 * width[:, None, None])
    verts = mid[:, :, None, :] + lat[..., None] * lateral[:, :, None, :] + lift[..., None] * normal[:, :, None, :]
    return verts.reshape(len(length), -1, 3)


def _clip_polygon(poly: np.ndarray, planes: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon (k, 3) where every plane n . (p - origin) >= 0."""
    for n in planes:
        if len(poly) == 0:
            break
        dist = (poly - origin) @ n
        out = []
        for i in range(len(poly)):
            a, b, da, db = poly[i], poly[(i + 1) % len(poly)], dist[i], dist[(i + 1) % len(poly)]
            if da >= 0:
                out.append(a)
            if (da >= 0) != (db >= 0):
                out.append(a + (b - a) * (da / (da - db)))
        poly = np.array(out).reshape(-1, 3)
    return poly


class Footprint:
    """The left camera's truth footprint: a pyramid from the camera centre (see the module docstring)."""

    def __init__(self, rig: SimStereoRig, margin: float = FOOTPRINT_MARGIN):
        wfl = rig.world_from_left
        self.rig = rig
        self.centre = wfl[:3, 3].copy()
        self.corner_rays = footprint_corner_rays(rig.K[0], rig.image_size, margin) @ wfl[:3, :3].T  # world
        planes = np.cross(self.corner_rays, np.roll(self.corner_rays, -1, axis=0))
        mid = self.corner_rays.mean(axis=0)
        self.planes = planes * np.sign(planes @ mid)[:, None]  # inward
        self.planes /= np.linalg.norm(self.planes, axis=1, keepdims=True)
        below = self.centre[2] - 1.0  # cross-section one metre below the camera
        corners = self.centre + ((below - self.centre[2]) / self.corner_rays[:, 2])[:, None] * self.corner_rays
        x, y = corners[:, 0], corners[:, 1]
        self.s1 = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
        self.margin = margin

    def cross_section(self, z) -> np.ndarray:
        """Area (m2) of the pyramid's horizontal cross-section at height z."""
        return self.s1 * (self.centre[2] - np.asarray(z, float)) ** 2

    def clip(self, tri: np.ndarray):
        """Clip triangles (M, 3, 3): returns (area, centroid z, max z, source index) of each non-empty piece."""
        dist = np.einsum("mkj,pj->mkp", tri - self.centre, self.planes)  # (M, 3 corners, 4 planes)
        inside = (dist >= 0).all(axis=(1, 2))
        outside = (dist < 0).all(axis=1).any(axis=1)
        full = np.flatnonzero(inside)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        areas, cz, zmax, idx = [area[full]], [tri[full, :, 2].mean(axis=1)], [tri[full, :, 2].max(axis=1)], [full]
        part = np.flatnonzero(~inside & ~outside)
        pa, pc, pm, pi = [], [], [], []
        for i in part:
            poly = _clip_polygon(tri[i], self.planes, self.centre)
            if len(poly) < 3:
                continue
            fan = np.cross(poly[1:-1] - poly[0], poly[2:] - poly[0])
            a = 0.5 * np.linalg.norm(fan, axis=1)
            if a.sum() <= 0:
                continue
            cents = (poly[0] + poly[1:-1] + poly[2:]) / 3
            pa.append(a.sum())
            pc.append(float((a * cents[:, 2]).sum() / a.sum()))
            pm.append(float(poly[:, 2].max()))
            pi.append(i)
        areas.append(np.array(pa))
        cz.append(np.array(pc))
        zmax.append(np.array(pm))
        idx.append(np.array(pi, dtype=np.int64))
        return np.concatenate(areas), np.concatenate(cz), np.concatenate(zmax), np.concatenate(idx)

    def pinhole_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """World ray directions (z_cam = 1) through the left pinhole image's pixel centres inside the footprint,
        and their |r| (camera frame), row-major."""
        w, h = self.rig.image_size
        m = self.margin
        us = np.arange(w, dtype=float)
        vs = np.arange(h, dtype=float)
        us = us[(us >= m * w - 0.5) & (us <= (1 - m) * w - 0.5)]
        vs = vs[(vs >= m * h - 0.5) & (vs <= (1 - m) * h - 0.5)]
        uu, vv = np.meshgrid(us, vs)
        pix = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], 1)
        cam = pix @ np.linalg.inv(self.rig.K[0]).T
        return cam @ self.rig.world_from_left[:3, :3].T, np.linalg.norm(cam, axis=1)


# ---------------------------------------------------------------- the scene

class CanopyScene(Scene):
    """A wheat plot; ``surfaces`` at rest, ``at_time(t)`` swayed by the wind, ``truth(t)`` over the footprint."""

    @classmethod
    def generate(cls, seed: int, lai: float | None = None, spikes: bool = False, wind_m_s: float = 0.0,
                 canopy_top_m: float | None = None, camera_height_m: float | None = None,
                 sun_elevation_deg: float = 50.0, sun_azimuth_deg: float = 30.0, sun_lux: float = 85_000.0,
                 sun_specular: float = 0.12, look: str = "main") -> "CanopyScene":
        """Deterministic plot. lai None: drawn in LAI_RANGE; canopy_top_m None: drawn; camera_height_m None:
        canopy top + CANOPY_CLEARANCE_M. sun_lux 0: overcast (no direct sun, no shadows). look "second":
        hil_sim/looks.py's blades, colours, soil, glossier leaves and camera (the sun stays as given)."""
        second = looks.check(look) == "second"
        rng = np.random.default_rng([seed, 7000])
        lai = float(rng.uniform(*LAI_RANGE)) if lai is None else float(lai)
        top = float(rng.uniform(*CANOPY_TOP_RANGE_M)) if canopy_top_m is None else float(canopy_top_m)
        if not 0.05 <= lai <= 8:
            raise ValueError(f"lai {lai} must be within 0.05 .. 8")
        cam_h = top + CANOPY_CLEARANCE_M if camera_height_m is None else float(camera_height_m)
        if cam_h < top + 0.4:
            raise ValueError(f"camera_height_m {cam_h} m: the camera must be at least 0.4 m above the canopy top")
        self = cls([], {})
        self.wind_m_s = float(wind_m_s)
        self._outline = looks.canopy_outline if second else _outline
        self._draw(rng, lai, top, spikes)
        tex_rng = np.random.default_rng([seed, 7001])
        self._leaf_textures = [wheat_leaf_texture(tex_rng, yellow=k >= N_LEAF_TEXTURES - N_YELLOW_TEXTURES)
                               for k in range(N_LEAF_TEXTURES)]
        self._static = _soil(tex_rng) + self._culms_and_spikes(tex_rng)
        self.camera_look = looks.CameraLook.second(seed) if second else None
        if second:
            restyle = looks.Restyler(seed)
            self._leaf_textures = restyle.leaves(self._leaf_textures)
            restyle.surfaces(self._static)
            sun_specular = looks.CANOPY_SPECULAR
        self.surfaces = self._static + self._leaf_surfaces(0.0)
        self.sun = (Sun.from_angles(sun_elevation_deg, sun_azimuth_deg, AMBIENT_DN_PER_S * sun_lux / REFERENCE_LUX,
                                    specular=sun_specular, shininess=looks.CANOPY_SHININESS if second else 30.0,
                                    transmission=0.15)
                    if sun_lux > 0 else None)
        plot_area = 4 * PLANT_HALF_X_M * PLANT_HALF_Y_M
        self.params = {"seed": int(seed), "lai_target": lai, "canopy_top_m": top, "camera_height_m": cam_h,
                       "spikes": bool(spikes), "wind_m_s": self.wind_m_s, "n_tillers": int(self._n_tillers),
                       "n_leaves": int(len(self._leaf["length"])), "sun_elevation_deg": float(sun_elevation_deg),
                       "sun_azimuth_deg": float(sun_azimuth_deg), "sun_lux": float(sun_lux),
                       "plot_lai": float(self._leaf_areas(0.0).sum() / plot_area),
                       "footprint_margin": FOOTPRINT_MARGIN, **({"look": look} if second else {})}
        self.footprint_rig = None  # set by build(): the optics the truth footprint is for
        return self

    # -- drawing
    def _draw(self, rng, lai: float, top: float, spikes: bool) -> None:
        """Tillers and leaves: every seeded draw here, in a fixed order."""
        plot_area = 4 * PLANT_HALF_X_M * PLANT_HALF_Y_M
        mean_leaf_area = 0.75 * 0.20 * 0.012  # outline factor x mean length x mean width
        n_till = max(4, int(round(lai * plot_area / (4.0 * mean_leaf_area))))  # 4 leaves a tiller on average
        rows = np.arange(-PLANT_HALF_Y_M + 0.5 * ROW_SPACING_M, PLANT_HALF_Y_M, ROW_SPACING_M)
        row = rng.integers(0, len(rows), n_till)
        xb = rng.uniform(-PLANT_HALF_X_M, PLANT_HALF_X_M, n_till)
        yb = rows[row] + rng.normal(0, 0.012, n_till)
        lean = np.radians(rng.uniform(0, 18, n_till))
        lean_az = rng.uniform(0, 2 * np.pi, n_till)
        axis = np.stack([np.sin(lean) * np.cos(lean_az), np.sin(lean) * np.sin(lean_az), np.cos(lean)], 1)
        height = top * rng.uniform(0.6, 1.0, n_till)  # culm length to the top leaf / the ear
        rank_az = rng.uniform(0, 2 * np.pi, n_till)
        n_leaf = rng.integers(3, 6, n_till)
        till = np.repeat(np.arange(n_till), n_leaf)
        k = np.concatenate([np.arange(n) for n in n_leaf]).astype(float)
        frac = (k + 1) / (n_leaf[till] + 0.3)  # attachment along the culm, lowest first
        n_total = len(till)
        attach = np.stack([xb[till], yb[till], np.zeros(n_total)], 1) + (0.25 + 0.7 * frac)[:, None] * (
            0.85 * height[till])[:, None] * axis[till]
        length = np.clip(rng.normal(0.20, 0.04, n_total) * (1.1 - 0.3 * frac), 0.08, 0.32)
        width = np.clip(rng.normal(0.012, 0.002, n_total), 0.007, 0.018)
        elevation = np.radians(rng.uniform(20, 85, n_total))
        curled = rng.random(n_total) < 0.25
        bend = np.radians(np.where(curled, rng.uniform(60, 140, n_total), rng.uniform(0, 45, n_total)))
        azimuth = rank_az[till] + np.pi * (k % 2) + np.radians(rng.uniform(-25, 25, n_total))
        roll = np.radians(rng.uniform(-35, 35, n_total))
        cup = rng.uniform(0.0, 0.25, n_total)
        yellow = (k == 0) & (rng.random(n_total) < 0.5)
        tex_k = np.where(yellow, rng.integers(N_LEAF_TEXTURES - N_YELLOW_TEXTURES, N_LEAF_TEXTURES, n_total),
                         rng.integers(0, N_LEAF_TEXTURES - N_YELLOW_TEXTURES, n_total))
        self._n_tillers = n_till
        self._leaf = {"base": attach, "azimuth": azimuth, "length": length, "width": width,
                      "elevation": elevation, "bend": bend, "roll": roll, "cup": cup, "tex": tex_k,
                      "wind_gain": length / length.max(), "wind_freq": rng.uniform(0.6, 1.6, n_total),
                      "wind_phase": rng.uniform(0, 2 * np.pi, n_total)}
        for _ in range(30):  # keep every leaf above the soil: straighten the ones that droop into it
            low = self._lowest_z() < 0.005 + self._wind_rad() * 0.1
            if not low.any():
                break
            self._leaf["bend"][low] *= 0.8
            self._leaf["elevation"][low] = np.minimum(self._leaf["elevation"][low] + 0.05, np.radians(85))
        fertile = rng.random(n_till) < 0.85
        self._tiller = {"base": np.stack([xb, yb, np.zeros(n_till)], 1), "axis": axis, "height": height,
                        "spike": fertile & spikes, "spike_len": rng.uniform(0.07, 0.10, n_till),
                        "spike_r": rng.uniform(0.005, 0.007, n_till),
                        "spike_tilt": np.radians(rng.uniform(0, 20, n_till)), "spike_az": rng.uniform(0, 2 * np.pi, n_till)}

    def _wind_rad(self) -> float:
        return math.radians(WIND_DEG_PER_M_S * self.wind_m_s)

    def _lowest_z(self) -> np.ndarray:
        lf = self._leaf
        worst = self._wind_rad() * lf["wind_gain"]
        v = leaf_vertices(lf["base"], lf["azimuth"], lf["length"], lf["width"], lf["elevation"] - worst,
                          lf["bend"], lf["roll"], lf["cup"], self._outline)
        return v[..., 2].min(axis=1)

    def _leaf_grids(self, t_s: float) -> np.ndarray:
        lf = self._leaf
        sway = self._wind_rad() * lf["wind_gain"] * np.sin(2 * np.pi * lf["wind_freq"] * t_s + lf["wind_phase"])
        return leaf_vertices(lf["base"], lf["azimuth"], lf["length"], lf["width"], lf["elevation"] + sway,
                             lf["bend"], lf["roll"], lf["cup"], self._outline)

    def _leaf_faces_uv(self):
        nu, nv = LEAF_GRID
        faces = grid_faces(nu + 1, nv + 1)
        uu, vv = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
        return faces, np.stack([uu.ravel(), vv.ravel()], -1)

    def _leaf_surfaces(self, t_s: float) -> list[Surface]:
        grids = self._leaf_grids(t_s)
        faces, uv = self._leaf_faces_uv()
        nvert = grids.shape[1]
        out = []
        for k in range(N_LEAF_TEXTURES):
            sel = np.flatnonzero(self._leaf["tex"] == k)
            if not len(sel):
                continue
            f = (faces[None] + (np.arange(len(sel)) * nvert)[:, None, None]).reshape(-1, 3)
            out.append(Surface(f"leaves_{k}", grids[sel].reshape(-1, 3), f, np.tile(uv, (len(sel), 1)),
                               L.leaf(k), self._leaf_textures[k], rotates=False))
        return out

    def _leaf_areas(self, t_s: float) -> np.ndarray:
        faces, _ = self._leaf_faces_uv()
        v = self._leaf_grids(t_s)[:, faces]  # (N, F, 3, 3)
        return 0.5 * np.linalg.norm(np.cross(v[..., 1, :] - v[..., 0, :], v[..., 2, :] - v[..., 0, :]), axis=-1).sum(1)

    def _culms_and_spikes(self, rng) -> list[Surface]:
        tl = self._tiller
        culm_v, culm_f, culm_uv, sp_v, sp_f, sp_uv = [], [], [], [], [], []
        self._spike_face_owner = []
        unit_v, unit_f, unit_uv = revolve([[0.0015, 0.0], [0.0015, 1.0]], 6)
        for i in range(len(tl["height"])):
            length = tl["height"][i] * (1.0 if tl["spike"][i] else 0.85)
            v = unit_v * [1.0, 1.0, length]
            culm_v.append(_orient(v, tl["axis"][i]) + tl["base"][i])
            culm_f.append(unit_f + i * len(unit_v))
            culm_uv.append(unit_uv)
            if tl["spike"][i]:
                top = tl["base"][i] + length * tl["axis"][i]
                a, b = tl["spike_tilt"][i], tl["spike_az"][i]
                ax = tl["axis"][i] + np.array([np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), 0.0])
                ax /= np.linalg.norm(ax)
                zs = np.linspace(0, 1, 11)
                prof = np.stack([tl["spike_r"][i] * np.sqrt(np.clip(np.sin(np.pi * zs), 0, 1)) * (0.6 + 0.4 * (zs < 0.8)),
                                 zs * tl["spike_len"][i]], -1)
                prof[0, 0] = prof[-1, 0] = 0.0
                v, f, uv = revolve(prof, 8)
                sp_v.append(_orient(v, ax) + top)
                sp_f.append(f + (len(sp_v) - 1) * len(v))
                sp_uv.append(uv)
                self._spike_face_owner.append(np.full(len(f), len(self._spike_face_owner)))
        out = []
        if culm_v:
            out.append(Surface("culms", np.concatenate(culm_v), np.concatenate(culm_f), np.concatenate(culm_uv),
                               L.STEM, culm_texture(rng), rotates=False))
        if sp_v:
            out.append(Surface("spikes", np.concatenate(sp_v), np.concatenate(sp_f), np.concatenate(sp_uv),
                               L.SPIKE, spike_texture(rng), rotates=False))
        self._spike_face_owner = (np.concatenate(self._spike_face_owner) if self._spike_face_owner
                                  else np.zeros(0, np.int64))
        return out

    def at_time(self, t_s: float) -> list[Surface]:
        """The surfaces at t_s (same order and topology): leaves swayed by the wind."""
        if self.wind_m_s == 0.0:
            return list(self.surfaces)
        return self._static + self._leaf_surfaces(float(t_s))

    # -- truth
    def truth(self, t_s: float = 0.0, rig: SimStereoRig | None = None) -> dict:
        """Traits over the left camera's footprint at t_s (module docstring), JSON-serialisable."""
        rig = rig or self.footprint_rig
        if rig is None:
            raise ValueError("the canopy truth needs the rig whose footprint it is for (build() sets it)")
        fp = Footprint(rig)
        surfaces = self.at_time(t_s)
        leaves = [s for s in surfaces if L.is_leaf(s.label)]
        tri = np.concatenate([s.vertices[s.faces] for s in leaves])
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(cross, axis=1)
        tilt = np.degrees(np.arccos(np.clip(np.abs(cross[:, 2]) / np.where(norm > 0, norm, 1), 0, 1)))
        area, cz, _, idx = fp.clip(tri)
        lai = float((area / fp.cross_section(cz)).sum())
        leaf_area = float(area.sum())
        tilts = tilt[idx]
        mta = float((area * tilts).sum() / leaf_area) if leaf_area > 0 else float("nan")
        # the *_delaunay names are the same traits measured by paper 000's other method: same truth
        out = {"leaf_area": leaf_area, "leaf_area_delaunay": leaf_area, "lai": lai, "lai_delaunay": lai,
               "mean_tilt_angle": mta, "mean_tilt_angle_delaunay": mta}
        classes = np.minimum(np.floor((tilts + 1e-9) / 5).astype(int), 17)
        shares = np.bincount(classes, weights=area, minlength=18) / max(leaf_area, 1e-30)
        out.update({f"lad_{5 * i}_{5 * i + 5}": float(shares[i]) for i in range(18)})
        plant = [s for s in surfaces if L.is_plant(s.label)]
        ptri = np.concatenate([s.vertices[s.faces] for s in plant])
        _, _, zmax, _ = fp.clip(ptri)
        out["plant_height"] = float(zmax.max()) if len(zmax) else 0.0
        out.update(self._visible_truth(fp, surfaces))
        out["params"] = self.params
        return out

    def _visible_truth(self, fp: Footprint, surfaces: list[Surface]) -> dict:
        """Heights and leaf surface the left camera sees: one pinhole ray per pixel inside the footprint."""
        offsets = np.cumsum([0] + [len(s.vertices) for s in surfaces])
        verts = np.concatenate([s.vertices for s in surfaces])
        faces = np.concatenate([s.faces + o for s, o in zip(surfaces, offsets)]).astype(np.int32)
        labels = np.concatenate([np.full(len(s.faces), s.label, np.int32) for s in surfaces])
        spike_owner = np.full(len(faces), -1, np.int64)
        start = 0
        for s in surfaces:
            if s.label == L.SPIKE:
                spike_owner[start:start + len(s.faces)] = self._spike_face_owner
            start += len(s.faces)
        scene = rtcs.EmbreeScene()
        TriangleMesh(scene, np.ascontiguousarray(verts, np.float32), faces)
        dirs, rnorm = fp.pinhole_rays()
        origins = np.broadcast_to(fp.centre, dirs.shape)
        res = scene.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32), output=1)
        hit = res["geomID"] >= 0
        prim = np.where(hit, res["primID"], 0)
        z = fp.centre[2] + res["tfar"] * dirs[:, 2]
        lab = np.where(hit, labels[prim], 0)
        plant = hit & L.is_plant(lab)
        out = {}
        h = z[plant]
        if len(h):
            p50, p75, p95 = np.percentile(h, [50, 75, 95])
            out.update(canopy_height_p50=float(p50), canopy_height_p75=float(p75), canopy_height_p95=float(p95),
                       canopy_height_sd=float(h.std()))
        leaf = hit & L.is_leaf(lab)
        v = verts[faces[prim[leaf]]]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
        d = dirs[leaf] / np.linalg.norm(dirs[leaf], axis=1, keepdims=True)
        cos_inc = np.abs(np.einsum("ij,ij->i", n, d))
        fx, fy = fp.rig.K[0][0, 0], fp.rig.K[0][1, 1]
        depth = res["tfar"][leaf]  # the ray parameter is the camera-frame depth (z_cam = 1)
        dA = depth**2 / (fx * fy * rnorm[leaf] * np.maximum(cos_inc, 0.05))
        tilt = np.degrees(np.arccos(np.clip(np.abs(n[:, 2]), 0, 1)))
        out["leaf_area_visible"] = float(dA.sum())
        height = fp.centre[2] + depth * dirs[leaf][:, 2]
        out["lai_visible"] = float((dA / fp.cross_section(height)).sum())
        out["mean_tilt_angle_visible"] = float((dA * tilt).sum() / dA.sum()) if dA.sum() > 0 else float("nan")
        out["plant_pixel_share"] = float(plant.mean())
        spikes = hit & (lab == L.SPIKE)
        if self.params.get("spikes"):
            owner = spike_owner[prim[spikes]]
            zs = z[spikes]
            w = fp.rig.image_size[0]
            min_px = max(5, int(MIN_SPIKE_PIXELS_1280 * (w / 1280) ** 2))
            tops = [float(np.percentile(zs[owner == o], 95)) for o in np.unique(owner) if (owner == o).sum() >= min_px]
            if tops:
                out["spike_top_height"] = float(np.mean(tops))
                out["spike_count"] = len(tops)
        return out


def _orient(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Rotate points so that +z maps onto ``axis`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    a = np.asarray(axis, float)
    c = float(z @ a)
    if c > 1 - 1e-12:
        return v.copy()
    k = np.cross(z, a)
    s = np.linalg.norm(k)
    k /= s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + s * K + (1 - c) * K @ K
    return v @ R.T


def _soil(rng) -> list[Surface]:
    """Flat soil at z = 0 in tiles, two pooled textures in random quarter turns."""
    textures = [field_soil_texture(rng) for _ in range(2)]
    edges = np.arange(-SOIL_HALF_M, SOIL_HALF_M + 1e-9, SOIL_TILE_M)
    gx, gy = np.meshgrid(edges[:-1], edges[:-1], indexing="ij")
    gx, gy = gx.ravel(), gy.ravel()
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    which = rng.integers(0, 2, len(gx))
    turns = rng.integers(0, 4, len(gx))
    out = []
    for k, texture in enumerate(textures):
        sel = np.flatnonzero(which == k)
        v = np.zeros((len(sel), 4, 3))
        v[..., 0] = gx[sel, None] + SOIL_TILE_M * corners[:, 0]
        v[..., 1] = gy[sel, None] + SOIL_TILE_M * corners[:, 1]
        uv = np.stack([np.roll(corners, -int(t), axis=0) for t in turns[sel]])
        faces = (np.arange(len(sel))[:, None, None] * 4 + np.array([[0, 1, 2], [0, 2, 3]])).reshape(-1, 3)
        out.append(Surface(f"soil_{k}", v.reshape(-1, 3), faces, uv.reshape(-1, 2), L.SOIL, texture, rotates=False))
    return out


def build(sim: dict):
    """hil_sim.scenes entry point: the plot of [sim] seed, and paper 000's head above it (static rig)."""
    from hil_sim.scenes import SimSetup

    look = sim.get("look", "main")
    light = (looks.canopy_light(sim["seed"]) if look == "second" else  # the second look brings its own sun
             {"sun_elevation_deg": sim.get("sun_elevation_deg", 50.0),
              "sun_azimuth_deg": sim.get("sun_azimuth_deg", 30.0), "sun_lux": sim.get("sun_lux", 85_000.0)})
    scene = CanopyScene.generate(
        sim["seed"], lai=sim.get("canopy_lai") or None, spikes=bool(sim.get("canopy_spikes", False)), look=look,
        **light)
    rig = nadir_rig(sim["width"], sim["height"], scene.params["camera_height_m"])
    scene.footprint_rig = rig
    return SimSetup(scene, rig, travels=False)


SKY_LUX = 15_000.0  # diffuse skylight under a clear sky (the world's ambient term); overcast: all of the light


def exposure_for_white_level(white_dn: float, scene: "CanopyScene", sky_lux: float = SKY_LUX) -> float:
    """Exposure (s) at which a white surface facing the sun reads white_dn at gain 1 (sun + sky)."""
    sun = scene.sun.dn_per_s if scene.sun is not None else 0.0
    return white_dn / (AMBIENT_DN_PER_S * sky_lux / REFERENCE_LUX + sun)


def training_renders(seeds, size=(640, 512), spikes: bool | None = None):
    """Labelled renders for the segmentation classifiers, under varied sun (elevation, azimuth, overcast),
    hence shadows, and exposure (a white level of 150 .. 900 DN: from dark to ~10 % saturated pixels).

    Yields dicts: rgb (left image), labels, heights (true height of each pixel's surface above the soil,
    NaN where nothing was hit), conditions. Deterministic in the seeds."""
    from hil_sim.render import StereoRenderer

    for seed in seeds:
        rng = np.random.default_rng([seed, 7100])
        overcast = rng.random() < 0.25
        sp = bool(rng.random() < 0.5) if spikes is None else spikes
        scene = CanopyScene.generate(seed, spikes=sp, sun_elevation_deg=float(rng.uniform(25, 70)),
                                     sun_azimuth_deg=float(rng.uniform(0, 360)),
                                     sun_lux=0.0 if overcast else float(rng.uniform(40_000, 100_000)))
        rig = nadir_rig(size[0], size[1], scene.params["camera_height_m"])
        sky = float(rng.uniform(20_000, 60_000)) if overcast else SKY_LUX
        white = float(np.exp(rng.uniform(np.log(150), np.log(900))))
        exposure = exposure_for_white_level(white, scene, sky)
        out = StereoRenderer(scene, rig).render(0.0, exposure, strobe_overlap_s=0.0,
                                                ambient=AMBIENT_DN_PER_S * sky / REFERENCE_LUX, noise_seed=seed)
        depth = out.left.depth
        rays = rig.rays(0).reshape(size[1], size[0], 3) @ rig.world_from_left[:3, :3].T
        z = rig.world_from_left[2, 3] + depth * rays[..., 2]
        yield {"rgb": out.left.image, "labels": out.left.labels, "heights": np.where(np.isfinite(depth), z, np.nan),
               "conditions": {"seed": int(seed), "spikes": sp, "overcast": bool(overcast), "white_dn": white,
                              "exposure_s": exposure, "sun_elevation_deg": scene.params["sun_elevation_deg"],
                              "saturated_share": float((out.left.image.max(axis=2) >= 255).mean())}}
