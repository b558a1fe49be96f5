"""The multiview analysis: a synthetic plant carved from its masks gives its known angles and internodes; the
command runs on a multiview log; the score aligns sequences as documented."""

from __future__ import annotations

import csv
import math

import cv2
import numpy as np
import pytest

from analysis.importer import import_rows
from analysis.multiview import score
from analysis.multiview.analyze import measure
from analysis.multiview.organs import divergence_angles
from analysis.multiview.settings import MultiviewSettings
from analysis.pairs_csv import PairRow
from protocol.calibration import CameraIntrinsics, StereoCalibration
from tests.multiview_scene import make_scene
from tests.test_cli import assert_one_line_error, phenorig

SMALL = {"fruits": 8, "n_views": 36, "image_size": (720, 540), "focal_px": 579.4, "permutations": 1,
         "internodes_mm": (8, 20)}
SETTINGS = MultiviewSettings(voxel_m=0.001)


@pytest.fixture(scope="module")
def scene():
    return make_scene(1, **SMALL)


@pytest.fixture(scope="module")
def measured(scene):
    return measure(scene.views, scene.box, SETTINGS)


def test_the_carved_skeleton_gives_the_known_divergence_angles_and_internodes(scene, measured):
    rows, details = measured
    found = details["organs"]
    assert len(found) == len(scene.node_positions_m)
    angles = {int(r.sample[-2:]): r.value for r in rows if r.trait == "divergence_angle"}
    internodes = {int(r.sample[-2:]): r.value for r in rows if r.trait == "internode_distance"}
    assert sorted(angles) == list(range(1, len(found)))
    err = score.circular_difference([angles[k] for k in sorted(angles)], scene.angles_deg)
    assert err.max() < 8.0, (err, scene.angles_deg)
    d = np.abs(np.array([internodes[k] for k in sorted(internodes)]) - scene.internodes_m)
    assert d.max() < 0.0015, d
    assert all(0 <= a < 360 for a in angles.values())
    height = next(r.value for r in rows if r.trait == "plant_height")
    assert 0.26 < height < 0.31


def test_the_angles_turn_the_spiral_s_own_way_unless_told(scene, measured):
    _, details = measured
    auto, sense = divergence_angles(details["stem"], details["organs"], "auto")
    assert sense == scene.sense
    other = "cw" if sense == "ccw" else "ccw"
    forced, _ = divergence_angles(details["stem"], details["organs"], other)
    assert np.allclose((np.array(auto) + np.array(forced)) % 360.0, 0.0, atol=1e-6)


def test_the_score_aligns_by_the_best_shift_and_differs_circularly():
    truth_a = [137.0, 140.0, 270.0, 225.0, 265.0, 130.0]
    truth_d = [10.0, 5.0, 8.0, 2.0, 14.0, 7.0]
    measured_a = [100.0, 358.0, *[a + 2 for a in truth_a]]  # two extra organs below, then the hand's, 2 deg off
    measured_d = [30.0, 20.0, *[d + 1 for d in truth_d]]
    s = score.score(measured_a, measured_d, truth_a, truth_d)
    assert s["shift"] == 2 and s["compared"] == 6 and s["angles_found"] == 8
    assert s["angle_mae_deg"] == pytest.approx(2.0) and s["internode_mae_mm"] == pytest.approx(1.0)
    assert score.circular_difference([359.0], [1.0])[0] == pytest.approx(2.0)


def test_measures_in_radians_are_read_as_degrees(tmp_path):
    (tmp_path / "m.json").write_text('{"angles": [2.356194490192345, 4.71238898038469], "internodes": [37, 0]}')
    angles, internodes = score.read_measures(tmp_path / "m.json")
    assert angles == pytest.approx([135.0, 270.0]) and internodes == [37.0, 0.0]


def _write_log(scene, tmp_path, poses: bool = True):
    """The scene as a multiview log: each mask drawn green on dark cloth, consecutive views paired."""
    paths = []
    rng = np.random.default_rng(0)
    for k, v in enumerate(scene.views):
        img = rng.normal(35, 4, (*v.mask.shape, 3)).clip(0, 255).astype(np.uint8)
        img[v.mask] = (40, 140, 50)  # RGB
        paths.append(tmp_path / f"{k:05d}.png")
        cv2.imwrite(str(paths[-1]), img[..., ::-1])
    views = scene.views
    rows = [PairRow(left=paths[k], right=paths[k + 1], view=k,
                    world_from_left=views[k].world_from_camera if poses else None,
                    world_from_right=views[k + 1].world_from_camera if poses else None)
            for k in range(len(views) - 1)]
    cam = CameraIntrinsics(views[0].K, np.zeros(5))
    rel = np.linalg.inv(views[1].world_from_camera) @ views[0].world_from_camera
    calib = StereoCalibration(scene.views[0].mask.shape[::-1], cam, cam, rel[:3, :3], rel[:3, 3])
    return import_rows(rows, calib, tmp_path / "scan.mcap", "multiview")


