"""The refined matcher on synthetic pairs of known disparity, PFM files, and `phenorig disparity` end to end."""

import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from analysis.disparity import (
    DisparityFileError,
    DisparitySettings,
    compute_disparity,
    compute_disparity_details,
    read_pfm,
    scene_range,
    write_pfm,
)
from analysis.stereo import ImageSizeError
from protocol.errors import UserError

H, W = 256, 320


def texture(h, w, seed=0):
    """Random texture with detail at 2 px, so every pixel is matchable."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (h // 2, w // 2), dtype=np.uint8)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)


def shifted_pair(d, h=H, w=W, seed=0):
    """A plane at disparity d: right(x - d) = left(x)."""
    wide = texture(h, w + 2 * d + 8, seed)
    return wide[:, 4:4 + w].copy(), wide[:, 4 + d:4 + d + w].copy()


def layered_pair():
    """Background at 8 px, a textured box in front at 20 px: occlusions on the box's left side."""
    bg, fg = texture(H, W + 64, 0), texture(H, W, 5)
    gt = np.full((H, W), 8.0, np.float32)
    left = bg[:, 32:32 + W].copy()
    right = bg[:, 40:40 + W].copy()
    ys, xs = slice(80, 180), slice(100, 220)
    left[ys, xs] = fg[ys, xs]
    gt[ys, xs] = 20.0
    right[ys, 80:200] = fg[ys, xs]  # drawn last: the box hides the background behind it
    return left, right, gt


def test_constant_shift_gives_its_disparity_everywhere():
    d = 13
    left, right = shifted_pair(d)
    res = compute_disparity_details(left, right, DisparitySettings(num_disparities=32))
    err = np.abs(res.disparity - d)
    assert np.isfinite(res.disparity).all()  # dense, left border included
    assert np.median(err) <= 1 / 16  # SGBM's sub-pixel step
    assert np.mean(err <= 0.25) > 0.99
    assert np.mean(err <= 1.0) > 0.999
    # before filling the left border (no match in the right image) is empty, and nothing else much
    assert np.isnan(res.checked[:, : d - 1]).all()
    assert np.isfinite(res.checked[:, d + 2:]).mean() > 0.97


def test_opencv_sgbm_always_applies_its_own_left_right_check():
    """The default matcher relies on it: OpenCV turns a disp12MaxDiff below 1 into 1 (so -1 does not switch the
    check off), and a looser tolerance lets more of the occluded band through."""
    left, right, _ = layered_pair()

    def invalid(max_diff):
        m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=32, blockSize=1, P1=8, P2=24,
                                  disp12MaxDiff=max_diff, uniquenessRatio=5, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        return m.compute(left, right) < 0

    off, one, loose = invalid(-1), invalid(1), invalid(8)
    assert np.array_equal(off, one)
    band = (slice(85, 175), slice(89, 98))  # hidden from the right camera by the box
    assert one[band].mean() > 0.5 and loose[band].mean() < one[band].mean()


def test_occlusions_filled_with_the_background():
    left, right, gt = layered_pair()
    res = compute_disparity_details(cv2.cvtColor(left, cv2.COLOR_GRAY2RGB), cv2.cvtColor(right, cv2.COLOR_GRAY2RGB),
                                    DisparitySettings(num_disparities=32))
    err = np.abs(res.disparity - gt)
    assert np.mean(err > 1) < 0.01
    # the band left of the box that the right camera cannot see: rejected by SGBM's own left-right check (the
    # default), then filled at 8 px
    band = (slice(85, 175), slice(89, 98))
    assert np.isnan(res.checked[band]).mean() > 0.8
    assert np.abs(res.disparity[band] - 8.0).max() <= 1.5  # the background's 8 px, not the box's 20


def test_no_fill_leaves_nan_and_fill_changes_only_holes():
    left, right, _ = layered_pair()
    holes = compute_disparity(left, right, DisparitySettings(num_disparities=32, fill=False))
    filled = compute_disparity(left, right, DisparitySettings(num_disparities=32, edge_filter="none"))
    assert holes.dtype == np.float32 and holes.shape == (H, W)
    assert 0.02 < np.isnan(holes).mean() < 0.2
    assert np.isfinite(filled).all()
    known = np.isfinite(holes)
    np.testing.assert_array_equal(filled[known], holes[known])


