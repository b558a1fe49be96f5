"""Auto-exposure for a stereo pair: one shared setting from the saturated share and the plant mid-tone.

Why this shape:

- Paper 000 proposes cutting the integration time when more than 3 % of the pixels saturate; it
  gives no target level or step rule, so those are ours. We aim the *plant's* mid-tone (the
  region the analysis needs) at a target and keep the saturated share under the limit.
- Image brightness is linear in exposure * gain * strobe level (`brightness` below), so the
  controller works on that one product in the log domain and takes the whole step to the target
  at once (dead-beat): a 10x change in light is corrected in one frame when the frame measures
  it, two when the first frame is clipped (a hard cut, then the exact step).
- A clipped frame hides how bright the scene is, so the mid-tone is only trusted while its own
  region is mostly unclipped; otherwise the cut is derived from the share of clipped pixels.
- The bright tail (e.g. a white backdrop behind the plant) sets how far the plant may be
  brightened: the ratio of the tail quantile to the mid-tone is a property of the scene, so it is
  remembered from unclipped frames and caps the target with headroom for the dead band.
- A dead band (hold while the error is small) and a step limit keep slow light changes (passing
  clouds) from making it hunt: every change goes towards the target, none overshoots.
- Actuators in a fixed ladder, dark to bright: gain below nominal, strobe level, exposure (up to
  the motion-blur bound from the vehicle speed), gain above nominal. Exposure therefore moves
  first; at its lower limit the strobe is dimmed, then the gain lowered; at its upper limit the
  gain rises. Because the ladder is one continuous map from brightness to settings, the
  actuators never fight each other.
- Both cameras get the same setting (stereo matching wants equal brightness), taken from the
  camera that needs it darker, so neither saturates beyond the limit.

Pure and deterministic, no I/O: the caller measures (`ExposureStats.from_image`), calls `update`
and applies and logs the decision (`as_record()`, topic `/rig/exposure/<name>`). The plant mask
is passed in by the caller (device/ does not import analysis/).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SATURATED_DN = 254  # a pixel with any channel at or above this is saturated
LUMA_WEIGHTS = np.array([0.299, 0.587, 0.114], np.float32)  # Rec. 601
MIN_PLANT_PIXELS = 50  # fewer plant pixels than this: use the whole image for the mid-tone


def motion_blur_exposure_limit_s(speed_m_s: float, pixel_footprint_m: float, blur_px_max: float = 1.0) -> float:
    """Longest exposure that smears a point by at most blur_px_max pixels at this speed (inf when still)."""
    if speed_m_s < 0 or blur_px_max <= 0:
        raise ValueError("speed must be >= 0 and blur_px_max > 0")
    if speed_m_s == 0:
        return math.inf
    if not pixel_footprint_m or pixel_footprint_m <= 0:
        raise ValueError("a moving rig needs pixel_footprint_m (size of one pixel on the plant, m)")
    return blur_px_max * pixel_footprint_m / speed_m_s


@dataclass(frozen=True)
class ExposureStats:
    """What the controller needs from one camera's frame."""

    saturated_share: float  # share of all pixels with any channel >= SATURATED_DN
    midtone: float  # median luminance (DN) of the mid-tone region
    midtone_region: str  # "plant" or "image" (no plant mask, or too few plant pixels)
    region_saturated_share: float  # share of the mid-tone region's pixels that are saturated
    image_midtone: float  # median luminance of the whole image (the fallback's scale)
    max_channel_histogram: tuple[int, ...]  # 256 counts of each pixel's brightest channel
    pixels: int

    @classmethod
    def from_image(cls, rgb: np.ndarray, plant_mask: np.ndarray | None = None) -> ExposureStats:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError("expected an HxWx3 uint8 RGB image")
        max_channel = rgb.max(axis=2)
        saturated = max_channel >= SATURATED_DN
        luma = rgb.astype(np.float32) @ LUMA_WEIGHTS
        image_midtone = float(np.median(luma))
        if plant_mask is not None and int(np.count_nonzero(plant_mask)) >= MIN_PLANT_PIXELS:
            mask = plant_mask.astype(bool)
            midtone, region = float(np.median(luma[mask])), "plant"
            region_saturated = float(np.mean(saturated[mask]))
        else:
            midtone, region = image_midtone, "image"
            region_saturated = float(np.mean(saturated))
        hist = np.bincount(max_channel.ravel(), minlength=256)
        return cls(float(np.mean(saturated)), midtone, region, region_saturated, image_midtone,
                   tuple(int(c) for c in hist), int(max_channel.size))

    def max_channel_quantile(self, q: float) -> int:
        """Smallest DN at or below which a share q of the pixels' brightest channel lies."""
        cdf = np.cumsum(self.max_channel_histogram)
        return int(np.searchsorted(cdf, q * cdf[-1], side="left"))

    def as_record(self) -> dict:
        return {
            "saturated_share": self.saturated_share,
            "midtone": self.midtone,
            "midtone_region": self.midtone_region,
            "region_saturated_share": self.region_saturated_share,
            "image_midtone": self.image_midtone,
            "max_channel_p50_p90_p99": [self.max_channel_quantile(q) for q in (0.5, 0.9, 0.99)],
            "max_channel_histogram": list(self.max_channel_histogram),
            "pixels": self.pixels,
        }

    @classmethod
    def from_record(cls, rec: dict) -> ExposureStats:
        return cls(rec["saturated_share"], rec["midtone"], rec["midtone_region"], rec["region_saturated_share"],
                   rec["image_midtone"], tuple(rec["max_channel_histogram"]), rec["pixels"])


