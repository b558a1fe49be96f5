"""`phenorig import --romi`: ROMI's real scan as a multiview log, each view at its own pose."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis import romi
from analysis.logread import LogReader
from protocol import topics
from tests.conftest import SHARED_DATA

SCAN = SHARED_DATA / "romi" / "real_plant"
COLMAP = SHARED_DATA / "romi" / "real_plant_colmap_camera_metadata"
needs_scan = pytest.mark.skipif(not (SCAN / "images").is_dir(), reason=f"the ROMI scan is not at {SCAN}")


@needs_scan
def test_the_scan_reads_as_pairs_of_consecutive_views_at_their_colmap_poses():
    calib, rows = romi.read_scan(SCAN, COLMAP)
    assert calib.image_size == (1440, 1080) and len(rows) == 59
    assert calib.left.K[0, 0] == pytest.approx(1158.755, abs=1e-3)
    # consecutive views 6 deg apart on a 300 mm circle: 2 * 0.3 * sin(3 deg) = 31.4 mm apart
    centres = [r.world_from_left[:3, 3] for r in rows]
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert np.median(steps) == pytest.approx(0.0314, abs=0.002)
    assert calib.baseline_m == pytest.approx(0.0314, abs=0.003)


@needs_scan
def test_the_commanded_pose_agrees_with_colmap_where_both_are_known():
    _, rows = romi.read_scan(SCAN, COLMAP)
    for k in (0, 15, 30, 45):
        meta = json.loads((SCAN / "metadata" / "images" / f"{k:05d}_rgb.json").read_text())
        commanded = romi.pose_from_commanded(*meta["approximate_pose"])
        colmap = rows[k].world_from_left
        assert np.linalg.norm(commanded[:3, 3] - colmap[:3, 3]) < 0.01  # the README: 3.2 mm on average
        assert commanded[:3, 0] @ colmap[:3, 0] > 0.99  # image x: the same horizontal direction
        assert commanded[:3, 2] @ colmap[:3, 2] > 0.9  # the camera is tilted about 20 deg down, commanded level


def test_a_scan_without_a_camera_model_is_one_line(tmp_path, capsys):
    (tmp_path / "images").mkdir()
    (tmp_path / "metadata" / "images").mkdir(parents=True)
    for k in range(2):
        (tmp_path / "images" / f"{k:05d}_rgb.jpg").write_bytes(b"")
        (tmp_path / "metadata" / "images" / f"{k:05d}_rgb.json").write_text(
            json.dumps({"approximate_pose": [75.0, 375.0, 80, 270.0, 0]}))
    from host.cli import main

    assert main(["import", "--romi", str(tmp_path), "--out", str(tmp_path / "x.mcap")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "colmap_camera" in err[0] and "--colmap-metadata" in err[0], err
    assert not (tmp_path / "x.mcap").exists()


@needs_scan
@pytest.mark.slow
def test_three_views_import_as_a_multiview_log_with_their_poses_and_workspace(tmp_path, capsys):
    from host.cli import main

    scan = tmp_path / "scan"
    (scan / "images").mkdir(parents=True)
    (scan / "metadata" / "images").mkdir(parents=True)
    for k in range(3):
        (scan / "images" / f"{k:05d}_rgb.jpg").symlink_to(SCAN / "images" / f"{k:05d}_rgb.jpg")
        (scan / "metadata" / "images" / f"{k:05d}_rgb.json").symlink_to(SCAN / "metadata" / "images" / f"{k:05d}_rgb.json")
    (scan / "metadata" / "images.json").symlink_to(SCAN / "metadata" / "images.json")
    log = tmp_path / "romi.mcap"
    assert main(["import", "--romi", str(scan), "--colmap-metadata", str(COLMAP), "--out", str(log)]) == 0
    reader = LogReader(log)
    assert reader.info().session["kind"] == romi.MULTIVIEW
    # the workspace box of metadata/images.json, mm -> m
    assert json.loads(reader.info().session["workspace_m"]) == pytest.approx([0.34, 0.44, 0.33, 0.41, -0.18, 0.105])
    records = reader.records(topics.PAIR)
    assert len(records) == 2
    _, rows = romi.read_scan(SCAN, COLMAP)
    for seq, rec in records.items():
        assert np.allclose(np.reshape(rec["world_from_left"], (4, 4)), rows[seq - 1].world_from_left)
        assert np.allclose(np.reshape(rec["world_from_right"], (4, 4)), rows[seq].world_from_left)
    # three views do not surround the plant: a one-line refusal, not a guess
    assert main(["analyze", str(log), "--out", str(tmp_path / "out")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3 distinct views" in err[0], err
