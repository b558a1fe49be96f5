"""`phenorig calibrate` against the simulator's chessboard views, whose geometry is the rig's exact truth."""

from __future__ import annotations

import argparse
import math

import cv2
import numpy as np
import pytest

from analysis import calibrate
from analysis.logread import LogReader
from hil_sim.chessboard import (Chessboard, calibration_poses, cam_from_board, pixel_albedo, render_view,
                                true_corners, write_calibration_folders)
from hil_sim.optics import SimStereoRig
from protocol import topics
from protocol.calibration import StereoCalibration
from protocol.logwrite import LogWriter
from tests.test_cli import assert_one_line_error, phenorig

SIZE = (640, 512)
BOARD = Chessboard(9, 6, 0.0254)  # paper 004: 9x6 inner corners, 25.4 mm squares, 10 poses


@pytest.fixture(scope="module")
def rig():
    return SimStereoRig.default(*SIZE)


@pytest.fixture(scope="module")
def folders(tmp_path_factory, rig):
    out = tmp_path_factory.mktemp("chessboard")
    views = write_calibration_folders(out, rig, BOARD, n=10, seed=3)
    return out, views


def assert_recovers(calib: StereoCalibration, rig: SimStereoRig, tol_pct: float = 0.5):
    for cam, got in ((0, calib.left), (1, calib.right)):
        for i in (0, 1):
            assert got.K[i, i] == pytest.approx(rig.K[cam][i, i], rel=tol_pct / 100)
        assert np.abs(got.K[:2, 2] - rig.K[cam][:2, 2]).max() < 2.0  # principal point within 2 px
    assert calib.baseline_m == pytest.approx(np.linalg.norm(rig.T), rel=tol_pct / 100)
    # The relative yaw trades off against the principal points' cx difference (both shift disparity), so
    # judge the rotation by what it is for: triangulating fresh views, here within 0.5 % of the true points.
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(calib.R @ rig.R.T)[0]))
    assert angle < 0.2
    assert triangulation_error(calib, rig) < 0.005
    assert calib.image_size == rig.image_size


def triangulation_error(calib: StereoCalibration, rig: SimStereoRig) -> float:
    """Largest relative 3D error of board corners at new poses, triangulated with calib from their true pixels."""
    worst = 0.0
    for T in calibration_poses(rig, BOARD, n=4, seed=99):
        xl = cv2.undistortPoints(true_corners(rig, 0, BOARD, T).reshape(-1, 1, 2), calib.left.K, calib.left.D)
        xr = cv2.undistortPoints(true_corners(rig, 1, BOARD, T).reshape(-1, 1, 2), calib.right.K, calib.right.D)
        X = cv2.triangulatePoints(np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([calib.R, calib.T.reshape(3, 1)]),
                                  xl.reshape(-1, 2).T, xr.reshape(-1, 2).T)
        X = (X[:3] / X[3]).T
        truth = BOARD.object_points @ T[:3, :3].T + T[:3, 3]
        worst = max(worst, float((np.linalg.norm(X - truth, axis=1) / np.linalg.norm(truth, axis=1)).max()))
    return worst


def test_subpixel_board_map_is_exact(rig):
    """The renderer's sub-samples use the pixel-centre rays plus their derivative: check against exact rays."""
    w, h = rig.image_size
    rays = rig.rays(0)[:, :2].reshape(h, w, 2)
    du, dv = np.gradient(rays, axis=1), np.gradient(rays, axis=0)
    rng = np.random.default_rng(0)
    u = rng.integers(1, w - 1, 200)
    v = rng.integers(1, h - 1, 200)
    off = rng.uniform(-0.5, 0.5, (200, 2))
    approx = rays[v, u] + du[v, u] * off[:, :1] + dv[v, u] * off[:, 1:]
    pix = np.column_stack([u + off[:, 0], v + off[:, 1]]).reshape(-1, 1, 2)
    exact = cv2.undistortPoints(pix, rig.K[0], rig.D[0],
                                criteria=(cv2.TERM_CRITERIA_COUNT, 10, 0.0)).reshape(-1, 2)
    assert np.abs(approx - exact).max() * rig.K[0][0, 0] < 1e-3  # in pixels


def test_edge_only_supersampling_equals_full_supersampling():
    """The renderer sub-samples only pixels whose footprint crosses an edge: the same as sub-sampling them all."""
    small = SimStereoRig.default(320, 256)
    for T in calibration_poses(small, BOARD, n=4, seed=2):
        for cam in (0, 1):
            albedo, bx, by = pixel_albedo(small, cam, BOARD, cam_from_board(small, cam, T), supersample=4)
            dxu, dxv, dyu, dyv = (np.gradient(a, axis=k) for a in (bx, by) for k in (1, 0))
            offsets = (np.arange(4) + 0.5) / 4 - 0.5
            full = sum(BOARD.albedo(bx + dxu * du + dxv * dv, by + dyu * du + dyv * dv)
                       for du in offsets for dv in offsets) / 16
            assert np.abs(albedo - full).max() < 1e-12
            assert 0.0 < ((albedo > 0.05) & (albedo < 0.85) & (albedo != 0.3)).mean() < 0.2  # grey edges exist


