"""Segmentation off the simulator: the tolerant precision / recall, the ROMI reference masks, honest colours."""

import numpy as np
import pytest

from analysis import segment


def test_tolerant_precision_recall_by_hand():
    truth = np.zeros((40, 40), bool)
    truth[10:20, 10:20] = True
    shifted = np.roll(truth, 3, axis=1)  # 3 px off: every pixel within the tolerance
    assert segment.tolerant_precision_recall(shifted, truth, tolerance_px=3) == (1.0, 1.0)
    p, r = segment.tolerant_precision_recall(shifted, truth, tolerance_px=2)
    assert p == pytest.approx(0.9) and r == pytest.approx(0.9)  # one column of 10 beyond 2 px, both ways
    wide = truth.copy()
    wide[30:35, 30:35] = True  # 25 false plant pixels far from any reference pixel
    p, r = segment.tolerant_precision_recall(wide, truth)
    assert p == pytest.approx(100 / 125) and r == 1.0
    ignore = np.zeros_like(truth)
    ignore[30:35, 30:35] = True  # not scored
    assert segment.tolerant_precision_recall(wide, truth, ignore) == (1.0, 1.0)
    p, r = segment.tolerant_precision_recall(np.zeros_like(truth), truth)
    assert np.isnan(p) and r == 0.0


def test_romi_reference_masks_from_the_strokes():
    """The strokes rebuild a mask covering the plant's 1-4 % of each view, petals ignored."""
    from tests import romi_reference as rr

    folder = rr.images_dir()
    if folder is None:
        pytest.skip(f"no ROMI views under {rr.DEFAULT_DATA}")
    import cv2

    name, view = next(iter(rr.strokes().items()))
    bgr = cv2.imread(str(folder / name))
    plant, ignore = rr.reference(bgr, view)
    assert 0.01 < plant.mean() < 0.04 and ignore.any()
    for line in view["plant"]:  # the certain strokes stay plant
        x, y = np.asarray(line[0], int)
        assert plant[y, x]
