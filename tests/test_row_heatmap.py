"""The row's learned C-M-S detector: decoding of its heatmaps into triplets, the shipped network, its settings."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from analysis.row.heatmap import SHIPPED_MODEL, STRIDE, VEC_SCALE, HeatmapKeypoints, HeatmapSettings
from analysis.row.keypoints import PairContext

pytest.importorskip("onnxruntime")


class _Fixed(HeatmapKeypoints):
    """The decoder on given network outputs."""

    def __init__(self, heat, reg, scale, **settings):
        super().__init__(HeatmapSettings(**settings))
        self._out = heat, reg, scale

    def heatmaps(self, image):
        return self._out


def _ctx(shape=(512, 640, 3)):
    return PairContext(None, None, np.zeros(shape, np.uint8))


def _blob(hm, i, j, peak):
    yy, xx = np.mgrid[0:hm.shape[0], 0:hm.shape[1]]
    np.maximum(hm, peak * np.exp(-((yy - i) ** 2 + (xx - j) ** 2) / 2.0), out=hm)


def test_a_collar_peak_gives_one_triplet_at_its_offset_and_vectors_in_image_pixels():
    heat, reg = np.zeros((3, 32, 40), np.float32), np.zeros((6, 32, 40), np.float32)
    _blob(heat[0], 10, 20, 0.9)
    reg[:, 10, 20] = [0.25, 0.5, 2.0, -1.0, 0.0, 0.5]  # offset (cells); M-C and S-C in VEC_SCALE units
    trips = _Fixed(heat, reg, 0.5).triplets(_ctx())
    assert len(trips) == 1
    c = np.array([20.25, 10.5]) * STRIDE
    np.testing.assert_allclose(trips[0].c, c / 0.5)  # working pixels back to the image's
    np.testing.assert_allclose(trips[0].m, (c + [2 * VEC_SCALE, -VEC_SCALE]) / 0.5)
    np.testing.assert_allclose(trips[0].s, (c + [0, 0.5 * VEC_SCALE]) / 0.5)


def test_peaks_below_the_threshold_and_beside_a_higher_one_are_not_leaves():
    heat, reg = np.zeros((3, 32, 40), np.float32), np.zeros((6, 32, 40), np.float32)
    _blob(heat[0], 10, 20, 0.9)
    heat[0, 10, 21] = 0.85  # a shoulder of the same peak
    _blob(heat[0], 25, 5, 0.2)  # a faint one
    assert len(_Fixed(heat, reg, 1.0, threshold=0.3).triplets(_ctx())) == 1
    assert len(_Fixed(heat, reg, 1.0, threshold=0.1).triplets(_ctx())) == 2


def test_the_shipped_network_runs_on_any_image_size_and_pickles_without_its_session():
    det = HeatmapKeypoints()
    heat, reg, scale = det.heatmaps(np.full((250, 333, 3), 40, np.uint8))
    assert scale == pytest.approx(640 / 333)
    assert heat.shape[0] == 3 and reg.shape[0] == 6 and heat.shape[1:] == reg.shape[1:]
    assert heat.shape[1:] == ((round(250 * scale) + 3) // 4, 160)
    assert 0 <= heat.min() and heat.max() <= 1
    assert det.triplets(_ctx((250, 333, 3))) == []  # a flat grey image has no leaf
    again = pickle.loads(pickle.dumps(det))
    assert again._session is None and again.heatmaps(np.zeros((64, 64), np.uint8))[0].shape[0] == 3


def test_a_missing_or_foreign_model_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="row.heatmap.model: no such file"):
        HeatmapKeypoints(HeatmapSettings(model=str(tmp_path / "none.onnx")))
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a network")
    with pytest.raises(ValueError, match="bad.onnx is not a usable ONNX network"):
        HeatmapKeypoints(HeatmapSettings(model=str(bad))).heatmaps(np.zeros((64, 64, 3), np.uint8))
    assert SHIPPED_MODEL.name == "cms_heatmap.onnx"


def test_training_targets_peak_at_each_visible_keypoint_and_teach_a_hidden_collar_as_no_leaf():
    from analysis.row.heatmap_train import targets

    visible = [40.0, 60.0, 72.0, 44.0, 41.0, 80.0, 1.0]  # C, M, S (u, v) and visible
    hidden = [200.0, 100.0, 230.0, 90.0, 200.0, 120.0, 0.0]
    heat, weight, reg, mask = targets(np.array([visible, hidden], np.float32), 256)
    assert heat.shape == weight.shape == (3, 64, 64) and reg.shape == (6, 64, 64)
    for k, (u, v) in enumerate(((40, 60), (72, 44), (41, 80))):
        assert heat[k, v // 4, u // 4] == 1.0 and weight[k, v // 4, u // 4] == 1.0
    assert weight[0, 100 // 4, 200 // 4] == 1.0 and heat[0, 100 // 4, 200 // 4] == 0.0  # a hidden collar: no leaf
    assert weight[1, 90 // 4, 230 // 4] == 0.0  # ... its M is taught neither way
    assert targets(np.array([visible, hidden], np.float32), 256, "ignore")[1][0, 100 // 4, 200 // 4] == 0.0
    assert weight[0, 10, 10] == 1.0  # empty background is taught as background
    assert mask.sum() == 1 and mask[15, 10] == 1.0
    np.testing.assert_allclose(reg[:, 15, 10], [0.0, 0.0, 32 / VEC_SCALE, -16 / VEC_SCALE, 1 / VEC_SCALE, 20 / VEC_SCALE])



@pytest.mark.slow
def test_training_examples_hold_each_pairs_image_and_its_triplets_in_working_pixels(tmp_path, capsys):
    from analysis.row.heatmap_data import main
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    cfg = config.load(config.builtin("sim-field")).with_values(
        sim={"width": 320, "height": 256, "seed": 5, "record_pixel_truth": True}, plan={"pairs": 2})
    with Rig(cfg) as rig:
        run_scan(rig, tmp_path / "pass.mcap")
    out = tmp_path / "ex.npz"
    assert main([str(tmp_path / "pass.mcap"), "--out", str(out), "--width", "160"]) == 0
    d = np.load(out)
    n = len(d["images"])
    assert n >= 1 and d["images"].shape[1:] == (128, 160, 3) and len(d["offsets"]) == n + 1
    t = d["triplets"]
    assert len(t) and set(np.unique(t[:, 6])) <= {0.0, 1.0} and t[:, 6].sum() > 0
    assert (t[:, 0:6:2] >= 0).all() and (t[:, 0:6:2] < 160).all() and (t[:, 1:6:2] < 128).all()
    assert main([str(tmp_path / "pass.mcap"), "--out", str(out)]) == 2  # never overwritten
    assert "exists" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "b.npz"), "--seeds", "1-2"]) == 2
    assert "--seeds needs --logs" in capsys.readouterr().err
