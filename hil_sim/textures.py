"""Procedural albedo textures (HxWx3 float32 in [0, 1]), seeded.

Stereo matching needs texture at the scale of a few pixels, so every surface
of the plant scene gets multi-octave value noise down to 2-texel cells (about
one pixel at the rig's working distance); only the backdrop is plain, as a
real photo backdrop is. Texture u runs along the columns, v along the rows.
"""

from __future__ import annotations

import numpy as np

LEAF_TEXTURE_SHAPE = (192, 512)  # rows across the leaf, columns along the midrib


def value_noise(rng: np.random.Generator, h: int, w: int, cell_y: float, cell_x: float | None = None,
                wrap_x: bool = False) -> np.ndarray:
    """Smoothly interpolated lattice noise in [0, 1], lattice spacing in texels; wrap_x makes it periodic in x."""
    cell_x = cell_y if cell_x is None else cell_x
    gh = int(np.ceil(h / cell_y)) + 2
    if wrap_x:
        gw = max(1, int(round(w / cell_x)))
        cell_x = w / gw
    else:
        gw = int(np.ceil(w / cell_x)) + 2
    lattice = rng.random((gh, gw))

    def axis(n, cell, period):
        t = (np.arange(n) + 0.5) / cell
        i = np.floor(t).astype(int)
        f = t - i
        f = f * f * (3.0 - 2.0 * f)  # smoothstep: no visible lattice lines
        j = (i + 1) % period if period else i + 1
        return (i % period if period else i), j, f

    iy, jy, fy = axis(h, cell_y, 0)
    ix, jx, fx = axis(w, cell_x, gw if wrap_x else 0)
    rows = lattice[:, ix] * (1 - fx) + lattice[:, jx] * fx  # (gh, w)
    out = rows[iy] * (1 - fy)[:, None] + rows[jy] * fy[:, None]
    return out.astype(np.float32)


def fbm(rng: np.random.Generator, h: int, w: int, cells=(64, 32, 16, 8, 4, 2), persistence: float = 0.6,
        wrap_x: bool = False, aspect: float = 1.0) -> np.ndarray:
    """Sum of value-noise octaves (coarse first), zero mean and unit standard deviation.

    aspect > 1 stretches the features along x (streaks).
    """
    total = np.zeros((h, w), np.float32)
    amp = 1.0
    for c in cells:
        total += amp * (value_noise(rng, h, w, c, c * aspect, wrap_x) - 0.5)
        amp *= persistence
    return (total - total.mean()) / (total.std() + 1e-12)


def _finish(img: np.ndarray) -> np.ndarray:
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def leaf_texture(rng: np.random.Generator, shape=LEAF_TEXTURE_SHAPE) -> np.ndarray:
    """Green leaf: per-leaf base colour, mottling, fine grain, a midrib and lateral veins.

    u (columns) runs from base (0) to tip (1), v (rows) across the blade, midrib at v = 0.5.
    """
    h, w = shape
    base = np.array([0.17, 0.42, 0.10]) * rng.uniform(0.85, 1.15, 3)
    yellow = np.array([0.36, 0.48, 0.13])
    mottle = fbm(rng, h, w, cells=(48, 24, 12, 6))
    patches = np.clip(fbm(rng, h, w, cells=(64, 32, 16)) - 0.5, 0, None)
    grain = fbm(rng, h, w, cells=(4, 2), persistence=0.8)
    img = base * (1.0 + 0.16 * mottle + 0.07 * grain)[..., None]
    img = img + (yellow - base) * (0.25 * np.clip(patches, 0, 1))[..., None]

    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    uu, vv = np.meshgrid(u, v)
    dv = np.abs(vv - 0.5) * 2.0  # 0 at the midrib, 1 at the margin
    vein_rgb = np.array([0.42, 0.58, 0.22])
    midrib = np.exp(-((dv / (0.045 * (1.0 - 0.7 * uu) + 0.008)) ** 2))
    n_veins = rng.integers(9, 14)
    slope = rng.uniform(0.15, 0.3)  # lateral veins run towards the tip
    wobble = 0.04 * fbm(rng, h, w, cells=(32, 16))
    phase = (uu - slope * dv + wobble) * n_veins
    dist = np.abs(phase - np.round(phase))
    lateral = np.exp(-((dist / 0.07) ** 2)) * (1.0 - dv**2) * (uu > 0.03) * (1.0 - uu)
    veins = np.clip(np.maximum(midrib, 0.8 * lateral), 0, 1)[..., None]
    img = img * (1 - 0.7 * veins) + vein_rgb * 0.7 * veins
    return _finish(img)


def stem_texture(rng: np.random.Generator, shape=(256, 64)) -> np.ndarray:
    """Green-brown stem with streaks along its length (v = height, rows; u = around, wraps)."""
    h, w = shape
    base = np.array([0.30, 0.36, 0.13])
    brown = np.array([0.36, 0.28, 0.14])
    streak = fbm(rng, w, h, cells=(16, 8, 4, 2), aspect=6.0).T  # long along the stem
    mix = np.clip(0.5 + 0.5 * fbm(rng, h, w, cells=(64, 32), wrap_x=True), 0, 1)
    img = (base + (brown - base) * mix[..., None] * 0.6) * (1.0 + 0.15 * streak)[..., None]
    return _finish(img)


def terracotta_texture(rng: np.random.Generator, shape=(256, 1024)) -> np.ndarray:
    """Terracotta pot: orange-brown, mottled, fine grain and dark specks; periodic in u (around the pot)."""
    h, w = shape
    base = np.array([0.56, 0.29, 0.17])
    mottle = fbm(rng, h, w, cells=(64, 32, 16, 8), wrap_x=True)
    grain = fbm(rng, h, w, cells=(4, 2), persistence=0.8, wrap_x=True)
    specks = (value_noise(rng, h, w, 2, wrap_x=True) > 0.93).astype(np.float32)
    img = base * (1.0 + 0.10 * mottle + 0.07 * grain - 0.35 * specks)[..., None]
    return _finish(img)


def soil_texture(rng: np.random.Generator, shape=(256, 256)) -> np.ndarray:
    """Dark brown soil with clumps and light grains (planar mapping over the soil disc)."""
    h, w = shape
    base = np.array([0.24, 0.16, 0.10])
    clumps = fbm(rng, h, w, cells=(32, 16, 8, 4, 2), persistence=0.75)
    grains = (value_noise(rng, h, w, 2) > 0.9).astype(np.float32)
    img = base * (1.0 + 0.3 * clumps + 0.8 * grains)[..., None]
    return _finish(img)


def speckle_texture(rng: np.random.Generator, shape=(512, 512), grey: float = 0.45, contrast: float = 0.25) -> np.ndarray:
    """Grey surface with a fine speckle (turntable top; the generic textured test disc)."""
    h, w = shape
    n = fbm(rng, h, w, cells=(32, 8, 4, 2), persistence=0.9)
    tint = np.array([1.0, 1.0, 1.04])
    return _finish(grey * tint * (1.0 + contrast * n)[..., None])


def plain_texture(rgb, rng: np.random.Generator | None = None, shape=(64, 64), variation: float = 0.01) -> np.ndarray:
    """Almost uniform colour (the backdrop): a faint, very low-frequency shading only."""
    h, w = shape
    img = np.broadcast_to(np.asarray(rgb, np.float32), (h, w, 3)).copy()
    if rng is not None and variation > 0:
        img *= (1.0 + variation * fbm(rng, h, w, cells=(32, 16)))[..., None]
    return _finish(img)


BACKDROP_RGB = (0.70, 0.74, 0.80)  # light grey-blue