def test_poses_are_varied_and_fully_visible(rig):
    poses = calibration_poses(rig, BOARD, n=10, seed=0)
    assert len(poses) == 10
    w, h = rig.image_size
    tilts, centres = [], []
    for T in poses:
        tilts.append(math.degrees(math.acos(abs(T[2, 2]))))  # board normal against the optical axis
        for cam in (0, 1):
            uv = true_corners(rig, cam, BOARD, T)
            assert (uv > 0).all() and (uv[:, 0] < w - 1).all() and (uv[:, 1] < h - 1).all()
        centres.append(true_corners(rig, 0, BOARD, T).mean(axis=0))
    assert max(tilts) <= 46 and max(tilts) > 35 and min(tilts) < 10
    # Spread over the field both cameras share: the left image's left edge is out of the right camera's view.
    centres = np.array(centres)
    assert np.ptp(centres[:, 0]) > 0.3 * w and np.ptp(centres[:, 1]) > 0.3 * h
    corners = np.vstack([true_corners(rig, 0, BOARD, T) for T in poses])
    assert np.ptp(corners[:, 0]) > 0.6 * w and np.ptp(corners[:, 1]) > 0.6 * h
    assert calibration_poses(rig, BOARD, n=10, seed=0)[4] == pytest.approx(poses[4])  # deterministic


def test_detected_corners_match_the_true_projection(rig):
    pose = calibration_poses(rig, BOARD, n=3, seed=1)[2]
    view = render_view(rig, BOARD, pose, noise_seed=5)
    board = calibrate.Board(9, 6, 0.0254)
    for img, truth in ((view.left, view.corners_left), (view.right, view.corners_right)):
        found = calibrate.find_corners(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), board).reshape(-1, 2)
        err = min(np.linalg.norm(found - truth, axis=1).mean(), np.linalg.norm(found[::-1] - truth, axis=1).mean())
        assert err < 0.15  # anti-aliased, noisy, blurred edges still give sub-pixel corners


def test_calibrate_cli_recovers_the_rig(folders, rig, tmp_path):
    out, _ = folders
    proc = phenorig("calibrate", "--left", str(out / "left"), "--right", str(out / "right"),
                    "--board", "9x6", "--square", "0.0254", "--out", str(tmp_path / "calib.json"))
    assert proc.returncode == 0, proc.stderr
    assert "10 of 10 used" in proc.stdout and "baseline 89.0" in proc.stdout
    calib = StereoCalibration.load(tmp_path / "calib.json")
    assert_recovers(calib, rig)
    report = calib.extra["chessboard_calibration"]
    assert report["rms_reprojection_px"] < 0.5 and report["pairs_used"] == 10


def test_wrong_square_scales_the_baseline_only(folders, rig):
    """The square size sets the scale: 40 mm instead of 25.4 mm gives the same focal, a 40/25.4 longer baseline."""
    out, _ = folders
    from analysis.importer import paired_files, read_image

    pairs = [(a.name, read_image(a), read_image(b)) for a, b in paired_files([str(out / "left")], [str(out / "right")])]
    r = calibrate.calibrate_pairs(pairs, calibrate.Board(9, 6, 0.04))
    assert r.calibration.left.fx == pytest.approx(rig.K[0][0, 0], rel=0.005)
    assert r.calibration.baseline_m == pytest.approx(np.linalg.norm(rig.T) * 0.04 / 0.0254, rel=0.005)


def test_views_without_a_board_are_rejected_and_counted(folders, rig):
    _, views = folders
    blank = np.full_like(views[0].left, 90)
    pairs = [(f"v{k}", v.left, v.right) for k, v in enumerate(views[:6])]
    pairs.insert(2, ("no-board-right", views[6].left, blank))
    pairs.append(("no-board-both", blank, blank))
    r = calibrate.calibrate_pairs(pairs, calibrate.Board(9, 6, 0.0254))
    assert r.used == [f"v{k}" for k in range(6)]
    assert set(r.rejected) == {"no-board-right", "no-board-both"}
    assert "right" in r.rejected["no-board-right"] and "left" not in r.rejected["no-board-right"]
    assert_recovers(r.calibration, rig, tol_pct=0.5)


