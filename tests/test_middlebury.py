"""Middlebury v2 accuracy of the refined matcher, and the evaluator that scores it.

The figures below are what tests/bench/bench_stereo.py reports (bad 1.0 px over
the non-occluded mask, counted densely: a pixel without disparity is bad). The
test recomputes them with the default settings and checks them with a margin:
they must beat paper 000's SGBM figures (7.4 % cones, 9.5 % teddy) and stay
within 1.5 points of the bench's numbers. Settings were tuned on the right
views (analysis.middlebury.load_right_view), not on these left views.
"""

import numpy as np
import pytest

from analysis.disparity import DisparitySettings, compute_disparity_details
from analysis.middlebury import SCENES, evaluate, load_right_view, load_scene
from tests.bench.bench_stereo import bare_sgbm
from tests.conftest import SHARED_DATA

ROOT = SHARED_DATA / "middlebury"
PAPER_000_SGBM = {"cones": 7.4, "teddy": 9.5}
BENCH_BAD1_DENSE = {"cones": 3.34, "teddy": 5.44, "tsukuba": 4.04, "venus": 0.84}  # % (bench_stereo)
BENCH_BAD1_DENSE_WMF = {"cones": 2.49, "teddy": 5.38, "tsukuba": 3.40, "venus": 0.61}  # %, edge_filter="wmf"
BENCH_BAD1_DENSE_FULL = {"cones": 3.07, "teddy": 4.58, "tsukuba": 3.81, "venus": 0.79}  # %, lr_check="full"
BENCH_BARE_SGBM = {"cones": 13.04, "teddy": 16.70, "tsukuba": 4.37, "venus": 5.87}  # %
MARGIN = 1.5

needs_data = pytest.mark.skipif(not (ROOT / "cones" / "im2.png").is_file(),
                                reason=f"Middlebury data not found in {ROOT} (set PHENORIG_SHARED_DATA)")


@pytest.fixture(scope="module")
def scores():
    out = {}
    for name in SCENES:
        sc = load_scene(ROOT, name)
        res = compute_disparity_details(sc.left, sc.right, DisparitySettings(num_disparities=sc.num_disparities))
        out[name] = (evaluate(res.disparity, sc), evaluate(res.checked, sc),
                     evaluate(bare_sgbm(sc.left, sc.right, sc.num_disparities), sc))
    return out


@needs_data
@pytest.mark.parametrize("name", list(SCENES))
def test_refined_matcher_scores_its_bench_figure(scores, name):
    final, before_fill, bare = scores[name]
    bad = final["bad_dense_percent"]
    assert abs(bad - BENCH_BAD1_DENSE[name]) < MARGIN, f"{name}: {bad:.2f} %"
    if name in PAPER_000_SGBM:
        assert bad < PAPER_000_SGBM[name] - MARGIN, f"{name}: {bad:.2f} % does not beat paper 000's SGBM"
    assert final["density"] == 1.0  # filled: every evaluated pixel has a disparity
    assert 0.9 < before_fill["density"] < 1.0
    assert abs(bare["bad_dense_percent"] - BENCH_BARE_SGBM[name]) < MARGIN
    assert bad < bare["bad_dense_percent"]


@needs_data
@pytest.mark.parametrize("name", ["cones", "teddy"])
def test_a_generous_given_range_is_narrowed_without_cutting_the_scene(scores, name):
    # given 128 disparities (twice the evaluation range), the scene range must still reach the far wall
    sc = load_scene(ROOT, name)
    res = compute_disparity_details(sc.left, sc.right, DisparitySettings(num_disparities=128))
    gt = sc.gt[sc.nonocc]
    lo, num = res.searched
    assert lo <= gt.min() and lo + num > gt.max() and num < 128
    assert evaluate(res.disparity, sc)["bad_dense_percent"] <= scores[name][0]["bad_dense_percent"] + 0.02


