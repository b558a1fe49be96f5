"""The simulated scenes' second look: other leaves, another soil and other light, for checking that what the
analyses measure does not hold only for the appearance they were built and trained on.

Every scene generator takes ``look`` ("main": the scene as it always was, bit for bit; "second": the same kind of
scene in another appearance, drawn from the seed). Nothing here is seen by any training script or by a choice of
method or setting: the second look is only ever scored.

What the second look changes, and why each range lies outside what the models were trained on:

- Camera and light (``CameraLook``, every kind): a warm white balance, R x1.42..1.55 and B x0.62..0.70 (G x1);
  a tone curve 255 (x / 255) ** 1.50..1.70 (darker mid-tones); a Gaussian blur of sigma 1.7..2.2 px; added
  noise of 9..12 DN; the right camera 9..12 % brighter than the left. The row keypoint network's augmentation
  (analysis/row/heatmap_train.py) draws each channel's gain in 0.8..1.25, the exponent in 0.7..1.45, blur
  sigma 0.3..1.4 px and noise 0..8 DN, the same for both cameras; the segmenters' appearance randomisation
  (hil_sim/appearance.py) R and B gains in 0.72..1.38, exponents 1 / 2.2 .. 1 / 0.75 (0.45..1.33), blur up
  to 1.6 px, noise up to 6 DN and the right camera within +-8 %; the canopy segmenter's renders
  (hil_sim.canopy.training_renders) and the seedling and turntable colour windows (analysis/segment.py)
  otherwise saw the renderer's neutral camera only.
- Canopy light: a low sun, 12..22 deg above the horizon (training renders 25..70 deg, benchmark plots
  30..65 deg), 30..50 klux, and glossier leaves (specular 0.35, shininess 12: broad bright highlights; the main
  look 0.12 and 30).
- Leaf colour (``Restyler``): each leaf texture in one of three colours, keeping the main texture's veins and
  grain: yellow-green (hue ~70 deg), blue-green (glaucous, hue ~145 deg) or dark with purple veins and patches
  (anthocyanin). The main looks' leaves are mid-green, hue 95..110 deg (the canopy's lower leaves also
  senescent yellow, ~65 deg, at lower saturation); no model saw blue-green or purple-veined leaves. Stems turn
  olive.
- Soil: sand (light, 0.55..0.70 albedo), peat (near black), gravel (grey stones) or bark mulch, one per scene;
  every main look and every training render has the same dark brown soil (hil_sim.textures.soil_texture);
  the appearance randomisation's cloths are plain weaves of low chroma (at most 0.15), which sand, peat
  and mulch exceed; gravel's greys lie in the light cloth's range, but as stones with dark joints.
- Leaf shapes, where the generator allows: canopy blades lanceolate, widest at a third of their length and
  pointed (the main wheat strap is parallel-sided); turntable leaves obovate with serrated margins (main:
  smooth lanceolate); seedling blades with coarse teeth, amplitude 0.06..0.10 of the half-width in 8..13 teeth
  (the shape classifier's training blades, tests/train_leaf_shape.py: 0.006..0.02 in 14..29); maize blades
  1.4..1.7x broader (at most 11 cm) and folded into a deeper V, cup 0.25..0.40 of the half-width (main: 0.10..0.13
  of their length, at most 7.5 cm, cup 0.05..0.15, which is all the row keypoint network was trained on).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from hil_sim import textures as tex
from protocol import labels as L

LOOKS = ("main", "second")

# camera and light
WB_RED_GAIN = (1.42, 1.55)
WB_BLUE_GAIN = (0.62, 0.70)
TONE_EXPONENT = (1.50, 1.70)
BLUR_SIGMA_PX = (1.7, 2.2)
NOISE_DN = (9.0, 12.0)
RIGHT_GAIN = (1.09, 1.12)
CANOPY_SUN_ELEVATION_DEG = (12.0, 22.0)
CANOPY_SUN_LUX = (30_000.0, 50_000.0)
CANOPY_SPECULAR, CANOPY_SHININESS = 0.35, 12.0

# leaf colours (albedo) and the other soils
LEAF_COLOURS = {"yellow_green": (0.40, 0.47, 0.09), "blue_green": (0.12, 0.32, 0.21),
                "purple_tinged": (0.17, 0.18, 0.10)}
ANTHOCYANIN_RGB = (0.30, 0.09, 0.22)
STEM_RGB = (0.27, 0.31, 0.12)
SOILS = ("sand", "peat", "gravel", "mulch")
SEEDLING_TOOTH_AMPLITUDE = (0.06, 0.10)
SEEDLING_TEETH = (8, 13)
MAIZE_WIDTH_GAIN = (1.4, 1.7)
MAIZE_MAX_WIDTH_M = 0.11
MAIZE_CUP = (0.25, 0.40)


def check(look: str) -> str:
    """The look's name, or a one-line error."""
    if look not in LOOKS:
        raise ValueError(f"look {look!r}: one of {', '.join(LOOKS)}")
    return look


# ---------------------------------------------------------------- camera and light