def test_right_corners_are_put_in_the_left_order():
    board = calibrate.Board(9, 6, 0.0254)
    j, i = np.mgrid[0:6, 0:9]
    left = np.column_stack([100 + 30.0 * i.ravel(), 80 + 28.0 * j.ravel()]).reshape(-1, 1, 2)
    right = left - [[[60.0, 0.5]]]  # the same corners, one disparity to the left
    grid = right.reshape(6, 9, 2)
    for scrambled in (grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1], grid):
        fixed = calibrate._same_order(left, np.ascontiguousarray(scrambled).reshape(-1, 1, 2), board)
        assert np.allclose(fixed, right)


def test_calibrate_from_an_imported_log(folders, rig, tmp_path):
    """Chessboard pairs imported with a nominal (3 % off) calibration; calibrating the log recovers the rig."""
    out, _ = folders
    nominal = rig.calibration.to_dict()
    nominal["left"]["K"][0][0] *= 1.03
    nominal["right"]["K"][1][1] *= 0.97
    nominal["camera_height_m"] = 1.0
    StereoCalibration.from_dict(nominal).save(tmp_path / "nominal.json")
    proc = phenorig("import", "--left", str(out / "left"), "--right", str(out / "right"),
                    "--calib", str(tmp_path / "nominal.json"), "--out", str(tmp_path / "boards.mcap"))
    assert proc.returncode == 0, proc.stderr
    args = argparse.Namespace(log=str(tmp_path / "boards.mcap"), left=None, right=None, board="9x6",
                              square=0.0254, out=str(tmp_path / "calib.json"))
    assert calibrate.main(args) == 0
    calib = StereoCalibration.load(tmp_path / "calib.json")
    assert_recovers(calib, rig)
    assert calib.camera_height_m == 1.0  # the mounting, which a board cannot tell, is kept from the log
    assert np.allclose(calib.world_from_left, rig.world_from_left)


def test_too_few_boards_is_one_line(folders, tmp_path):
    out, _ = folders
    proc = phenorig("calibrate", "--left", str(out / "left"), "--out", str(tmp_path / "c.json"))
    assert_one_line_error(proc, "--right")
    two = tmp_path / "two"
    for side in ("left", "right"):
        (two / side).mkdir(parents=True)
        for k in (1, 2):
            (two / side / f"{side}_{k}.png").write_bytes((out / side / f"{side}_{k:02d}.png").read_bytes())
    proc = phenorig("calibrate", "--left", str(two / "left"), "--right", str(two / "right"), "--out",
                    str(tmp_path / "c.json"))
    assert_one_line_error(proc, "only 2 of 2 pairs", "at least 3")
    proc = phenorig("calibrate", "--left", str(two / "left"), "--right", str(two / "right"), "--board", "8x5",
                    "--out", str(tmp_path / "c.json"))  # 9x6 read as squares: no 8x5 grid of inner corners
    assert_one_line_error(proc, "only 0 of 2 pairs", "8x5")
    assert not (tmp_path / "c.json").exists()


def test_bad_board_option_is_one_line(tmp_path):
    proc = phenorig("calibrate", "--left", str(tmp_path), "--right", str(tmp_path), "--board", "9by6",
                    "--out", str(tmp_path / "c.json"))
    assert_one_line_error(proc, "--board '9by6'", "9x6")


def test_empty_log_and_log_without_pairs_are_one_line(tmp_path, rig):
    (tmp_path / "empty.mcap").write_bytes(b"")
    proc = phenorig("calibrate", str(tmp_path / "empty.mcap"), "--out", str(tmp_path / "c.json"))
    assert_one_line_error(proc, "empty.mcap", "not a readable MCAP log")
    with LogWriter(tmp_path / "nopairs.mcap") as log:
        log.metadata(topics.META_SESSION, {"source": "test"})
        log.write_calibration(rig.calibration, 1000)
    assert list(LogReader(tmp_path / "nopairs.mcap").pairs()) == []
    proc = phenorig("calibrate", str(tmp_path / "nopairs.mcap"), "--out", str(tmp_path / "c.json"))
    assert_one_line_error(proc, "nopairs.mcap", "no stereo pairs")
    proc = phenorig("calibrate", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "c.json"))
    assert_one_line_error(proc, "missing.mcap", "no such log")


def test_mixed_image_sizes_are_one_line(folders, tmp_path):
    out, _ = folders
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for k in range(1, 4):
            (tmp_path / side / f"{k}.png").write_bytes((out / side / f"{side}_{k:02d}.png").read_bytes())
    cv2.imwrite(str(tmp_path / "right" / "4.png"), np.zeros((100, 120, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "left" / "4.png"), np.zeros((100, 120, 3), np.uint8))
    proc = phenorig("calibrate", "--left", str(tmp_path / "left"), "--right", str(tmp_path / "right"),
                    "--out", str(tmp_path / "c.json"))
    assert_one_line_error(proc, "4.png", "120x100", "640x512")