@dataclass(frozen=True)
class ExposureDecision:
    """The one setting for both cameras of the pair, why, and everything it was computed from."""

    exposure_s: float
    gain: float
    dimming: float  # strobe/LED output level, 0..1
    reason: str
    inputs: dict = field(default_factory=dict)

    @property
    def brightness(self) -> float:
        return self.exposure_s * self.gain * self.dimming

    def as_record(self) -> dict:
        """JSON-able dict for the log (topic /rig/exposure/<name>)."""
        return {"exposure_s": self.exposure_s, "gain": self.gain, "dimming": self.dimming,
                "reason": self.reason, "inputs": self.inputs}


class AutoExposure:
    """Stateful pair controller: call `update` once per stereo frame with both cameras' stats."""

    def __init__(self, *, target_midtone: float = 100.0, max_saturated_share: float = 0.03,
                 exposure_limits_s: tuple[float, float] = (20e-6, 10e-3),
                 speed_m_s: float = 0.0, pixel_footprint_m: float | None = None, blur_px_max: float = 1.0,
                 gain_limits: tuple[float, float] = (1.0, 16.0), nominal_gain: float = 1.0,
                 dimming_limits: tuple[float, float] = (0.05, 1.0),
                 dead_band: float = 0.05, saturation_headroom: float = 1.12,
                 max_step_ratio: float = 16.0, dark_midtone_dn: float = 4.0,
                 initial: tuple[float, float, float] | None = None):
        """target_midtone: plant mid-tone (DN) to aim at; max_saturated_share: paper 000's 3 %.
        speed_m_s, pixel_footprint_m, blur_px_max: the motion-blur bound on exposure.
        dead_band: relative error held without a change; saturation_headroom: how far the bright
        tail is kept below clipping when it, not the target, limits the brightness (> 1 + dead_band,
        so drift inside the dead band cannot clip it). max_step_ratio: largest change per frame.
        initial: (exposure_s, gain, dimming) the cameras start with (default: exposure mid-range)."""
        if not 0 < target_midtone < SATURATED_DN:
            raise ValueError("target_midtone must be within (0, 254) DN")
        if not (0 < exposure_limits_s[0] <= exposure_limits_s[1]):
            raise ValueError("exposure limits must be 0 < min <= max")
        if not (0 < gain_limits[0] <= nominal_gain <= gain_limits[1]):
            raise ValueError("gain limits must satisfy 0 < min <= nominal <= max")
        if not (0 < dimming_limits[0] <= dimming_limits[1] <= 1):
            raise ValueError("dimming limits must be within (0, 1]")
        if saturation_headroom <= 1 + dead_band:
            raise ValueError("saturation_headroom must exceed 1 + dead_band")
        self.target_midtone = float(target_midtone)
        self.max_saturated_share = float(max_saturated_share)
        self.exposure_limits_s = tuple(map(float, exposure_limits_s))
        self.pixel_footprint_m = pixel_footprint_m
        self.blur_px_max = float(blur_px_max)
        self.speed_m_s = float(speed_m_s)
        motion_blur_exposure_limit_s(self.speed_m_s, pixel_footprint_m, blur_px_max)  # validate now
        self.gain_limits = tuple(map(float, gain_limits))
        self.nominal_gain = float(nominal_gain)
        self.dimming_limits = tuple(map(float, dimming_limits))
        self.dead_band = float(dead_band)
        self.saturation_headroom = float(saturation_headroom)
        self.max_step_ratio = float(max_step_ratio)
        self.dark_midtone_dn = float(dark_midtone_dn)
        if initial is None:
            initial = (math.sqrt(self.exposure_limits_s[0] * self.exposure_upper_limit_s()), nominal_gain,
                       self.dimming_limits[1])
        self.exposure_s, self.gain, self.dimming = map(float, initial)
        # Scene memory per camera, learnt from unclipped frames (see the module docstring).
        self._tail_ratio: list[float | None] = [None, None]  # tail quantile / plant mid-tone
        self._plant_to_image: list[float] = [1.0, 1.0]  # plant mid-tone / whole-image mid-tone
        self.frames = 0

    # --- limits and the actuator ladder ---

    def blur_limit_s(self, speed_m_s: float | None = None) -> float:
        speed = self.speed_m_s if speed_m_s is None else speed_m_s
        return motion_blur_exposure_limit_s(speed, self.pixel_footprint_m, self.blur_px_max)

    def exposure_upper_limit_s(self, speed_m_s: float | None = None) -> float:
        """The exposure ceiling: the camera's maximum or the blur bound, never below the minimum."""
        return max(self.exposure_limits_s[0], min(self.exposure_limits_s[1], self.blur_limit_s(speed_m_s)))

    def settings_for(self, brightness: float, exposure_max_s: float) -> tuple[float, float, float, str]:
        """(exposure_s, gain, dimming, which actuator is moving) for a brightness, along the ladder."""
        e_min, e_max = self.exposure_limits_s[0], exposure_max_s
        g_min, g_nom, g_max = self.gain_limits[0], self.nominal_gain, self.gain_limits[1]
        d_min, d_max = self.dimming_limits
        b = min(max(brightness, e_min * g_min * d_min), e_max * g_max * d_max)
        if b >= e_max * g_nom * d_max:  # exposure at its ceiling: gain
            return e_max, b / (e_max * d_max), d_max, "gain (exposure at its upper limit)"
        if b >= e_min * g_nom * d_max:
            return b / (g_nom * d_max), g_nom, d_max, "exposure"
        if b >= e_min * g_nom * d_min:  # exposure at its floor: dim the strobe
            return e_min, g_nom, b / (e_min * g_nom), "dimming (exposure at its lower limit)"
        return e_min, b / (e_min * d_min), d_min, "gain (exposure and dimming at their lower limits)"

    # --- the loop ---

    def update(self, left: ExposureStats, right: ExposureStats, speed_m_s: float | None = None) -> ExposureDecision:
        """The next setting for both cameras from this frame's stats (taken at the current setting)."""
        self.frames += 1
        brightness = self.exposure_s * self.gain * self.dimming
        exposure_max = self.exposure_upper_limit_s(speed_m_s)
        per_camera = [self._desired(i, s, brightness) for i, s in enumerate((left, right))]
        governing = min(range(2), key=lambda i: per_camera[i]["desired_brightness"])
        plan = per_camera[governing]
        ratio = plan["desired_brightness"] / brightness
        ratio = min(max(ratio, 1 / self.max_step_ratio), self.max_step_ratio)
        over_limit = max(left.saturated_share, right.saturated_share) > self.max_saturated_share
        if abs(math.log(ratio)) <= math.log1p(self.dead_band) and not over_limit:
            new_b, reason = brightness, f"hold: within the dead band ({plan['why']})"
        else:
            new_b, reason = brightness * ratio, plan["why"]
        exposure_s, gain, dimming, actuator = self.settings_for(new_b, exposure_max)
        if new_b != brightness:
            reached = exposure_s * gain * dimming
            if abs(math.log(reached / new_b)) > 1e-9:
                actuator += f", at the limit of all actuators (wanted x{new_b / brightness:.3g})"
            reason = f"{reason}; {'darker' if new_b < brightness else 'brighter'} x{reached / brightness:.3g} via {actuator}"
        inputs = {
            "frame": self.frames,
            "left": left.as_record(), "right": right.as_record(),
            "previous": {"exposure_s": self.exposure_s, "gain": self.gain, "dimming": self.dimming},
            "speed_m_s": self.speed_m_s if speed_m_s is None else speed_m_s,
            "exposure_upper_limit_s": exposure_max,
            "blur_limit_s": self.blur_limit_s(speed_m_s) if math.isfinite(self.blur_limit_s(speed_m_s)) else None,
            "target_midtone": self.target_midtone, "max_saturated_share": self.max_saturated_share,
            "per_camera": per_camera, "governing_camera": ("left", "right")[governing],
        }
        self.exposure_s, self.gain, self.dimming = exposure_s, gain, dimming
        return ExposureDecision(exposure_s, gain, dimming, reason, inputs)

    def _desired(self, cam: int, s: ExposureStats, brightness: float) -> dict:
        """The brightness this camera alone would want, with the reasoning, for the decision log."""
        m = self.max_saturated_share
        # Plant mid-tone, or the image's scaled by the plant/image ratio last seen (a dark or clipped
        # plant is not found by colour segmentation).
        estimate = s.midtone if s.midtone_region == "plant" else s.image_midtone * self._plant_to_image[cam]
        clipped_region = s.region_saturated_share >= 0.25 or s.midtone >= SATURATED_DN - 4
        tail_q = s.max_channel_quantile(1 - 0.8 * m)
        tail_clipped = tail_q >= SATURATED_DN
        out = {"midtone_estimate": estimate, "tail_quantile_dn": tail_q}
        if clipped_region:
            # The mid-tone is hidden: cut by an amount that grows with the clipped share (up to the step limit).
            share = max(s.saturated_share, s.region_saturated_share)
            frac = min(max((share - m) / (1 - m), 0.1), 1.0)
            cut = 1 + (self.max_step_ratio - 1) * frac
            return {**out, "desired_brightness": brightness / cut,
                    "why": f"saturated: mid-tone clipped ({share:.1%} of pixels), hard cut /{cut:.3g}"}
        if estimate < self.dark_midtone_dn:
            up = self.max_step_ratio if tail_q <= 0 else min(self.max_step_ratio, SATURATED_DN / (tail_q + 1))
            return {**out, "desired_brightness": brightness * up, "why": "too dark to measure: step up"}
        # Learn the scene's shape from this frame where it can be trusted.
        if estimate >= 20:
            if s.midtone_region == "plant" and 20 <= s.image_midtone < SATURATED_DN - 4:
                self._plant_to_image[cam] = s.midtone / s.image_midtone
            if not tail_clipped:
                self._tail_ratio[cam] = tail_q / estimate
        tail_ratio = self._tail_ratio[cam] or 0.0
        if tail_clipped:  # the tail is at least at the clip level: a lower bound for its ratio
            tail_ratio = max(tail_ratio, SATURATED_DN / estimate)
        target = self.target_midtone
        why = "mid-tone to target"
        if tail_ratio > 0:
            tail_limited = SATURATED_DN / (tail_ratio * self.saturation_headroom)
            if tail_limited < target:
                target, why = tail_limited, "mid-tone to the saturation-limited target (bright tail)"
        desired = brightness * target / estimate
        if s.saturated_share > m:  # clipping beyond the limit: cut at least in proportion to it
            desired = min(desired, brightness * math.sqrt(0.8 * m / s.saturated_share))
            why = f"saturated {s.saturated_share:.1%} > {m:.0%}: cut"
        return {**out, "desired_brightness": desired, "target": target, "tail_ratio": tail_ratio or None,
                "why": why}
