"""hil_sim.appearance: the looks the segmentation models are trained under change pixels, never the plants' labels."""

import numpy as np
import pytest

from hil_sim import appearance
from protocol import labels as L


def _plot(h=64, w=80):
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:] = (90, 60, 40)  # soil
    rgb[20:44, 20:60] = (40, 110, 30)  # a leaf
    lab = np.full((h, w), L.SOIL, np.int32)
    lab[20:44, 20:60] = L.leaf(0)
    return rgb, lab


def test_the_identity_look_changes_nothing_and_mild_is_the_stated_cast():
    rgb, _ = _plot()
    rng = np.random.default_rng(0)
    assert np.array_equal(appearance.Look().apply(rgb, rng), rgb)
    cast = appearance.Look(white_balance=(1.12, 1.0, 0.88)).apply(rgb, rng)
    assert tuple(cast[0, 0]) == (101, 60, 35)  # 90 x 1.12, 60, 40 x 0.88
    bright = appearance.Look(gamma=1.25).apply(rgb, rng)
    assert (bright[30, 30].astype(int) > rgb[30, 30]).all()  # gamma > 1 lifts the mid-tones


def test_randomise_keeps_plant_labels_unless_covered_and_leaves_its_inputs_alone():
    rgb, lab = _plot()
    before = rgb.copy(), lab.copy()
    for seed in range(6):
        img, out, desc = appearance.randomise(rgb, lab, np.random.default_rng(seed), white_dn=400.0)
        again = appearance.randomise(rgb, lab, np.random.default_rng(seed), white_dn=400.0)
        assert np.array_equal(img, again[0]) and np.array_equal(out, again[1])  # deterministic in the generator
        assert img.shape == rgb.shape and img.dtype == np.uint8
        plant_now, plant_then = L.is_plant(out), L.is_plant(lab)
        assert not (plant_now & ~plant_then).any()  # nothing becomes plant
        assert desc["background"] in appearance.RANGES["background"]
    assert np.array_equal(rgb, before[0]) and np.array_equal(lab, before[1])


def test_pasted_objects_are_labelled_not_plant():
    rgb, lab = _plot(200, 200)
    img = rgb.astype(np.float32)
    out = lab.copy()
    appearance.paste_objects(img, out, np.random.default_rng(3), white_dn=500.0, n=6)
    changed = (img != rgb).any(axis=2)
    assert changed.any()
    assert not L.is_plant(out[changed]).any()


def test_a_cloth_background_replaces_the_soil_only():
    rgb, lab = _plot()
    for seed in range(20):
        img, out, desc = appearance.randomise(rgb, lab, np.random.default_rng(seed), white_dn=300.0,
                                              look=appearance.Look())
        if desc["background"] == "dark_cloth" and (out == L.SOIL).any():
            soil = out == L.SOIL
            assert img[soil].mean() < rgb[soil].mean()  # dark cloth instead of brown soil
            leaf = L.is_plant(out)
            assert np.array_equal(img[leaf], rgb[leaf])
            return
    pytest.fail("no dark cloth drawn in 20 looks")


def test_photometric_gives_both_cameras_one_look():
    rgb, _ = _plot()
    look = appearance.Look(white_balance=(1.2, 1.0, 0.8), right_camera_gain=1.06)
    left, right, used = appearance.photometric(rgb, rgb, np.random.default_rng(0), look)
    assert used is look
    assert np.array_equal(left, look.apply(rgb, np.random.default_rng(1)))
    assert right[30, 30, 1] > left[30, 30, 1]  # the right camera a little brighter