def test_analyze_of_a_multiview_log_writes_the_organs_cloud_and_recording(scene, tmp_path):
    log = _write_log(scene, tmp_path)
    out = tmp_path / "out"
    box = "[" + ", ".join(repr(float(v)) for v in scene.box) + "]"
    args = ["analyze", str(log), "--out", str(out), "--set", "multiview.voxel_m=0.001", "--set", f"multiview.box_m={box}"]
    proc = phenorig(*args)
    assert proc.returncode == 0, proc.stderr
    for name in ("traits.csv", "cloud.ply", "analysis.rrd", "settings.toml"):
        assert (out / name).is_file(), name
    with open(out / "traits.csv") as f:
        rows = list(csv.DictReader(f))
    organs = sorted({r["sample"] for r in rows if r["sample"].startswith("plant/organ_")})
    assert organs == [f"plant/organ_{k:02d}" for k in range(len(scene.node_positions_m))]
    angles = [float(r["value"]) for r in rows if r["trait"] == "divergence_angle"]
    assert np.mean(score.circular_difference(angles, scene.angles_deg)) < 8.0
    assert {r["unit"] for r in rows if r["trait"] == "internode_distance"} == {"m"}
    assert_one_line_error(phenorig(*args), "exists")  # an earlier analysis stays unless --force
    for k, (bad, needle) in enumerate((("angle_sense=up", "angle_sense"), ("voxel_m=-1", "voxel_m"),
                                       ("box_m=[0, 1, 0, 1, 0, 1]", "smaller box"),
                                       ("box_m=[1, 0, 0, 1, 0, 1]", "low < high"))):
        assert_one_line_error(phenorig("analyze", str(log), "--out", str(tmp_path / f"bad{k}"), "--set",
                                       f"multiview.{bad}"), needle)


def test_a_multiview_log_without_poses_is_one_line(scene, tmp_path):
    from tests.multiview_scene import Scene

    few = Scene(scene.views[:3], scene.box, scene.node_positions_m, scene.angles_deg, scene.internodes_m, scene.sense)
    log = _write_log(few, tmp_path, poses=False)
    assert_one_line_error(phenorig("analyze", str(log), "--out", str(tmp_path / "out")), "world_from_left")


def test_every_setting_is_documented():
    from analysis import settings as user_settings

    rows = user_settings.describe("multiview")
    assert rows and all(comment for _, _, comment in rows), [n for n, _, c in rows if not c]
    assert math.isfinite(MultiviewSettings().voxel_m)


@pytest.mark.slow
def test_the_romi_scan_imports_and_analyses_end_to_end(tmp_path):
    from tests.conftest import SHARED_DATA

    scan = SHARED_DATA / "romi" / "real_plant"
    if not (scan / "images").is_dir():
        pytest.skip(f"the ROMI scan is not at {scan}")
    log = tmp_path / "romi.mcap"
    proc = phenorig("import", "--romi", str(scan), "--colmap-metadata",
                    str(SHARED_DATA / "romi" / "real_plant_colmap_camera_metadata"), "--out", str(log))
    assert proc.returncode == 0, proc.stderr
    proc = phenorig("analyze", str(log), "--out", str(tmp_path / "out"), "--no-rrd")
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "out" / "traits.csv") as f:
        rows = list(csv.DictReader(f))
    organs = sorted({r["sample"] for r in rows if r["sample"].startswith("plant/organ_")})
    assert 15 <= len(organs) <= 45 and organs[0] == "plant/organ_00"
    angles = [float(r["value"]) for r in rows if r["trait"] == "divergence_angle"]
    internodes = [float(r["value"]) for r in rows if r["trait"] == "internode_distance"]
    assert len(angles) == len(internodes) == len(organs) - 1
    assert all(0 <= a < 360 for a in angles) and all(0 <= d < 0.1 for d in internodes)
    height = next(float(r["value"]) for r in rows if r["trait"] == "plant_height")
    assert 0.15 < height < 0.3  # the workspace box is 285 mm tall
    assert (tmp_path / "out" / "cloud.ply").stat().st_size > 0