def test_binning_reports_full_resolution_disparity():
    d = 14
    left, right = shifted_pair(d, 258, 322)  # even halves after dropping nothing; odd sizes below
    disp = compute_disparity(left[:257, :321], right[:257, :321], DisparitySettings(num_disparities=32, binning=2))
    assert disp.shape == (257, 321)
    assert np.isfinite(disp).all()
    assert np.mean(np.abs(disp - d) <= 0.5) > 0.98


def test_min_disparity_offsets_the_search():
    d = 40
    left, right = shifted_pair(d)
    disp = compute_disparity(left, right, DisparitySettings(min_disparity=32, num_disparities=16))
    assert np.mean(np.abs(disp - d) <= 0.25) > 0.98


def test_auto_search_narrows_the_range_to_the_scene():
    left, right, gt = layered_pair()  # surfaces at 8 and 20 px
    auto = compute_disparity_details(left, right, DisparitySettings(num_disparities=160))
    given = compute_disparity_details(left, right, DisparitySettings(num_disparities=160, search="given"))
    lo, num = auto.searched
    assert given.searched == (0, 160)
    assert lo <= 8 and lo + num > 20 and num <= 48  # both surfaces, not the 160 given
    for res in (auto, given):
        assert np.mean(np.abs(res.disparity - gt) > 1) < 0.01


def test_auto_search_stays_inside_the_given_range():
    left, right = shifted_pair(40)
    res = compute_disparity_details(left, right, DisparitySettings(min_disparity=36, num_disparities=32))
    lo, num = res.searched
    assert lo >= 36 and lo + num <= 68 and num % 16 == 0
    assert np.mean(np.abs(res.disparity - 40) <= 0.25) > 0.98


def test_auto_search_keeps_the_given_range_when_the_images_do_not_correspond():
    # two unrelated textures: the range pass's "matches" spread over the whole range, so nothing is cut
    assert scene_range(texture(H, W, 1), texture(H, W, 2), 0, 64) == (0, 64)


def test_bad_inputs_are_refused():
    a = texture(240, 320)
    with pytest.raises(ImageSizeError, match="left image is 320x240, right is 300x240"):
        compute_disparity(a, texture(240, 300))
    with pytest.raises(ImageSizeError, match="uint8"):
        compute_disparity(a.astype(np.float32), a)
    with pytest.raises(ImageSizeError, match="both be gray or both colour"):
        compute_disparity(a, cv2.cvtColor(a, cv2.COLOR_GRAY2BGR))
    with pytest.raises(UserError, match="multiple of 16"):
        DisparitySettings(num_disparities=60)
    with pytest.raises(UserError, match="binning"):
        DisparitySettings(binning=3)


def test_pfm_round_trip_keeps_nan(tmp_path):
    disp = np.arange(12, dtype=np.float32).reshape(3, 4) / 4
    disp[1, 2] = np.nan
    write_pfm(tmp_path / "d.pfm", disp)
    raw = (tmp_path / "d.pfm").read_bytes()
    assert raw.startswith(b"Pf\n4 3\n-1.0\n")  # gray, little-endian
    first = np.frombuffer(raw[len(b"Pf\n4 3\n-1.0\n"):], "<f4", count=4)
    np.testing.assert_array_equal(first, disp[2])  # the spec stores the bottom row first
    back = read_pfm(tmp_path / "d.pfm")
    np.testing.assert_array_equal(back, disp)  # NaN compares equal in assert_array_equal


def test_read_pfm_big_endian_written_by_hand(tmp_path):
    rows_bottom_up = np.array([[5, 6], [1, 2]], ">f4")  # top row of the image is [1, 2]
    (tmp_path / "b.pfm").write_bytes(b"Pf\n2 2\n1.0\n" + rows_bottom_up.tobytes())
    np.testing.assert_array_equal(read_pfm(tmp_path / "b.pfm"), [[1, 2], [5, 6]])
    (tmp_path / "bad.pfm").write_bytes(b"P6\n2 2\n255\n")
    with pytest.raises(DisparityFileError, match="not a PFM"):
        read_pfm(tmp_path / "bad.pfm")
    (tmp_path / "short.pfm").write_bytes(b"Pf\n2 2\n-1.0\n" + bytes(8))
    with pytest.raises(DisparityFileError, match="truncated"):
        read_pfm(tmp_path / "short.pfm")


# ---------------------------------------------------------------- the command line, as a user runs it

def phenorig(*args):
    return subprocess.run([sys.executable, "-m", "host.cli", "disparity", *map(str, args)], capture_output=True,
                          text=True, timeout=120, check=False)