@dataclass(frozen=True)
class CameraLook:
    """A camera's appearance applied to the rendered 8-bit image: white balance, gamma, blur, noise, and the
    right camera's brightness against the left's."""

    gains: tuple[float, float, float]
    gamma: float
    blur_sigma_px: float
    noise_dn: float
    right_gain: float

    @classmethod
    def second(cls, seed: int) -> CameraLook:
        rng = np.random.default_rng([seed, 9201])
        red, blue = rng.uniform(*WB_RED_GAIN), rng.uniform(*WB_BLUE_GAIN)
        gamma = rng.uniform(*TONE_EXPONENT)
        return cls((float(red), 1.0, float(blue)), float(gamma), float(rng.uniform(*BLUR_SIGMA_PX)),
                   float(rng.uniform(*NOISE_DN)), float(rng.uniform(*RIGHT_GAIN)))

    def apply(self, image: np.ndarray, camera: int, rng: np.random.Generator) -> np.ndarray:
        """The uint8 RGB image of camera 0 (left) or 1 (right) through this look."""
        x = image.astype(np.float32) * np.asarray(self.gains, np.float32)
        if camera == 1:
            x *= self.right_gain
        x = 255.0 * (np.clip(x, 0.0, 255.0) / 255.0) ** self.gamma
        x = cv2.GaussianBlur(x, (0, 0), self.blur_sigma_px)
        x += self.noise_dn * rng.standard_normal(x.shape, dtype=np.float32)
        return np.rint(np.clip(x, 0, 255)).astype(np.uint8)


def canopy_light(seed: int) -> dict:
    """The second look's sun over a canopy plot: low, weaker, any azimuth (CanopyScene.generate keywords)."""
    rng = np.random.default_rng([seed, 9202])
    return {"sun_elevation_deg": float(rng.uniform(*CANOPY_SUN_ELEVATION_DEG)),
            "sun_azimuth_deg": float(rng.uniform(0, 360)), "sun_lux": float(rng.uniform(*CANOPY_SUN_LUX))}


# ---------------------------------------------------------------- textures

def _detail(texture: np.ndarray) -> np.ndarray:
    """A texture's brightness relative to its mean (its veins, streaks and grain)."""
    lum = texture @ np.array([0.30, 0.59, 0.11], np.float32)
    return lum / max(float(lum.mean()), 1e-6)


