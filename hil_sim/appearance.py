"""Appearance randomisation of rendered images: what a camera and a real scene add to the simulator's plots.

A colour classifier fitted to one renderer's look learns that look: its white balance, its linear
response, its one soil, and that nothing white, grey or blue is ever in view. Real photographs
differ in all of these, so the segmentation models learn from renders passed through ``randomise``,
which draws a fresh look per render and changes pixels only (geometry and labels of the plants stay
the scene's own). Every range is written here, in RANGES.

What a look does, in this order (the camera's own order: scene, then optics, then sensor, then
encoding):

- background: the soil is kept, or replaced by dark or light cloth (a plant photographed on a
  table), the cloth taking the soil's illumination (sun, shadows) from a blurred copy of it;
- objects pasted over the image, labelled not plant: labels (white, grey, blue, red, black; with
  dark print), pots (terracotta, black, blue, grey, white; a shading gradient), cloth patches;
  all lit at the render's white level times a shade factor, so white ones saturate in full sun;
- exposure (a gain), white balance (R and B gains against G), a Gaussian blur (focus, motion), noise
  (sensor), a tone curve ``255 (x / 255) ** (1 / gamma)``, and JPEG compression.

``photometric`` is the camera part alone, for stereo pairs (the same look in both cameras, the right
one a little brighter or darker, independent noise): pasting objects into both views would need
their geometry. Deterministic in the generator given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from protocol import labels as L

# Each range is sampled uniformly (``log``: uniformly in the logarithm).
RANGES = {
    "exposure_gain": (0.6, 1.6),  # log; on top of the render's own exposure
    "white_balance_gain": (0.72, 1.38),  # log; R and B each, G = 1 (R x1.12 / B x0.88 is a mild cast)
    "gamma": (0.75, 2.2),  # log; 1: the renderer's linear response, 2.2: an sRGB-like camera
    "blur_sigma_px": (0.0, 1.6),  # a quarter of the looks are sharp (0)
    "noise_dn": (0.0, 6.0),  # Gaussian, before the tone curve
    "jpeg_quality": (55, 95),  # half of the looks are JPEG-compressed
    "right_camera_gain": (0.92, 1.08),  # photometric(): the right camera against the left
    "background": {"soil": 0.4, "dark_cloth": 0.35, "light_cloth": 0.25},
    "dark_cloth_albedo": (0.02, 0.12),
    "light_cloth_albedo": (0.45, 0.95),
    "cloth_tint": 0.15,  # at most this chroma (share of the value), any hue
    "objects": (0, 7),  # pasted per image (inclusive)
    "object_size": (0.03, 0.22),  # of the image's shorter side
    "object_shade": (0.25, 1.15),  # light on an object, of the white level
}
LABEL_COLOURS = {"white": (0.92, 0.92, 0.92), "light grey": (0.7, 0.7, 0.7), "grey": (0.4, 0.4, 0.4),
                 "blue": (0.12, 0.25, 0.75), "sky blue": (0.45, 0.65, 0.9), "red": (0.7, 0.1, 0.1),
                 "black": (0.04, 0.04, 0.04)}
POT_COLOURS = {"terracotta": (0.55, 0.3, 0.2), "black": (0.05, 0.05, 0.05), "blue": (0.1, 0.22, 0.6),
               "grey": (0.35, 0.36, 0.38), "white": (0.85, 0.85, 0.83)}


@dataclass
class Look:
    """One draw of the camera part of the appearance."""

    exposure_gain: float = 1.0
    white_balance: tuple = (1.0, 1.0, 1.0)  # R, G, B gains
    gamma: float = 1.0
    blur_sigma_px: float = 0.0
    noise_dn: float = 0.0
    jpeg_quality: int | None = None
    right_camera_gain: float = 1.0
    extra: dict = field(default_factory=dict)

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Look:
        def logu(lo_hi):
            return float(np.exp(rng.uniform(np.log(lo_hi[0]), np.log(lo_hi[1]))))

        r, b = logu(RANGES["white_balance_gain"]), logu(RANGES["white_balance_gain"])
        blur = 0.0 if rng.random() < 0.25 else float(rng.uniform(*RANGES["blur_sigma_px"]))
        jpeg = int(rng.integers(RANGES["jpeg_quality"][0], RANGES["jpeg_quality"][1] + 1)) if rng.random() < 0.5 else None
        return cls(logu(RANGES["exposure_gain"]), (r, 1.0, b), logu(RANGES["gamma"]), blur,
                   float(rng.uniform(*RANGES["noise_dn"])), jpeg, float(rng.uniform(*RANGES["right_camera_gain"])))

    def apply(self, rgb: np.ndarray, rng: np.random.Generator, gain: float = 1.0) -> np.ndarray:
        """The camera part on an RGB uint8 image (gain: a further exposure factor, e.g. the right camera's)."""
        x = np.asarray(rgb, np.float32) * (self.exposure_gain * gain) * np.asarray(self.white_balance, np.float32)
        if self.blur_sigma_px > 0:
            x = cv2.GaussianBlur(x, (0, 0), self.blur_sigma_px)
        if self.noise_dn > 0:
            x += self.noise_dn * rng.standard_normal(x.shape, dtype=np.float32)
        x = 255.0 * (np.clip(x, 0, 255) / 255.0) ** (1.0 / self.gamma)
        out = np.rint(x).astype(np.uint8)
        if self.jpeg_quality is not None:
            _, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
        return out


def _cloth(rng, shape, albedo: float, white_dn: float) -> np.ndarray:
    """(h, w, 3) float cloth of one tinted colour: weave grain and a few soft folds, at the white level."""
    h, w = shape
    tint = rng.normal(size=3)
    tint -= tint.mean()
    tint *= rng.uniform(0, RANGES["cloth_tint"]) / (np.abs(tint).max() + 1e-9)
    colour = albedo * (1.0 + tint)
    grain = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 0.7)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ang, period = rng.uniform(0, np.pi), rng.uniform(0.2, 0.8) * max(h, w)
    folds = np.sin((xx * np.cos(ang) + yy * np.sin(ang)) * 2 * np.pi / period + rng.uniform(0, 2 * np.pi))
    shade = 1.0 + 0.08 * grain + 0.15 * folds
    return white_dn * colour[None, None, :] * shade[..., None]