@needs_data
@pytest.mark.parametrize("name", list(SCENES))
def test_weighted_median_option_scores_its_bench_figure(name):
    sc = load_scene(ROOT, name)
    disp = compute_disparity_details(sc.left, sc.right, DisparitySettings(
        num_disparities=sc.num_disparities, edge_filter="wmf")).disparity
    bad = evaluate(disp, sc)["bad_dense_percent"]
    assert abs(bad - BENCH_BAD1_DENSE_WMF[name]) < MARGIN, f"{name}: {bad:.2f} %"
    assert bad < BENCH_BAD1_DENSE[name] + 0.5


@needs_data
@pytest.mark.parametrize("name", list(SCENES))
def test_the_full_left_right_check_scores_its_bench_figure(scores, name):
    """The second SGBM pass (the right view matched on its own) finds mismatches SGBM's own check keeps."""
    sc = load_scene(ROOT, name)
    res = compute_disparity_details(sc.left, sc.right, DisparitySettings(
        num_disparities=sc.num_disparities, lr_check="full"))
    bad = evaluate(res.disparity, sc)["bad_dense_percent"]
    assert abs(bad - BENCH_BAD1_DENSE_FULL[name]) < MARGIN, f"{name}: {bad:.2f} %"
    if name in ("cones", "teddy"):
        assert bad < scores[name][0]["bad_dense_percent"]
    assert np.isfinite(res.checked).sum() < np.isfinite(compute_disparity_details(
        sc.left, sc.right, DisparitySettings(num_disparities=sc.num_disparities)).checked).sum()


@needs_data
def test_evaluator_on_known_maps():
    sc = load_scene(ROOT, "cones")
    perfect = evaluate(np.nan_to_num(sc.gt, nan=0.0), sc)
    assert perfect["bad_dense_percent"] == 0.0 and perfect["density"] == 1.0
    assert evaluate(np.full_like(sc.gt, np.nan), sc)["bad_dense_percent"] == 100.0
    off = evaluate(sc.gt + 1.5, sc)
    assert off["bad_dense_percent"] == 100.0
    within = evaluate(sc.gt + 0.9, sc)
    assert within["bad_dense_percent"] == 0.0
    half = np.where(np.arange(sc.gt.shape[1])[None, :] % 2 == 0, sc.gt, np.nan).astype(np.float32)
    r = evaluate(half, sc)
    assert r["density"] == pytest.approx(0.5, abs=0.02)
    assert r["bad_dense_percent"] == pytest.approx(50, abs=2) and r["bad_valid_percent"] == 0.0
    assert sc.nonocc.sum() == r["evaluated_pixels"]


@needs_data
def test_scene_files_decode_as_documented():
    for name in SCENES:
        sc = load_scene(ROOT, name)
        assert sc.left.shape == sc.right.shape and sc.left.dtype == np.uint8
        assert np.isfinite(sc.gt[sc.nonocc]).all()
        assert 0 < np.nanmax(sc.gt) < sc.max_disparity
    ct = load_scene(ROOT, "cones")
    assert ct.gt.shape == (375, 450)
    assert np.nanmax(ct.gt) == 55.0  # the README's range at scale 4


@needs_data
def test_right_views_match_like_left_views():
    """The tuning views: ground truth warps the mirrored pair onto itself far better than zero disparity."""
    for name in ("cones", "teddy", "venus"):
        sc = load_right_view(ROOT, name)
        w = sc.gt.shape[1]
        xs = np.rint(np.arange(w)[None, :] - np.nan_to_num(sc.gt)).astype(int)
        ok = sc.nonocc & (xs >= 0)
        warped = np.take_along_axis(sc.right.astype(np.int16), np.clip(xs, 0, w - 1)[:, :, None], axis=1)
        err_gt = np.abs(warped - sc.left.astype(np.int16))[ok].mean()
        err_zero = np.abs(sc.right.astype(np.int16) - sc.left.astype(np.int16))[ok].mean()
        assert err_gt < 0.5 * err_zero, name
        assert 0.7 < sc.nonocc.mean() < 1.0


def test_missing_scene_is_one_clear_error(tmp_path):
    from analysis.middlebury import MiddleburyError

    with pytest.raises(MiddleburyError, match=r"cones/im2.png: missing or not an image"):
        load_scene(tmp_path, "cones")
    with pytest.raises(MiddleburyError, match="unknown Middlebury scene 'aloe'"):
        load_scene(tmp_path, "aloe")
