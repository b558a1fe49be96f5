"""Paper 000's segmentation (analysis/segment.py): SVM, excess green, 3-class ECOC, on simulator labels."""

import numpy as np
import pytest

from analysis import segment
from protocol import labels as L
from protocol.errors import UserError

SIZE = (640, 512)


@pytest.fixture(scope="module")
def renders():
    """Two unseen plots (the shipped models were trained on seeds 9000..): sunlit, the second with spikes."""
    from hil_sim.canopy import training_renders

    return list(training_renders([101, 103], SIZE))


def test_excess_green_separates_green_from_brown():
    img = np.zeros((40, 40, 3), np.uint8)
    img[:, :20] = (40, 110, 30)  # leaf
    img[:, 20:] = (90, 60, 40)  # soil
    m = segment.excess_green_mask(img)
    assert m[:, :18].all() and not m[:, 22:].any()


def test_texture_features_by_hand():
    g = np.zeros((9, 9), np.float32)
    g[4, 4] = 1.0
    mean, sqdiff = segment.texture_features(g, window=3)
    assert mean[4, 4] == pytest.approx(1 / 9) and mean[0, 0] == 0.0
    assert sqdiff[4, 4] == pytest.approx(8 / 9)  # eight neighbours differ from the centre by 1
    assert sqdiff[4, 5] == pytest.approx(1 / 9)  # one pixel of the window differs from this centre


def test_rgb_hsv_features():
    f = segment.rgb_hsv_features(np.array([[255, 0, 0], [0, 0, 255]], np.uint8))
    assert f.shape == (2, 6)
    assert np.allclose(f[0], [1, 0, 0, 0, 1, 1]) and np.allclose(f[1], [0, 0, 1, 120 / 180, 1, 1])


def test_shipped_svm_against_simulator_labels(renders):
    svm = segment.SvmSegmenter.load()
    for r in renders:
        truth = L.is_plant(r["labels"])
        acc = segment.accuracy(svm.plant_mask(r["rgb"]), truth)  # every pixel counts
        exg = segment.accuracy(segment.excess_green_mask(r["rgb"]), truth)
        assert acc > 0.92 and acc > exg


def test_shipped_three_class_against_simulator_labels(renders):
    three = segment.ThreeClassSegmenter.load()
    r = renders[1]
    truth = segment.three_class_truth(r["labels"])
    assert (truth == segment.SPIKE_CLASS).any()
    lab = three.labels(r["rgb"], r["heights"], stride=1)
    assert (lab == truth).mean() > 0.92
    spikes = truth == segment.SPIKE_CLASS
    assert (lab[spikes] == segment.SPIKE_CLASS).mean() > 0.8  # recall
    assert (truth[lab == segment.SPIKE_CLASS] == segment.SPIKE_CLASS).mean() > 0.8  # precision
    plant = L.is_plant(r["labels"])
    fast = three.labels(r["rgb"], r["heights"], where=plant, stride=2)
    assert (fast == truth).mean() > 0.95
    assert np.array_equal(fast != segment.SOIL, plant)  # inside a given plant mask only leaf / spike remain
    full = three.labels(r["rgb"], r["heights"], where=plant, stride=1)
    assert (fast != full).mean() < 0.002  # coarse classes, every pixel near their changes classified


def test_mask_warped_nearest_like_the_labels():
    """The pipeline classifies the camera's pixels and warps the mask as the truth labels are warped."""
    mask = np.zeros((30, 40), bool)
    mask[10:20, 5:15] = True
    ys, xs = np.mgrid[0:30, 0:40].astype(np.float32)
    shifted = segment.remap_mask(mask, (xs + 3.4, ys))  # the rectified pixel (x, y) samples raw (x + 3.4, y)
    assert np.array_equal(shifted[:, :37], mask[:, 3:40]) and not shifted[:, 37:].any()  # outside: not plant
    img = np.full((30, 40, 3), (110, 80, 60), np.uint8)  # soil with a band of leaf (no corners for the median)
    img[10:20] = (40, 120, 30)
    expect = np.zeros((30, 40), bool)
    expect[10:20, :37] = True
    assert np.array_equal(segment.SvmSegmenter.load().plant_mask_rectified(img, (xs + 3.4, ys)), expect)