def assert_one_line_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture
def pair_files(tmp_path):
    left, right, gt = layered_pair()
    cv2.imwrite(str(tmp_path / "left.png"), cv2.cvtColor(left, cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(tmp_path / "right.png"), cv2.cvtColor(right, cv2.COLOR_GRAY2BGR))
    return tmp_path / "left.png", tmp_path / "right.png", gt


def test_cli_writes_pfm_and_npy(pair_files, tmp_path):
    left, right, gt = pair_files
    proc = phenorig(left, right, "--out", tmp_path / "out" / "d.pfm", "--num-disparities", 32)
    assert proc.returncode == 0, proc.stderr
    disp = read_pfm(tmp_path / "out" / "d.pfm")
    assert disp.shape == gt.shape and disp.dtype == np.float32
    assert np.mean(np.abs(disp - gt) > 1) < 0.01
    proc = phenorig(left, right, "--out", tmp_path / "d.npy", "--num-disparities", 32, "--no-fill")
    assert proc.returncode == 0, proc.stderr
    holes = np.load(tmp_path / "d.npy")
    assert np.isnan(holes[:, :7]).all()  # the left border cannot be matched: NaN, not 0
    ok = np.isfinite(holes)
    assert np.mean(np.abs(holes[ok] - gt[ok]) > 1) < 0.01


def test_cli_default_range_is_a_quarter_of_the_width(pair_files, tmp_path):
    left, right, gt = pair_files  # 320 px wide: 80 disparities, covers the 20 px box
    proc = phenorig(left, right, "--out", tmp_path / "d.pfm")
    assert proc.returncode == 0, proc.stderr
    assert "0..79 px" in proc.stdout
    searched = re.search(r"searched (\d+)\.\.(\d+)", proc.stdout)  # the scene's range, inside: the box is at 20 px
    assert searched and 0 <= int(searched[1]) <= 8 and 20 < int(searched[2]) < 79
    assert np.mean(np.abs(read_pfm(tmp_path / "d.pfm") - gt) > 1) < 0.01


def test_cli_wrong_sizes(pair_files, tmp_path):
    left, _, _ = pair_files
    cv2.imwrite(str(tmp_path / "small.png"), texture(200, 300))
    assert_one_line_error(phenorig(left, tmp_path / "small.png", "--out", tmp_path / "d.pfm"),
                          "left.png is 320x256", "small.png is 300x200")
    assert not (tmp_path / "d.pfm").exists()


def test_cli_unreadable_and_missing_files(pair_files, tmp_path):
    left, _, _ = pair_files
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    assert_one_line_error(phenorig(left, tmp_path / "junk.png", "--out", tmp_path / "d.pfm"),
                          "junk.png", "not an image")
    assert_one_line_error(phenorig(tmp_path / "nope.png", left, "--out", tmp_path / "d.pfm"), "nope.png", "no such file")
    cv2.imwrite(str(tmp_path / "deep.png"), np.zeros((256, 320), np.uint16))
    assert_one_line_error(phenorig(left, tmp_path / "deep.png", "--out", tmp_path / "d.pfm"), "deep.png", "8-bit")


def test_cli_bad_options(pair_files, tmp_path):
    left, right, _ = pair_files
    assert_one_line_error(phenorig(left, right, "--out", tmp_path / "d.png"), "d.png", ".pfm or .npy")
    assert_one_line_error(phenorig(left, right, "--out", tmp_path / "d.pfm", "--num-disparities", 40), "multiple of 16")
    assert_one_line_error(phenorig(left, right, "--out", tmp_path / "d.pfm", "--min-disparity", 300), "do not fit")


def test_cli_swapped_pair_warns(pair_files, tmp_path):
    left, right, _ = pair_files
    proc = phenorig(right, left, "--out", tmp_path / "d.pfm", "--num-disparities", 32)
    assert proc.returncode == 0, proc.stderr
    assert "warning" in proc.stderr and "left image first" in proc.stderr
    proc = phenorig(left, right, "--out", tmp_path / "d.pfm", "--num-disparities", 32)
    assert "warning" not in proc.stderr


def test_cli_full_left_right_check_option(pair_files, tmp_path):
    left, right, gt = pair_files
    proc = phenorig(left, right, "--out", tmp_path / "d.pfm", "--num-disparities", 32, "--lr-check", "full")
    assert proc.returncode == 0, proc.stderr
    assert np.mean(np.abs(read_pfm(tmp_path / "d.pfm") - gt) > 1) < 0.01
    proc = phenorig(left, right, "--out", tmp_path / "d.pfm", "--lr-check", "both")
    assert proc.returncode == 2 and "invalid choice: 'both'" in proc.stderr and "Traceback" not in proc.stderr


def test_cli_weighted_median_option(pair_files, tmp_path):
    left, right, gt = pair_files
    proc = phenorig(left, right, "--out", tmp_path / "d.pfm", "--num-disparities", 32, "--edge-filter", "wmf")
    assert proc.returncode == 0, proc.stderr
    assert np.mean(np.abs(read_pfm(tmp_path / "d.pfm") - gt) > 1) < 0.01


def test_settings_for_a_depth_range_of_a_rectifier():
    from analysis.disparity import settings_for_depths
    from analysis.stereo import Rectifier
    from protocol.calibration import CameraIntrinsics, StereoCalibration

    K = np.array([[1600.0, 0, 640], [0, 1600.0, 512], [0, 0, 1]])
    cam = CameraIntrinsics(K, np.zeros(5))
    rect = Rectifier.from_calibration(StereoCalibration((1280, 1024), cam, cam, np.eye(3), np.array([-0.089, 0, 0]),
                                                        np.eye(4)))
    s = settings_for_depths(rect, 0.5, 1.0, edge_filter="wmf")
    # f*b = 1600 px * 0.089 m = 142.4 px m: 284.8 px at 0.5 m, 142.4 px at 1 m -> 142..285 searched
    assert s.min_disparity == 142 and s.num_disparities == 144 and s.edge_filter == "wmf"


def test_each_hole_finds_its_nearest_valid_pixel_in_four_directions():
    """The run-boundary search agrees with walking from every hole until a valid pixel, image edges included."""
    from analysis.disparity.fill import _nearest_valid_sources

    rng = np.random.default_rng(3)
    holes = rng.random((23, 31)) < 0.4
    holes[5] = True  # a whole row of holes: nothing on the left or right
    holes[:, 7] = True  # a whole column: nothing above or below
    py, px = np.nonzero(holes)
    src, dist = _nearest_valid_sources(holes, py.astype(np.int32), px.astype(np.int32))
    h, w = holes.shape
    for i, (y, x) in enumerate(zip(py, px)):
        for k, (dy, dx) in enumerate(((0, -1), (0, 1), (-1, 0), (1, 0))):  # left, right, above, below
            yy, xx, n = y + dy, x + dx, 1
            while 0 <= yy < h and 0 <= xx < w and holes[yy, xx]:
                yy, xx, n = yy + dy, xx + dx, n + 1
            inside = 0 <= yy < h and 0 <= xx < w
            assert src[k, i] == (yy * w + xx if inside else -1)
            if inside:
                assert dist[k, i] == n


def test_edge_median_puts_a_fattened_edge_back_and_keeps_a_thin_stem():
    """A box whose disparity spills a pixel over the background to its left goes back to its colour edge; a 2 px stem
    of its own colour stays; pixels away from any disparity edge are not touched."""
    from analysis.disparity.fill import edge_median

    guide = np.full((60, 80), 60, np.uint8)
    guide[10:50, 40:70] = 200  # the box
    guide[10:50, 20:22] = 200  # the stem
    disp = np.full((60, 80), 8.0, np.float32)
    disp[10:50, 39:70] = 20.0  # the box's disparity, 1 px too far left
    disp[10:50, 20:22] = 20.0
    out = edge_median(disp, guide, edge_px=1.5)
    np.testing.assert_array_equal(out[15:45, 39], 8.0)  # the spill is background again
    np.testing.assert_array_equal(out[15:45, 40:70], 20.0)  # the box keeps its own disparity
    np.testing.assert_array_equal(out[15:45, 20:22], 20.0)  # the stem survives
    np.testing.assert_array_equal(out[:, :15], disp[:, :15])  # far from any edge: untouched
    flat = np.full((60, 80), 5.0, np.float32)
    assert edge_median(flat, guide) is flat  # no edge: nothing to do


def test_bare_mode_is_the_single_sgbm_call():
    from analysis.disparity import bare_settings
    from analysis.stereo import SgbmParams, sgbm_disparity

    left, right, _ = layered_pair()
    bare = compute_disparity(left, right, bare_settings(0, 32))
    np.testing.assert_array_equal(bare, sgbm_disparity(left, right, SgbmParams(min_disparity=0, num_disparities=32)))
    with pytest.raises(UserError, match="method"):
        DisparitySettings(method="fast")
