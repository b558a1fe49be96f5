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


NOT_LEAF = {"white": (255, 255, 255), "light grey": (235, 235, 235), "grey": (128, 128, 128),
            "dark grey": (30, 30, 30), "bluish dark grey": (30, 30, 45), "blue-grey": (40, 45, 60),
            "blue": (40, 70, 200), "sky": (140, 180, 230), "cloth": (27, 28, 29)}
LEAVES = {"leaf": (40, 110, 30), "sunlit leaf": (120, 190, 60), "yellow-green": (200, 220, 150),
          "shaded leaf": (20, 45, 15)}


@pytest.mark.parametrize("name", sorted(NOT_LEAF))
def test_the_canopy_svm_calls_no_white_grey_or_blue_patch_plant(name):
    """A patch of white, grey or blue, with a leaf beside it: the leaf is plant, the patch is not."""
    img = np.zeros((40, 80, 3), np.uint8)
    img[:, :40] = NOT_LEAF[name]
    img[:, 40:] = LEAVES["leaf"]
    m = segment.SvmSegmenter.load().plant_mask(img)
    assert not m[:, :38].any() and m[:, 42:].all()


def test_the_svm_colour_table_itself_calls_no_white_grey_or_blue_plant():
    """The model learnt these colours as background (pasted objects, cloth, explicit negatives): the leaf-colour
    limit is a guard, not what keeps them out."""
    model = segment.SvmSegmenter.load()
    assert not model.table_plant(np.array([list(c) for c in NOT_LEAF.values()], np.uint8)[None]).any()
    assert model.table_plant(np.array([list(c) for c in LEAVES.values()], np.uint8)[None]).all()


def test_leaf_colours_stay_plant():
    px = np.array([list(c) for c in LEAVES.values()], np.uint8)[None]
    assert segment.SvmSegmenter.load().plant_mask(px, median_ksize=1).all()
    assert segment.leaf_coloured(px).all()
    assert not segment.leaf_coloured(np.array([list(c) for c in NOT_LEAF.values()], np.uint8)[None]).any()


@pytest.mark.parametrize("height", ["canopy top", "ground"])
def test_the_three_class_model_calls_no_white_grey_or_blue_patch_leaf(height):
    """Without a plant mask to work inside, the 3-class model too keeps white, grey and blue patches soil,
    whether they stand as high as the leaves or lie on the ground."""
    three = segment.ThreeClassSegmenter.load()
    for name, colour in NOT_LEAF.items():
        img = np.zeros((40, 80, 3), np.uint8)
        img[:, :40] = colour
        img[:, 40:] = LEAVES["leaf"]
        heights = np.full((40, 80), 0.4)
        heights[:, :40] = 0.4 if height == "canopy top" else 0.0
        lab = three.labels(img, heights, stride=1)
        assert (lab[:, :38] == segment.SOIL).all(), name
        assert (lab[:, 42:] == segment.LEAF).all(), name
