"""Auto-exposure (device/acquisition/autoexposure.py) driven by the sim under changing sun.

Scenario: the field case, where the sun, not the strobe, is the light. The strobe is off (a
software trigger: the world computes a strobe overlap of 0), so the image is ambient * exposure
* gain. The vehicle drives at 2 m/s with 0.5 mm pixels on the plant and 1 px of allowed blur,
so exposure is capped at 0.25 ms and the gain takes over above it (overcast needs ~0.31 ms). The turntable turns 2 deg per
frame so the view (and the plant's share of it) changes as it would along a row. 320x256 frames.

Light over time (lux): 10 000 (overcast; cold start from the controller's default setting),
a 10x step up to 100 000 (the sun comes out), passing clouds 100 000 * (1 + 0.3 sin(2 pi t / 60
frames)) for two periods, then a 10x step back down to 10 000.

Every frame is rendered with the current setting of the camera heads, measured
(`analysis.segment.plant_mask` for the plant region), and fed back. Converged means the plant's
median luminance (plant pixels by the sim's labels) within 10 % of the target and under 3 % of
pixels saturated in both cameras. The target is 80 DN: the white backdrop is ~2.6x brighter than
the leaves, so leaves much brighter than ~87 DN would clip it. A second run aims at 100 DN, which
the backdrop does not allow: the `ae_saturation_limited_*` figures show the saturated share when
the bright tail, not the target, sets the exposure.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_autoexposure"
TARGET = 80.0
SIZE = (320, 256)
OVERCAST, SUN = 10_000.0, 100_000.0
STEP_UP_AT, CLOUDS_AT, STEP_DOWN_AT, END = 10, 25, 145, 165


def sun_lux(frame: int) -> float:
    if frame < STEP_UP_AT:
        return OVERCAST
    if frame < CLOUDS_AT:
        return SUN
    if frame < STEP_DOWN_AT:
        return SUN * (1 + 0.3 * math.sin(2 * math.pi * (frame - CLOUDS_AT) / 60))
    return OVERCAST


def simulate(target: float = TARGET) -> list[dict]:
    """One row per frame: light, settings used, saturated shares, plant mid-tone, the decision."""
    from analysis.segment import plant_mask
    from device.acquisition.autoexposure import AutoExposure, ExposureStats
    from hil_sim.optics import SimStereoRig
    from hil_sim.render import StereoRenderer
    from hil_sim.scene import PlantScene
    from hil_sim.world import SimWorld

    renderer = StereoRenderer(PlantScene.generate(0), SimStereoRig.default(*SIZE))
    world = SimWorld(renderer, angle_deg_source=lambda: 0.0, ambient_lux=OVERCAST)
    ae = AutoExposure(target_midtone=target, speed_m_s=2.0, pixel_footprint_m=0.5e-3, blur_px_max=1.0,
                      exposure_limits_s=(10e-6, 5e-3), gain_limits=(1.0, 16.0))
    heads = world.heads["left"], world.heads["right"]
    for h in heads:
        h.exposure_s, h.gain = ae.exposure_s, ae.gain
    rows = []
    try:
        for frame in range(END):
            world.ambient_lux = sun_lux(frame)
            exposure_s, gain = heads[0].exposure_s, heads[0].gain
            dimming = ae.dimming  # the strobe level scales the strobe's light like its overlap would
            out = renderer.render(
                math.radians(2.0 * frame), exposure_s=exposure_s, gain=gain,
                strobe_overlap_s=dimming * world.strobe_overlap_s(exposure_s, None),
                ambient=world.ambient_dn_per_s(), noise_seed=frame)
            views = out.left, out.right
            stats = [ExposureStats.from_image(v.image, plant_mask(v.image)) for v in views]
            t0 = time.perf_counter()
            decision = ae.update(*stats)
            update_s = time.perf_counter() - t0
            for h in heads:  # one setting for the pair
                h.exposure_s, h.gain = decision.exposure_s, decision.gain
            truth_mid = [float(np.median(v.image[v.labels >= 4].astype(np.float32) @ [0.299, 0.587, 0.114]))
                         for v in views]
            rows.append({"frame": frame, "lux": world.ambient_lux, "exposure_s": exposure_s, "gain": gain,
                         "saturated": [s.saturated_share for s in stats], "plant_midtone": truth_mid,
                         "brightness_next": decision.brightness, "reason": decision.reason, "update_s": update_s})
    finally:
        world.close()
    return rows


def converged(row: dict) -> bool:
    return (max(row["saturated"]) < 0.03
            and all(abs(m - TARGET) <= 0.1 * TARGET for m in row["plant_midtone"]))


def frames_to_converge(rows: list[dict], start: int, end: int) -> int:
    """Frames after the light changed at `start` until the first converged frame (0: never left)."""
    for r in rows[start:end]:
        if converged(r):
            return r["frame"] - start
    return end - start  # did not converge within the phase


def direction_reversals(values) -> int:
    steps = [np.sign(b - a) for a, b in itertools.pairwise(values) if abs(math.log(b / a)) > 1e-9]
    return sum(1 for a, b in itertools.pairwise(steps) if a != b)


def run(rows: list[dict] | None = None) -> list[dict]:
    rows = simulate() if rows is None else rows
    cold = frames_to_converge(rows, 0, STEP_UP_AT)
    up = frames_to_converge(rows, STEP_UP_AT, CLOUDS_AT)
    down = frames_to_converge(rows, STEP_DOWN_AT, END)
    # "After convergence": every frame from the first converged one of each phase on.
    settled = []
    for start, end, n in ((0, STEP_UP_AT, cold), (STEP_UP_AT, CLOUDS_AT, up),
                          (CLOUDS_AT, STEP_DOWN_AT, 0), (STEP_DOWN_AT, END, down)):
        settled += rows[start + n:end]
    sat = np.array([max(r["saturated"]) for r in settled])
    all_sat = np.array([max(r["saturated"]) for r in rows])
    clouds = rows[CLOUDS_AT:STEP_DOWN_AT]
    cloud_err = [100 * abs(m - TARGET) / TARGET for r in clouds for m in r["plant_midtone"]]
    brightness = [r["brightness_next"] for r in clouds]
    lux_extrema = direction_reversals([r["lux"] for r in clouds])
    # The saturation-limited run settles below its target, so "after convergence" there means after
    # the 3 frames the requirement allows following the cold start and each step.
    transient = {f + k for f in (0, STEP_UP_AT, STEP_DOWN_AT) for k in range(3)}
    limited = [max(r["saturated"]) for r in simulate(target=100.0) if r["frame"] not in transient]
    return [
        fig("ae_frames_to_converge_10x_step", up, "frames"),
        fig("ae_frames_to_converge_10x_step_down", down, "frames"),
        fig("ae_frames_to_converge_cold_start", cold, "frames"),
        fig("ae_saturated_share_max", 100 * sat.max(), "%"),
        fig("ae_saturated_share_p95", 100 * np.percentile(sat, 95), "%"),
        fig("ae_saturated_share_mean", 100 * sat.mean(), "%"),
        fig("ae_saturated_share_max_incl_transients", 100 * all_sat.max(), "%"),
        fig("ae_clouds_midtone_error_max", max(cloud_err), "%"),
        fig("ae_clouds_setting_reversals_minus_light_reversals", direction_reversals(brightness) - lux_extrema, "1"),
        fig("ae_saturation_limited_saturated_share_max", 100 * max(limited), "%"),
        fig("ae_saturation_limited_saturated_share_p95", 100 * np.percentile(limited, 95), "%"),
        fig("ae_overcast_gain", rows[-1]["gain"], "1"),
        fig("ae_update_s", float(np.median([r["update_s"] for r in rows])), "s"),
    ]


def fig(name: str, value: float, unit: str) -> dict:
    return {"name": name, "value": float(value), "unit": unit, "command": CMD}


if __name__ == "__main__":  # the frame-by-frame trace, then the figures
    trace = simulate()
    for r in trace:
        print(r["frame"], f"{r['lux']:.0f}", f"{r['exposure_s']*1e6:.1f}us g{r['gain']:.2f}",
              [f"{s:.3f}" for s in r["saturated"]], [f"{m:.1f}" for m in r["plant_midtone"]], r["reason"])
    for f in run(trace):
        print(f["name"], f["value"], f["unit"])
