"""The auto-exposure controller on synthetic frames with exactly known saturation and mid-tone.

A frame is a fixed radiance field (greenish plant on a grey background, known mask) times the
light times the controller's brightness (exposure * gain * strobe level), plus read noise, clipped
to 8 bits: the same linear model as the sim's renderer, without the ray casting.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from device.acquisition.autoexposure import (
    AutoExposure,
    ExposureStats,
    motion_blur_exposure_limit_s,
)

TARGET = 100.0
DN_PER_UNIT = 50.0 / 1e-4  # radiance 1 at light 1 and brightness 100 us -> 50 DN


def make_scene(background=0.9, plant_share=0.25, seed=0, shape=(60, 80)):
    """(radiance HxWx3, plant mask): lognormal texture, the plant a central block."""
    rng = np.random.default_rng(seed)
    h, w = shape
    mask = np.zeros(shape, bool)
    ph, pw = int(h * math.sqrt(plant_share)), int(w * math.sqrt(plant_share))
    mask[(h - ph) // 2:(h + ph) // 2, (w - pw) // 2:(w + pw) // 2] = True
    radiance = np.empty((h, w, 3), np.float32)
    radiance[:] = background * np.exp(0.15 * rng.standard_normal((h, w)))[..., None]
    plant = np.array([0.5, 1.0, 0.3], np.float32) * np.exp(0.3 * rng.standard_normal((h, w)))[..., None]
    radiance[mask] = plant[mask]
    return radiance, mask


def expose(radiance, light, brightness, noise_seed=0):
    rng = np.random.default_rng(noise_seed)
    dn = radiance * (light * brightness * DN_PER_UNIT) + 1.5 * rng.standard_normal(radiance.shape)
    return np.rint(np.clip(dn, 0, 255)).astype(np.uint8)


def luma_median(img, mask):
    return float(np.median(img[mask].astype(np.float32) @ [0.299, 0.587, 0.114]))


def segmenter_mask(img, mask):
    """A colour segmenter finds no plant in a frame that is nearly black or clipped."""
    m = luma_median(img, mask)
    return mask if 15 <= m <= 240 else None


def run(ae, scene, light_of_frame, frames, right_scale=1.0, start=0):
    """Close the loop; one row per frame with what each camera saw and the decision taken."""
    radiance, mask = scene
    rows = []
    for n in range(start, start + frames):
        b = ae.exposure_s * ae.gain * ae.dimming
        light = light_of_frame(n)
        imgs = [expose(radiance, light, b, 2 * n), expose(radiance, light * right_scale, b, 2 * n + 1)]
        stats = [ExposureStats.from_image(i, segmenter_mask(i, mask)) for i in imgs]
        decision = ae.update(*stats)
        rows.append({"light": light, "brightness": b, "decision": decision,
                     "midtone": [luma_median(i, mask) for i in imgs],
                     "saturated": [s.saturated_share for s in stats]})
    return rows


def converged(row, target=TARGET):
    return max(row["saturated"]) < 0.03 and all(abs(m - target) <= 0.1 * target for m in row["midtone"])


def controller(**kw):
    return AutoExposure(**{"target_midtone": TARGET, **kw})


def direction_reversals(values):
    steps = [np.sign(b - a) for a, b in itertools.pairwise(values) if abs(math.log(b / a)) > 1e-9]
    return sum(1 for a, b in itertools.pairwise(steps) if a != b)


# --- measurement ---

def test_stats_measure_known_saturation_and_plant_midtone():
    img = np.full((100, 100, 3), 40, np.uint8)
    mask = np.zeros((100, 100), bool)
    mask[:50] = True
    img[mask] = (60, 120, 30)  # luma 0.299*60 + 0.587*120 + 0.114*30 = 91.8
    img[90:95, :, 0] = 254  # 5 % saturated in one channel only, all outside the plant
    s = ExposureStats.from_image(img, mask)
    assert s.saturated_share == pytest.approx(0.05)
    assert s.midtone == pytest.approx(91.8, abs=0.01) and s.midtone_region == "plant"
    assert s.region_saturated_share == 0.0
    assert s.max_channel_quantile(0.5) == 120 and s.max_channel_quantile(0.99) == 254

    whole = ExposureStats.from_image(img)  # no mask: the whole image's median
    assert whole.midtone_region == "image" and whole.midtone == pytest.approx(whole.image_midtone)
    tiny = np.zeros_like(mask)
    tiny[0, :10] = True  # too few plant pixels to trust
    assert ExposureStats.from_image(img, tiny).midtone_region == "image"


# --- the loop ---

@pytest.mark.parametrize("step", [10.0, 0.1])
def test_converges_within_3_frames_after_a_10x_step_and_stays(step):
    ae = controller()
    scene = make_scene()
    settle = run(ae, scene, lambda n: 1.0, 12)
    assert converged(settle[-1])
    after = run(ae, scene, lambda n: step, 12, start=12)
    assert not converged(after[0])  # the step really disturbed it
    first = next(i for i, r in enumerate(after) if converged(r))
    assert first <= 3
    assert all(converged(r) for r in after[first:])  # no overshoot or ringing after it


def test_no_oscillation_under_passing_clouds():
    """Light 1 +- 30 % over 60 frames: settings move with the light or hold, never hunt."""
    ae = controller()
    scene = make_scene()
    run(ae, scene, lambda n: 1.0, 10)
    clouds = run(ae, scene, lambda n: 1 + 0.3 * math.sin(2 * math.pi * (n - 10) / 60), 120, start=10)
    brightness = [r["decision"].brightness for r in clouds]
    light = [r["light"] for r in clouds]
    assert direction_reversals(brightness) <= direction_reversals(light)
    changes = sum(1 for a, b in itertools.pairwise(brightness) if a != b)
    assert 0 < changes < len(clouds) // 2  # it follows the light, but holds most frames (dead band)
    for r in clouds:
        assert converged(r)
    # Each change goes against the light's change since the last one (darker when the light rose).
    since = 0
    for i in range(1, len(clouds)):
        if brightness[i] != brightness[i - 1]:
            assert np.sign(brightness[i] - brightness[i - 1]) == -np.sign(light[i] - light[since])
            since = i


def test_saturation_limited_scene_settles_under_the_limit_without_hunting():
    """A white backdrop 3x brighter than the leaves: the target cannot be reached without clipping it."""
    ae = controller()
    scene = make_scene(background=2.4, plant_share=0.1)
    rows = run(ae, scene, lambda n: 1.0, 10)
    rows += run(ae, scene, lambda n: 1 + 0.3 * math.sin(2 * math.pi * (n - 10) / 60), 120, start=10)
    settled = rows[4:]
    assert max(max(r["saturated"]) for r in settled) < 0.03
    assert all(r["midtone"][0] < 0.9 * TARGET for r in settled)  # held below the target by the tail
    assert "saturation-limited" in settled[-1]["decision"].inputs["per_camera"][0]["why"]
    assert direction_reversals([r["decision"].brightness for r in settled]) <= \
        direction_reversals([r["light"] for r in settled])


def test_a_clipped_frame_is_cut_hard():
    ae = controller(initial=(1e-3, 1.0, 1.0))
    white = ExposureStats.from_image(np.full((20, 20, 3), 255, np.uint8))
    d = ae.update(white, white)
    assert d.brightness <= 1e-3 / 8
    assert "saturated" in d.reason


def test_both_cameras_get_one_setting_from_the_brighter_one():
    ae = controller()
    scene = make_scene()
    rows = run(ae, scene, lambda n: 1.0, 10, right_scale=1.6)
    last = rows[-1]
    left, right = last["midtone"]
    assert abs(right - TARGET) <= 0.1 * TARGET  # the brighter camera is on target
    assert left == pytest.approx(right / 1.6, rel=0.05)  # the same setting for the dimmer one
    assert last["decision"].inputs["governing_camera"] == "right"

    swapped = controller()
    radiance, mask = scene
    b = swapped.exposure_s
    dim, bright = expose(radiance, 1.0, b), expose(radiance, 1.6, b)
    d1 = swapped.update(ExposureStats.from_image(bright, mask), ExposureStats.from_image(dim, mask))
    d2 = controller().update(ExposureStats.from_image(dim, mask), ExposureStats.from_image(bright, mask))
    assert d1.brightness == pytest.approx(d2.brightness)
    assert d1.inputs["governing_camera"] == "left" and d2.inputs["governing_camera"] == "right"


def test_a_glare_in_one_camera_is_cut_below_the_limit_by_the_next_frame():
    """The plant is on target but a sunlit strip (10 % of the frame) clips in the right camera only."""
    radiance, mask = make_scene()
    glare = radiance.copy()
    glare[:, :8] *= 4.0
    on_target = 1e-4 * TARGET / luma_median(expose(radiance, 1.0, 1e-4), mask)
    ae = controller(initial=(on_target, 1.0, 1.0))
    saturated = []
    for n in range(8):
        b = ae.exposure_s * ae.gain * ae.dimming
        stats = [ExposureStats.from_image(expose(radiance, 1.0, b, n), mask),
                 ExposureStats.from_image(expose(glare, 1.0, b, n), mask)]
        saturated.append(stats[1].saturated_share)
        d = ae.update(*stats)
        if n == 0:
            assert d.inputs["governing_camera"] == "right"
    assert saturated[0] > 0.05
    assert max(saturated[1:]) < 0.03


# --- actuators and limits ---

def test_exposure_at_the_blur_bound_hands_over_to_gain():
    ae = controller(speed_m_s=2.0, pixel_footprint_m=0.5e-3, blur_px_max=1.0)  # 0.25 ms
    rows = run(ae, make_scene(), lambda n: 0.1, 12)  # needs ~2.6 ms at light 0.1
    d = rows[-1]["decision"]
    assert d.exposure_s == pytest.approx(2.5e-4) and d.gain > 5 and d.dimming == 1.0
    assert converged(rows[-1])
    assert "gain" in rows[1]["decision"].reason


def test_exposure_at_its_lower_limit_dims_the_strobe_then_lowers_the_gain():
    ae = controller(exposure_limits_s=(20e-6, 1e-3), gain_limits=(0.5, 16), dimming_limits=(0.1, 1.0))
    rows = run(ae, make_scene(), lambda n: 30.0, 12)  # needs brightness ~8.7e-6 < 20 us
    d = rows[-1]["decision"]
    assert d.exposure_s == pytest.approx(20e-6) and d.dimming < 1.0 and d.gain == 1.0
    assert converged(rows[-1])
    e, g, dim, actuator = ae.settings_for(20e-6 * 0.1 * 0.6, exposure_max_s=1e-3)
    assert (e, dim) == (pytest.approx(20e-6), pytest.approx(0.1)) and g == pytest.approx(0.6)
    assert "gain" in actuator
    # The ladder is monotone: more brightness never lowers any actuator.
    prev = None
    for b in np.geomspace(1e-7, 1e-1, 200):
        cur = ae.settings_for(b, 1e-3)[:3]
        if prev is not None:
            assert all(c >= p - 1e-15 for c, p in zip(cur, prev))
        prev = cur


def test_blur_bound_from_speed():
    assert motion_blur_exposure_limit_s(2.0, 0.5e-3, 1.0) == pytest.approx(2.5e-4)
    assert motion_blur_exposure_limit_s(1.0, 0.5e-3, 2.0) == pytest.approx(1e-3)
    assert motion_blur_exposure_limit_s(0.0, None) == math.inf  # a turntable rig does not move
    with pytest.raises(ValueError):
        motion_blur_exposure_limit_s(1.0, None)
    ae = controller(speed_m_s=2.0, pixel_footprint_m=0.5e-3, exposure_limits_s=(10e-6, 5e-3))
    assert ae.exposure_upper_limit_s() == pytest.approx(2.5e-4)
    assert ae.exposure_upper_limit_s(speed_m_s=4.0) == pytest.approx(1.25e-4)
    assert ae.exposure_upper_limit_s(speed_m_s=0.0) == pytest.approx(5e-3)  # the camera's own maximum
    assert ae.exposure_upper_limit_s(speed_m_s=1000.0) == pytest.approx(10e-6)  # never below the minimum
    img = expose(make_scene()[0], 0.1, ae.exposure_s)
    s = ExposureStats.from_image(img)
    d = ae.update(s, s, speed_m_s=4.0)  # the vehicle sped up: the bound follows at once
    assert d.exposure_s <= 1.25e-4 * (1 + 1e-9)
    assert d.inputs["blur_limit_s"] == pytest.approx(1.25e-4) and d.inputs["speed_m_s"] == 4.0


# --- the log ---

def test_every_decision_records_its_inputs():
    ae = controller(speed_m_s=1.0, pixel_footprint_m=0.5e-3)
    rows = run(ae, make_scene(), lambda n: 1.0 if n < 4 else 10.0, 8)
    for r in rows:
        rec = json.loads(json.dumps(r["decision"].as_record()))  # JSON-able
        assert rec["reason"]
        assert set(rec) >= {"exposure_s", "gain", "dimming", "reason", "inputs"}
        inputs = rec["inputs"]
        for side, sat in zip(("left", "right"), r["saturated"]):
            assert inputs[side]["saturated_share"] == sat
            assert ExposureStats.from_record(inputs[side]).saturated_share == sat
        assert inputs["previous"]["exposure_s"] * inputs["previous"]["gain"] * inputs["previous"]["dimming"] == \
            pytest.approx(r["brightness"])
        assert inputs["blur_limit_s"] == pytest.approx(5e-4)
        assert len(inputs["per_camera"]) == 2 and "why" in inputs["per_camera"][0]
    stats = ExposureStats.from_image(expose(make_scene()[0], 1.0, 1e-4), make_scene()[1])
    assert ExposureStats.from_record(json.loads(json.dumps(stats.as_record()))) == stats
