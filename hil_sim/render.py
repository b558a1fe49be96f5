"""Stereo renderer: ray casting the scene meshes with Embree, then a physical exposure model.

Why ray casting with Embree (embreex): every pixel is one ray from the
camera centre along the exact OpenCV-model ray of that pixel centre, so the
images, the depth and the label of each pixel come from the same exact
geometry, and the per-pixel truth (depth, labels) is exact rather than a
rasteriser's approximation. Embree casts the 2 x 1.3 M rays of a 1280x1024 pair
in ~0.3 s on one CPU core, and it needs no GPU or GL context, of which the rig
computer and CI have none.

The turntable-fixed surfaces are rotated by rebuilding the Embree scene for
each angle: the build (~20 k triangles) takes ~12 ms, whereas keeping two
fixed scenes (world, turntable frame) means casting every ray twice, +0.15 s
per camera (measured at 1280x1024 on a 2-core machine).
Everything that does not depend on the angle (rays, texture atlas, face
tables) is built once; everything that does not depend on the exposure (the
hits, albedo and shading) is kept for the last angle, so an auto-exposure loop
re-exposing the same view only pays for the radiometry.

Field passes (hil_sim/field.py) use the same machinery: ``rig_offset_m`` moves
the head with the vehicle (only the ray origins change, so the rays stay
cached per camera), and ``surfaces`` hands in the scene deformed by the wind at
the trigger instant (same surfaces, faces, uv and textures, new vertices), which
costs nothing extra because the Embree scene is rebuilt per render anyway.
Surfaces with a ``plant_id`` attribute (field plants) also give a per-pixel
plant-id image. Surfaces sharing one texture array share one atlas slot, so a
row of plants can use a texture pool instead of overflowing the atlas.

Exposure model, per colour channel, in DN::

    DN = clip(gain * albedo * (AMBIENT * exposure_s + STROBE * shading * overlap_s) + noise, 0, 255)
    shading = |cos(normal, direction to the strobe)| * (0.75 m / distance to the strobe)^2
    noise ~ N(0, gain * signal / ELECTRONS_PER_DN + READ_NOISE_DN^2)

No shadows and no inter-reflection: the strobe sits between the cameras, so
its shadows are nearly hidden from them.

Sunlight (optional, for outdoor scenes such as hil_sim/canopy.py): a scene with a
``sun`` attribute (a ``Sun``) adds a parallel light with hard shadows, one
shadow ray per lit pixel (Embree occlusion query), and a white specular
highlight (Blinn-Phong) for waxy leaves that saturate in full sun::

    DN += gain * exposure * SUN * (albedo * sun_shading + specular)
    sun_shading = max(cos(normal, sun), 0) if the sun side faces the camera, else transmission * |cos|
    specular = specular * max(cos(normal, half vector), 0)^shininess (lit side only); both 0 in shadow

Scenes without ``sun`` render exactly as before.

A scene with a ``camera_look`` (hil_sim/looks.py, the second look) has its 8-bit images passed through it:
white balance, gamma, blur, noise and the right camera's gain, after the sensor model above.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from hil_sim.optics import SimStereoRig, rot_z
from hil_sim.scene import Scene

# Radiometry at gain 1 (DN per second of light on a white Lambertian surface).
STROBE_DN_PER_S = 2.0e6  # facing the strobe at STROBE_REFERENCE_M: 0.3 ms -> 600 DN white; leaves ~90-160 green
STROBE_REFERENCE_M = 0.75
AMBIENT_DN_PER_S = 4.0e4  # weak room/sun light, no falloff: 12 DN white at 0.3 ms
ELECTRONS_PER_DN = 40.0  # shot noise: a 100 DN signal has std 1.6 DN at gain 1
READ_NOISE_DN = 1.5


@dataclass(frozen=True)
class Sun:
    """Direct sunlight: parallel rays from ``direction`` (unit vector from the scene towards the sun, world frame)."""

    direction: tuple[float, float, float]
    dn_per_s: float  # DN per second on a white Lambertian surface facing the sun, at gain 1
    specular: float = 0.0  # white specular reflectance (waxy cuticle); 0: Lambertian only
    shininess: float = 40.0
    transmission: float = 0.0  # share seen through a surface lit from the side away from the camera (thin leaves)

    @classmethod
    def from_angles(cls, elevation_deg: float, azimuth_deg: float, dn_per_s: float, **kw) -> "Sun":
        """Sun at elevation above the horizon and azimuth counter-clockwise from world +x."""
        e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
        return cls((math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)), float(dn_per_s), **kw)


@dataclass
class CameraRender:
    image: np.ndarray  # HxWx3 uint8 RGB
    depth: np.ndarray  # HxW float32, Z in this camera's optical frame (m); +inf where no surface was hit
    labels: np.ndarray  # HxW uint8, protocol.labels values
    plant_ids: np.ndarray | None = None  # HxW uint8 plant id (0: no plant) when the scene has plant ids


@dataclass
class StereoRender:
    left: CameraRender
    right: CameraRender
    turntable_angle_rad: float
    exposure_s: float
    gain: float
    strobe_overlap_s: float
    noise_seed: int
    rig_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class _Hits:
    """What a camera sees at one turntable angle, before the exposure."""

    albedo: np.ndarray  # HxWx3 float32
    shading: np.ndarray  # HxW float32
    depth: np.ndarray  # HxW float32
    labels: np.ndarray  # HxW uint8
    plant_ids: np.ndarray | None = None  # HxW uint8
    sun: np.ndarray | None = None  # HxW float32 direct-sun shading (0 in shadow), scenes with a sun only
    specular: np.ndarray | None = None  # HxW float32 white specular term


class StereoRenderer:
    """Renders a scene through a SimStereoRig at any turntable angle and exposure."""

    def __init__(self, scene: Scene, rig: SimStereoRig):
        self.scene = scene
        self.rig = rig
        self.sun = getattr(scene, "sun", None)  # a Sun, or None (no direct sunlight)
        self.camera_look = getattr(scene, "camera_look", None)  # a hil_sim.looks.CameraLook, or None (neutral)
        surfaces = scene.surfaces
        if not surfaces:
            raise ValueError("the scene has no surfaces")
        offsets = np.cumsum([0] + [len(s.vertices) for s in surfaces])
        self._vertex_counts = [len(s.vertices) for s in surfaces]
        self._vertices = np.concatenate([s.vertices for s in surfaces])
        self._rotating = np.concatenate([np.full(len(s.vertices), s.rotates) for s in surfaces])
        self._faces = np.concatenate([s.faces + o for s, o in zip(surfaces, offsets)]).astype(np.int32)
        self._face_labels = np.concatenate([np.full(len(s.faces), s.label, np.uint8) for s in surfaces])
        plant_ids = [int(getattr(s, "plant_id", 0)) for s in surfaces]
        if not all(0 <= p <= 255 for p in plant_ids):
            raise ValueError("plant ids must fit a uint8 image")
        self._face_plants = (np.concatenate([np.full(len(s.faces), p, np.uint8) for s, p in zip(surfaces, plant_ids)])
                             if any(plant_ids) else None)

        # Texture atlas: textures stacked vertically, one bilinear cv2.remap samples them all.
        width = max(s.texture.shape[1] for s in surfaces)
        rows, row = [], 0
        tex_params = []  # per surface: width, height, row offset (texels)
        slots: dict[int, tuple] = {}  # id(texture) -> its params: a shared texture is stored once
        for s in surfaces:
            if id(s.texture) not in slots:
                h, w, _ = s.texture.shape
                rows.append(np.pad(s.texture, ((0, 0), (0, width - w), (0, 0))))
                slots[id(s.texture)] = (w, h, row)
                row += h
            tex_params.append(slots[id(s.texture)])
        if row > 32000 or width > 32000:  # cv2.remap works in 16-bit texel coordinates
            raise ValueError(f"textures too large for one atlas ({width} x {row} texels)")
        self._atlas = np.ascontiguousarray(np.concatenate(rows), dtype=np.float32)
        self._face_tex = np.concatenate(
            [np.tile(np.array(p, np.float32), (len(s.faces), 1)) for s, p in zip(surfaces, tex_params)])
        uv = np.concatenate([s.uv for s in surfaces])
        self._face_uv = uv[self._faces].astype(np.float32)  # (M, 3, 2)

        self._centres = {}
        self._dirs = {}
        for cam in (0, 1):
            pose = rig.world_from_camera(cam)
            d = rig.rays(cam) @ pose[:3, :3].T  # camera-frame z = 1, so the hit distance is the depth Z
            self._dirs[cam] = np.ascontiguousarray(d, dtype=np.float32)
            self._centres[cam] = pose[:3, 3].copy()
        self._origins_offset: tuple | None = None
        self._origins: dict[int, np.ndarray] = {}
        self._cache: tuple[tuple, np.ndarray | None, tuple[_Hits, _Hits]] | None = None
        self._lock = threading.Lock()  # the cache is shared by whichever thread renders

    def render(self, turntable_angle_rad: float, exposure_s: float, gain: float = 1.0,
               strobe_overlap_s: float | None = None, ambient: float = AMBIENT_DN_PER_S,
               noise_seed: int = 0, *, rig_offset_m=(0.0, 0.0, 0.0), surfaces=None) -> StereoRender:
        """One stereo pair. strobe_overlap_s is how long the strobe was lit during the exposure (default:
        all of it, 0: ambient only); ambient is in DN/s for a white surface at gain 1.

        rig_offset_m: the head's translation in the world from the rig's pose (a field vehicle's travel,
        (x, 0, 0)); the strobe moves with it. surfaces: the scene's surfaces at this instant (e.g.
        ``FieldScene.at_time(t)``), in the same order and with the same topology, labels and textures as
        the scene the renderer was built for; only their vertices are used. None: the scene as built.
        """
        if not exposure_s > 0 or not gain > 0:
            raise ValueError("exposure_s and gain must be positive")
        overlap = exposure_s if strobe_overlap_s is None else float(strobe_overlap_s)
        if not 0 <= overlap <= exposure_s * (1 + 1e-9):
            raise ValueError(f"strobe overlap {overlap} s must be within [0, exposure {exposure_s} s]")
        offset = tuple(float(v) for v in np.asarray(rig_offset_m, float).reshape(3))
        vertices = None if surfaces is None else self._vertices_of(surfaces)
        hits = self._hits(float(turntable_angle_rad), offset, vertices)
        rng = np.random.default_rng(noise_seed)
        cams = []
        look_rng = None if self.camera_look is None else np.random.default_rng([noise_seed, 9204])
        for cam, h in enumerate(hits):
            light = ambient * exposure_s + STROBE_DN_PER_S * overlap * h.shading
            signal = gain * h.albedo * light[..., None]
            if h.sun is not None:
                signal = signal + (gain * exposure_s * self.sun.dn_per_s) * (
                    h.albedo * h.sun[..., None] + h.specular[..., None])
            sigma = np.sqrt(signal * (gain / ELECTRONS_PER_DN) + READ_NOISE_DN**2)
            noisy = signal + sigma * rng.standard_normal(signal.shape, dtype=np.float32)
            image = np.rint(np.clip(noisy, 0, 255)).astype(np.uint8)
            if look_rng is not None:
                image = self.camera_look.apply(image, cam, look_rng)
            plants = None if h.plant_ids is None else h.plant_ids.copy()
            cams.append(CameraRender(image, h.depth.copy(), h.labels.copy(), plants))
        return StereoRender(cams[0], cams[1], float(turntable_angle_rad), float(exposure_s), float(gain),
                            overlap, int(noise_seed), offset)

    def _vertices_of(self, surfaces) -> np.ndarray:
        surfaces = list(surfaces)
        if [len(s.vertices) for s in surfaces] != self._vertex_counts:
            raise ValueError("surfaces must be the renderer's scene surfaces (same order and vertex counts)")
        return np.concatenate([s.vertices for s in surfaces])

    def _hits(self, angle: float, offset: tuple, vertices: np.ndarray | None) -> tuple[_Hits, _Hits]:
        with self._lock:
            return self._hits_locked(angle, offset, vertices)

    def _hits_locked(self, angle: float, offset: tuple, vertices: np.ndarray | None) -> tuple[_Hits, _Hits]:
        if self._cache is not None and self._cache[0] == (angle, offset):
            cached = self._cache[1]
            if (vertices is None and cached is None) or (
                    vertices is not None and cached is not None and np.array_equal(vertices, cached)):
                return self._cache[2]
        verts = (self._vertices if vertices is None else vertices).copy()
        if self._rotating.any():
            verts[self._rotating] = verts[self._rotating] @ rot_z(angle).T
        embree = rtcs.EmbreeScene()
        TriangleMesh(embree, np.ascontiguousarray(verts, dtype=np.float32), self._faces)
        shift = np.array(offset)
        light = (self.rig.strobe_position + shift).astype(np.float32)
        if self._origins_offset != offset:  # the ray origins: the camera centres, moved with the vehicle
            for cam in (0, 1):
                self._origins[cam] = np.ascontiguousarray(
                    np.broadcast_to(self._centres[cam] + shift, self._dirs[cam].shape), dtype=np.float32)
            self._origins_offset = offset
        hits = tuple(self._cast(embree, cam, light) for cam in (0, 1))
        self._cache = ((angle, offset), None if vertices is None else vertices.copy(), hits)
        return hits

    def _cast(self, embree, cam: int, light: np.ndarray) -> _Hits:
        w, h = self.rig.image_size
        res = embree.run(self._origins[cam], self._dirs[cam], output=1)
        miss = res["geomID"] < 0
        prim = np.where(miss, 0, res["primID"])  # computed for every pixel (few miss), misses fixed below
        t = res["tfar"]

        depth = np.where(miss, np.float32(np.inf), t).astype(np.float32)
        labels = np.where(miss, 0, self._face_labels[prim]).astype(np.uint8)

        # Texture coordinates from the barycentrics (Embree: p = (1-u-v) p0 + u p1 + v p2).
        bary = np.stack([1 - res["u"] - res["v"], res["u"], res["v"]], axis=1)
        uv = np.einsum("ij,ijk->ik", bary, self._face_uv[prim])
        tw, th, off = self._face_tex[prim].T
        map_x = np.clip(uv[:, 0] * tw - 0.5, 0, tw - 1)
        map_y = off + np.clip(uv[:, 1] * th - 0.5, 0, th - 1)
        map_x[miss] = -10.0  # outside the atlas: albedo 0 where nothing was hit
        albedo = cv2.remap(self._atlas, map_x.reshape(h, w), map_y.reshape(h, w), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)

        # Lambertian strobe term with inverse-square falloff; hit point = centre + t * direction.
        to_light = (light - self._origins[cam][0]) - np.where(miss, 0, t)[:, None] * self._dirs[cam]
        r2 = np.einsum("ij,ij->i", to_light, to_light)
        n = res["Ng"]
        dot = np.einsum("ij,ij->i", n, to_light)
        cos = np.abs(dot) / np.sqrt(np.einsum("ij,ij->i", n, n) * r2 + 1e-30)
        shading = cos * (STROBE_REFERENCE_M**2 / r2)
        shading[miss] = 0.0
        plants = None
        if self._face_plants is not None:
            plants = np.where(miss, 0, self._face_plants[prim]).astype(np.uint8).reshape(h, w)
        sun = spec = None
        if self.sun is not None:
            sun, spec = self._sun_terms(embree, cam, t, n, miss)
            sun, spec = sun.reshape(h, w), spec.reshape(h, w)
        return _Hits(albedo, shading.astype(np.float32).reshape(h, w), depth.reshape(h, w), labels.reshape(h, w),
                     plants, sun, spec)

    def _sun_terms(self, embree, cam: int, t, ng, miss) -> tuple[np.ndarray, np.ndarray]:
        """Direct-sun shading and specular term per pixel, with one shadow ray per pixel facing the sun."""
        s = np.asarray(self.sun.direction, np.float64)
        s = (s / np.linalg.norm(s)).astype(np.float32)
        d = self._dirs[cam]
        view = -d / np.linalg.norm(d, axis=1, keepdims=True)
        n = ng / (np.linalg.norm(ng, axis=1, keepdims=True) + 1e-30)
        n = n * np.where(np.einsum("ij,ij->i", n, view) < 0, -1.0, 1.0)[:, None]  # the side the camera sees
        cos = n @ s
        shading = np.where(cos > 0, cos, self.sun.transmission * -cos).astype(np.float32)
        shading[miss] = 0.0
        cast = np.flatnonzero(shading > 0)
        if len(cast):
            side = np.where(cos[cast] > 0, 1.0, -1.0)[:, None] * n[cast]  # leave the surface on the sun's side
            origins = self._origins[cam][cast] + t[cast, None] * d[cast] + 2e-4 * side + 1e-4 * s
            dirs = np.broadcast_to(s, origins.shape)
            blocked = embree.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32),
                                 query="OCCLUDED") != -1
            shading[cast[blocked]] = 0.0
        spec = np.zeros_like(shading)
        if self.sun.specular > 0:
            half = view + s
            half /= np.linalg.norm(half, axis=1, keepdims=True) + 1e-30
            lit = (cos > 0) & (shading > 0)
            spec[lit] = self.sun.specular * np.clip(np.einsum("ij,ij->i", n[lit], half[lit]), 0, 1) ** self.sun.shininess
        return shading, spec


def render_time_s(scene: Scene, rig: SimStereoRig, angles=(0.0, 0.7, 1.4), exposure_s=3e-4) -> float:
    """Mean seconds per stereo pair at new angles (nothing cached but the angle-independent parts)."""
    renderer = StereoRenderer(scene, rig)
    renderer.render(math.pi, exposure_s)  # warm-up
    start = time.perf_counter()
    for a in angles:
        renderer.render(a, exposure_s)
    return (time.perf_counter() - start) / len(angles)


class ReplayRenderer:
    """Stands in for StereoRenderer with renders made beforehand, cycled per call.

    For throughput benchmarks of the capture path: the cameras, trigger, pairing and
    recorder run for real while rendering (not under test there) costs nothing.
    """

    def __init__(self, renders: list[StereoRender], rig):
        self.renders = list(renders)
        self.rig = rig
        self.calls = 0

    def render(self, turntable_angle_rad: float, exposure_s: float, gain: float = 1.0, **_) -> StereoRender:
        out = self.renders[self.calls % len(self.renders)]
        self.calls += 1
        return out
