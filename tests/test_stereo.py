import cv2
import numpy as np
import pytest

from analysis.stereo import ImageSizeError, SgbmParams, sgbm_disparity


def textured(h, w, seed=0):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (h // 4, w // 4), dtype=np.uint8)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (3, 3), 0)


def test_constant_shift_gives_its_disparity():
    d = 23
    left = textured(240, 320)
    right = np.zeros_like(left)
    right[:, : -d] = left[:, d:]  # left pixel x matches right pixel x - d
    disp = sgbm_disparity(left, right, SgbmParams(min_disparity=0, num_disparities=48))
    inner = disp[20:-20, 60:-20]
    good = np.isfinite(inner) & (np.abs(inner - d) < 0.25)
    assert good.mean() > 0.95
    assert np.nanmedian(inner) == pytest.approx(d, abs=0.1)
    assert np.isnan(disp[:, :40]).all()  # no match possible left of num_disparities: NaN, not zero


def test_subpixel_slanted_plane():
    h, w = 200, 320
    left = textured(h, w, 1).astype(np.float32)
    xs = np.arange(w, dtype=np.float32)
    true_d = 10 + 0.02 * xs  # disparity grows to the right, sub-pixel everywhere
    mapx = np.tile(xs + true_d, (h, 1))  # right(x - d) = left(x): sample left at x + d(x) approx
    mapy = np.tile(np.arange(h, dtype=np.float32)[:, None], (1, w))
    right = cv2.remap(left, mapx, mapy, cv2.INTER_CUBIC).astype(np.uint8)
    disp = sgbm_disparity(left.astype(np.uint8), right, SgbmParams(min_disparity=0, num_disparities=32))
    err = np.abs(disp[20:-20, 60:-40] - true_d[60:-40])
    assert np.nanmedian(err) < 0.3


def test_mismatched_sizes_are_refused():
    with pytest.raises(ImageSizeError, match="left image is 320x240, right is 300x240"):
        sgbm_disparity(textured(240, 320), textured(240, 300), SgbmParams())
