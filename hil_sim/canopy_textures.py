"""The wheat canopy scene's textures: blades, ears, culms and field soil, drawn from the scene's random stream."""

from __future__ import annotations

import numpy as np

from hil_sim import textures as tex


def wheat_leaf_texture(rng: np.random.Generator, yellow: bool = False, shape=(48, 256)) -> np.ndarray:
    """Green (or senescent yellow-green) blade with parallel veins along u and fine grain."""
    h, w = shape
    base = (np.array([0.34, 0.36, 0.12]) if yellow else np.array([0.13, 0.31, 0.07])) * rng.uniform(0.85, 1.15, 3)
    streaks = tex.fbm(rng, h, w, cells=(6, 3, 2), aspect=12.0)
    mottle = tex.fbm(rng, h, w, cells=(24, 12, 6))
    grain = tex.fbm(rng, h, w, cells=(3, 2), persistence=0.8)
    img = base * (1.0 + 0.12 * streaks + 0.14 * mottle + 0.08 * grain)[..., None]
    v = (np.arange(h) + 0.5) / h
    midrib = np.exp(-((np.abs(v - 0.5) / 0.06) ** 2))[:, None, None]
    img = img * (1 - 0.4 * midrib) + np.array([0.40, 0.52, 0.25]) * 0.4 * midrib
    return np.clip(img, 0, 1).astype(np.float32)


def spike_texture(rng: np.random.Generator, shape=(128, 64)) -> np.ndarray:
    """Pale yellow-green ear with spikelet bands (v along the ear)."""
    h, w = shape
    base = np.array([0.50, 0.56, 0.28]) * rng.uniform(0.9, 1.1, 3)
    bands = 0.5 + 0.5 * np.sin(np.arange(h) / h * 2 * np.pi * 14)[:, None]
    grain = tex.fbm(rng, h, w, cells=(8, 4, 2))
    img = base * (0.85 + 0.2 * bands + 0.1 * grain)[..., None]
    return np.clip(img, 0, 1).astype(np.float32)


def culm_texture(rng: np.random.Generator) -> np.ndarray:
    return tex.stem_texture(rng, (64, 16))


def field_soil_texture(rng: np.random.Generator, shape=(512, 512)) -> np.ndarray:
    """Field soil: brown clods, cracks, light stones and bits of straw."""
    img = tex.soil_texture(rng, shape)
    h, w = shape
    stones = (tex.value_noise(rng, h, w, 6) > 0.93).astype(np.float32)
    cracks = np.clip(1 - np.abs(tex.fbm(rng, h, w, cells=(48, 24))) * 4, 0, 1) ** 3
    img = img * (1 - 0.5 * cracks[..., None]) + np.array([0.42, 0.38, 0.32]) * 0.6 * stones[..., None]
    return np.clip(img, 0, 1).astype(np.float32)
