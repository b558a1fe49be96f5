"""Auto-exposure in the acquisition loop: every recorded pair feeds device/acquisition/autoexposure.py.

Runs on the engine's writer thread (its on_pair hook): measures both frames,
asks the controller for one setting for the pair, applies it to both cameras
(exposure within what the strobe encloses, then gain) and the LED dimming,
and logs the decision with its inputs on /rig/exposure/<camera>. The plant
region is found by excess green (2g - r - b): device/ does not import the
analysis package, and a coarse mask is enough to weight the mid-tone.
"""

from __future__ import annotations

import logging

import numpy as np

from protocol import images, topics

from .autoexposure import AutoExposure, ExposureStats

log = logging.getLogger(__name__)

EXG_THRESHOLD = 20  # excess green in DN on 8-bit RGB
WORKING_DISTANCE_M = 0.5


def green_mask(rgb: np.ndarray) -> np.ndarray:
    """Plant pixels by excess green, on a quarter-size view (the loop needs a share, not an outline)."""
    small = rgb[::4, ::4].astype(np.int16)
    return (2 * small[..., 1] - small[..., 0] - small[..., 2]) > EXG_THRESHOLD


class ExposureLoop:
    def __init__(self, engine, target_midtone: float = 100.0):
        self.engine = engine
        light = engine.light
        # The longest exposure the strobe still encloses: [latency, latency + t] within [delay, delay + width].
        strobe_max_s = max(20e-6, (light.delay_us + light.width_us - light.latency_us) * 1e-6)
        # Motion blur matters when the rig moves along the plants (distance mode): one pixel's
        # footprint at paper 002's working distance (0.38-0.64 m) bounds the exposure.
        self.moving = engine.mode == "distance"
        calib = engine.rig.calibration
        footprint = WORKING_DISTANCE_M / calib.left.fx if calib is not None else None
        self.controller = AutoExposure(target_midtone=target_midtone,
                                       exposure_limits_s=(20e-6, strobe_max_s), pixel_footprint_m=footprint,
                                       initial=(light.exposure_s, engine.cfg["cameras"]["gain"], 1.0))
        self.decisions = 0

    def __call__(self, pair, record: dict) -> None:
        frames = pair.frames
        if not {"left", "right"} <= set(frames):
            return
        stats = {}
        for name in ("left", "right"):
            frame = frames[name]
            image = images.rggb_half_rgb(frame.image) if frame.encoding == "bayer_rggb8" else frame.image
            if image.ndim != 3:
                return  # mono cameras: the loop works on colour frames
            mask = np.repeat(np.repeat(green_mask(image), 4, axis=0), 4, axis=1)[: image.shape[0], : image.shape[1]]
            stats[name] = ExposureStats.from_image(image, mask)
        odo = getattr(self.engine, "odometry", None) if self.moving else None
        speed = None
        if odo is not None and self.controller.pixel_footprint_m is not None:
            try:
                speed = odo.speed_m_s
            except Exception:
                speed = None
        decision = self.controller.update(stats["left"], stats["right"], speed_m_s=speed)
        self._apply(decision)
        self.decisions += 1
        rec = decision.as_record()
        for name in ("left", "right"):
            self.engine.rec.write_json(topics.exposure_topic(name), {**rec, "camera": name,
                                                                     "stats": stats[name].as_record(),
                                                                     "after_sequence": record.get("sequence")})

    def _apply(self, d) -> None:
        eng = self.engine
        try:
            if abs(d.exposure_s - eng.light.exposure_s) > 1e-9:
                eng.set_exposure(d.exposure_s)
            for cam in eng.cameras.values():
                cam.set_gain(d.gain)
            eng.gain = d.gain
            levels = [d.dimming] * max(1, len(eng.light.dimming))
            if eng.light.dimming != levels:
                eng.set_dimming(levels)
        except Exception as e:  # a refused setting is logged; the loop tries again next pair
            log.warning("auto-exposure: could not apply %s: %s", d, e)
            eng._fault("auto-exposure", f"could not apply the decision: {e}", True)