def _illumination(rgb: np.ndarray, soil: np.ndarray) -> np.ndarray:
    """(h, w) light on the ground as a share of its brightest level, from the soil pixels blurred (shadows kept)."""
    luma = np.asarray(rgb, np.float32).mean(axis=2)
    m = soil.astype(np.float32)
    num = cv2.GaussianBlur(luma * m, (0, 0), 6)
    den = cv2.GaussianBlur(m, (0, 0), 6)
    light = num / np.maximum(den, 1e-3)
    ref = float(np.percentile(luma[soil], 90)) if soil.any() else 1.0
    return np.clip(light / max(ref, 1.0), 0.0, 1.2)


def _shape_mask(rng, shape, kind: str) -> np.ndarray:
    h, w = shape
    size = rng.uniform(*RANGES["object_size"]) * min(h, w)
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    m = np.zeros((h, w), np.uint8)
    if kind == "label":
        a, b = size, size * rng.uniform(0.3, 0.8)
        box = cv2.boxPoints(((cx, cy), (a, b), rng.uniform(0, 180)))
        cv2.fillPoly(m, [np.round(box).astype(np.int32)], 1)
    elif kind == "pot":
        cv2.ellipse(m, (int(cx), int(cy)), (int(size / 2), int(size / 2 * rng.uniform(0.4, 1.0))),
                    rng.uniform(0, 180), 0, 360, 1, -1)
    else:  # cloth patch: a random convex-ish polygon
        n = int(rng.integers(4, 8))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = size * rng.uniform(0.5, 1.5, n)
        pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1)
        cv2.fillPoly(m, [np.round(pts).astype(np.int32)], 1)
    return m > 0