@pytest.mark.slow
def test_training_from_simulator_pixels_and_model_files(renders, tmp_path):
    r0, r1 = renders
    svm = segment.SvmSegmenter.train(r0["rgb"].reshape(-1, 3), L.is_plant(r0["labels"]), n_pixels=2000)
    assert svm.info["validation_accuracy"] > 0.9
    assert segment.accuracy(svm.plant_mask(r1["rgb"]), L.is_plant(r1["labels"])) > 0.85  # another plot
    looser = svm.with_threshold(-0.5)  # a lower decision threshold only adds plant colours
    assert looser.table.sum() > svm.table.sum() and not (svm.table & ~looser.table).any()
    assert looser.info["threshold"] == -0.5
    svm.save(tmp_path / "m.json")
    again = segment.SvmSegmenter.load(tmp_path / "m.json")
    assert np.array_equal(again.table, svm.table) and again.info["train_pixels"] == 1400
    X = segment.three_class_features(r1["rgb"], r1["heights"])
    y = segment.three_class_truth(r1["labels"]).ravel()
    three = segment.ThreeClassSegmenter.train(X, y, n_pixels=3000, n_components=50)
    three.save(tmp_path / "t.json")
    loaded = segment.ThreeClassSegmenter.load(tmp_path / "t.json")
    assert np.array_equal(loaded.predict_features(X[:5000]), three.predict_features(X[:5000]))
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(UserError, match="bad.json"):
        segment.SvmSegmenter.load(tmp_path / "bad.json")


def test_plant_mask_still_works_for_existing_callers():
    img = np.zeros((20, 20, 3), np.uint8)
    img[:, :10] = (40, 140, 30)
    m = segment.plant_mask(img)
    assert m.dtype == bool and m[:, :8].all() and not m[:, 12:].any()


def test_keep_thin_gives_back_a_blade_seen_edge_on_but_not_speckle():
    """The 5x5 median removes a 2 px wide blade leaving a leaf and a lone green pixel alike; keep_thin gives
    back what is connected to a shape the median kept, so only the blade comes back."""
    green, soil = (40, 140, 30), (120, 90, 70)
    img = np.full((40, 60, 3), soil, np.uint8)
    img[10:30, 5:20] = green  # a leaf seen flat
    img[19:21, 20:50] = green  # its blade seen edge-on, 2 px wide
    img[35, 55] = green  # speckle
    plain, thin = segment.plant_mask(img), segment.plant_mask(img, keep_thin=True)
    assert not plain[19:21, 25:50].any() and thin[19:21, 20:50].all()
    assert not thin[35, 55] and not plain[35, 55]
    assert thin[10:30, 5:20].all() and not thin[:, 52:].any()


def test_the_median_filter_closes_narrow_soil_gaps_which_the_unfiltered_mask_keeps():
    """Why the gap fraction is counted on the unfiltered SVM mask: a 5x5 median fills soil gaps under 3 px."""
    from analysis import segment

    model = segment.SvmSegmenter.load()
    leaf, soil = np.array([40, 110, 25], np.uint8), np.array([120, 90, 70], np.uint8)
    assert model.plant_mask(leaf[None, None], 1)[0, 0] and not model.plant_mask(soil[None, None], 1)[0, 0]
    img = np.tile(leaf, (40, 40, 1))
    img[:, 20:22] = soil  # a 2 px wide strip of soil between two leaves
    assert model.plant_mask(img).all()  # the model's 5x5 median
    m = model.plant_mask(img, median_ksize=1)
    assert not m[:, 20:22].any() and m[:, :20].all() and m[:, 22:].all()