def leaf_texture(texture: np.ndarray, colour: str, rng: np.random.Generator) -> np.ndarray:
    """A main leaf texture in one of LEAF_COLOURS: its detail kept (a little stronger), a new mottle; the
    purple-tinged leaf gets anthocyanin in its veins and in patches."""
    h, w = texture.shape[:2]
    detail = 1.0 + 1.3 * (_detail(texture) - 1.0)
    mottle = tex.fbm(rng, h, w, cells=(24, 12, 6))
    base = np.asarray(LEAF_COLOURS[colour], np.float32) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    img = base * (detail * (1.0 + 0.10 * mottle))[..., None]
    if colour == "purple_tinged":
        veins = np.clip((_detail(texture) - 1.05) / 0.15, 0.0, 1.0)
        patches = np.clip(tex.fbm(rng, h, w, cells=(32, 16)) - 0.6, 0.0, 1.0)
        tinge = np.clip(0.8 * veins + 0.6 * patches, 0.0, 0.85)[..., None]
        img = img * (1 - tinge) + np.asarray(ANTHOCYANIN_RGB, np.float32) * tinge
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def stem_texture(texture: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    base = np.asarray(STEM_RGB, np.float32) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    return np.clip(base * _detail(texture)[..., None], 0.0, 1.0).astype(np.float32)


def soil_texture(kind: str, shape, rng: np.random.Generator) -> np.ndarray:
    """Sand, peat, gravel or bark mulch, textured down to 2-texel cells (stereo needs it)."""
    h, w = shape[:2]
    grain = tex.fbm(rng, h, w, cells=(4, 2), persistence=0.8)
    if kind == "sand":
        base = np.array([0.66, 0.56, 0.40], np.float32) * rng.uniform(0.85, 1.05)
        ripples = tex.fbm(rng, h, w, cells=(64, 32, 16), aspect=3.0)
        dark = (tex.value_noise(rng, h, w, 2) > 0.92).astype(np.float32)
        img = base * (1.0 + 0.06 * ripples + 0.10 * grain - 0.35 * dark)[..., None]
    elif kind == "peat":
        base = np.array([0.11, 0.08, 0.06], np.float32)
        fibres = np.clip(tex.fbm(rng, h, w, cells=(16, 8, 4), aspect=6.0) - 1.0, 0.0, None)
        clumps = tex.fbm(rng, h, w, cells=(32, 16, 8))
        img = base * (1.0 + 0.25 * clumps + 0.25 * grain)[..., None] + np.array([0.20, 0.14, 0.08]) * fibres[..., None]
    elif kind == "gravel":
        stones = tex.value_noise(rng, h, w, 10)
        shade = tex.value_noise(rng, h, w, 10)
        gap = np.clip(1.0 - np.abs(stones - 0.5) * 8, 0.0, 1.0) ** 2  # dark joints between stones
        grey = 0.35 + 0.30 * shade
        tint = np.array([1.0, 0.98, 0.94], np.float32)
        img = (grey[..., None] * tint) * (1.0 + 0.08 * grain)[..., None] * (1 - 0.7 * gap[..., None])
    elif kind == "mulch":
        chips = tex.fbm(rng, h, w, cells=(24, 12, 6), aspect=4.0)
        mix = np.clip(0.5 + 0.6 * chips, 0.0, 1.0)[..., None]
        chip = np.array([0.42, 0.24, 0.12]) * mix + np.array([0.16, 0.09, 0.05]) * (1 - mix)
        img = chip * (1.0 + 0.12 * grain)[..., None]
    else:
        raise ValueError(f"soil {kind!r}: one of {', '.join(SOILS)}")
    return np.clip(img, 0.0, 1.0).astype(np.float32)


class Restyler:
    """Gives a scene's textures their second look, one replacement per texture (a pooled texture shared by
    many surfaces stays shared): leaves in a drawn colour each, stems olive, the soil one drawn kind."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng([seed, 9203])
        self.soil_kind = SOILS[int(self.rng.integers(len(SOILS)))]
        self._done: dict[int, tuple] = {}  # id -> (original, replacement): the original kept, so ids stay unique

    def texture(self, texture: np.ndarray, label: int) -> np.ndarray:
        if id(texture) in self._done:
            return self._done[id(texture)][1]
        if L.is_leaf(label):
            out = leaf_texture(texture, str(self.rng.choice(list(LEAF_COLOURS))), self.rng)
        elif label == L.STEM:
            out = stem_texture(texture, self.rng)
        elif label == L.SOIL:
            out = soil_texture(self.soil_kind, texture.shape, self.rng)
        else:
            out = texture
        self._done[id(texture)] = (texture, out)
        return out

    def leaves(self, textures: list) -> list:
        return [self.texture(t, L.leaf(0)) for t in textures]

    def surfaces(self, surfaces: list) -> list:
        """The same surfaces with their textures replaced in place; returns them."""
        for s in surfaces:
            s.texture = self.texture(s.texture, s.label)
        return surfaces


# ---------------------------------------------------------------- leaf shapes

CANOPY_STRAP_MEAN = 0.8463931602469036  # mean half-width (max 1) of hil_sim.canopy's main strap blade


def _lanceolate(s: np.ndarray) -> np.ndarray:
    s = np.asarray(s, float)
    rise = 0.3 + 0.7 * np.sin(np.clip(s / 0.33, 0.0, 1.0) * np.pi / 2)
    tip = np.clip((1.0 - s) / 0.67, 0.0, 1.0) ** 1.3
    return np.where(s < 0.33, rise, tip)


_CANOPY_WIDTH = float(CANOPY_STRAP_MEAN / _lanceolate(np.linspace(0.0, 1.0, 2001)).mean())


def canopy_outline(s: np.ndarray) -> np.ndarray:
    """Half-width along a lanceolate blade: narrow at the base, widest at a third, a long pointed tip;
    widened (to ~1.58 x the strap's width) so that a blade keeps the main strap's area, hence the plot its LAI."""
    return _lanceolate(s) * _CANOPY_WIDTH


def obovate_serrated_outline(s: np.ndarray) -> np.ndarray:
    """Half-width along an obovate leaf with serrated margins (9 teeth), max 1."""
    s = np.asarray(s, float)
    base = 0.08

    def g(x):
        raw = x**1.3 * (1 - x) ** 0.6
        return base * (1 - x) + (1 - base) * raw / raw.max()

    saw = 1.0 + 0.08 * (2 * np.abs((s * 9.0) % 1.0 - 0.5) - 0.5) * (s > 0.1)
    xs = np.linspace(0, 1, 2001)
    return g(s) * saw / (g(xs) * (1.0 + 0.04)).max()


def seedling_teeth(n_teeth: int, tooth_amp: float) -> tuple[int, float]:
    """The second look's coarse teeth from the main draws (same random stream): 14..29 teeth of 0.006..0.02
    become 8..13 of 0.06..0.10."""
    lo, hi = SEEDLING_TEETH
    n = lo + round((n_teeth - 14) / 15 * (hi - lo))
    a0, a1 = SEEDLING_TOOTH_AMPLITUDE
    amp = a0 + (tooth_amp - 0.006) / 0.014 * (a1 - a0)
    return min(max(n, lo), hi), float(np.clip(amp, a0, a1))


def maize_blade(leaf, rng: np.random.Generator):
    """A maize leaf of hil_sim.field in the second look: the same midrib (so the same collar, leaf angle and
    keypoints), a broader blade folded into a deeper V."""
    width = min(leaf.width * rng.uniform(*MAIZE_WIDTH_GAIN), MAIZE_MAX_WIDTH_M)
    return replace(leaf, width=float(width), cup=float(rng.uniform(*MAIZE_CUP)))