def paste_objects(img: np.ndarray, labels: np.ndarray, rng: np.random.Generator, white_dn: float,
                  n: int | None = None) -> None:
    """Paste n (default: drawn) non-plant objects into a float image in place; their labels become POT or
    BACKGROUND (not plant)."""
    h, w = labels.shape
    n = int(rng.integers(RANGES["objects"][0], RANGES["objects"][1] + 1)) if n is None else n
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(n):
        kind = str(rng.choice(["label", "pot", "cloth"], p=[0.45, 0.3, 0.25]))
        m = _shape_mask(rng, (h, w), kind)
        if not m.any():
            continue
        light = white_dn * rng.uniform(*RANGES["object_shade"])
        if kind == "cloth":
            albedo = (rng.uniform(*RANGES["dark_cloth_albedo"]) if rng.random() < 0.5
                      else rng.uniform(*RANGES["light_cloth_albedo"]))
            img[m] = _cloth(rng, (h, w), albedo, light)[m]
            labels[m] = L.BACKGROUND
            continue
        table = LABEL_COLOURS if kind == "label" else POT_COLOURS
        colour = np.asarray(table[str(rng.choice(list(table)))]) * rng.uniform(0.9, 1.1, 3)
        ang = rng.uniform(0, 2 * np.pi)
        ramp = (xx * np.cos(ang) + yy * np.sin(ang)) / max(h, w)
        ramp = 1.0 - rng.uniform(0, 0.5) * (ramp - ramp[m].min()) / max(np.ptp(ramp[m]), 1e-6)
        px = light * colour[None, :] * ramp[m][:, None]
        if kind == "label" and rng.random() < 0.6:  # dark print
            ink = (cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.5) > 0.52)[m]
            px[ink] *= 0.1
        img[m] = px
        labels[m] = L.POT if kind == "pot" else L.BACKGROUND


def randomise(rgb: np.ndarray, labels: np.ndarray, rng: np.random.Generator, white_dn: float,
              look: Look | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """(image, labels, description) of one render under a freshly drawn appearance; inputs are not changed.

    white_dn: the render's white level (DN of a white surface in full light), which lights the cloth and
    the pasted objects."""
    img = np.asarray(rgb, np.float32).copy()
    lab = np.asarray(labels).copy()
    bg = str(rng.choice(list(RANGES["background"]), p=list(RANGES["background"].values())))
    soil = lab == L.SOIL
    if bg != "soil" and soil.any():
        albedo = rng.uniform(*RANGES[f"{bg}_albedo"])
        cloth = _cloth(rng, lab.shape, albedo, white_dn) * _illumination(rgb, soil)[..., None]
        img[soil] = cloth[soil]
    paste_objects(img, lab, rng, white_dn)
    look = Look.draw(rng) if look is None else look
    out = look.apply(np.clip(img, 0, 255).astype(np.uint8), rng)
    desc = {"background": bg, "exposure_gain": look.exposure_gain, "white_balance": list(look.white_balance),
            "gamma": look.gamma, "blur_sigma_px": look.blur_sigma_px, "noise_dn": look.noise_dn,
            "jpeg_quality": look.jpeg_quality}
    return out, lab, desc


def photometric(left: np.ndarray, right: np.ndarray, rng: np.random.Generator,
                look: Look | None = None) -> tuple[np.ndarray, np.ndarray, Look]:
    """(left, right, look): the camera part of one drawn look on both images of a stereo pair."""
    look = Look.draw(rng) if look is None else look
    return look.apply(left, rng), look.apply(right, rng, gain=look.right_camera_gain), look


# The mild change of appearance the simulator's accuracy figures are checked under.
MILD = Look(white_balance=(1.12, 1.0, 0.88), gamma=1.25, blur_sigma_px=0.8, noise_dn=3.0, right_camera_gain=1.06)
