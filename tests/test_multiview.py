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
from tests.test_cli import phenorig

SMALL = {"fruits": 8, "n_views": 24, "image_size": (720, 540), "focal_px": 579.4, "permutations": 1,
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
    cloth = np.random.default_rng(0).normal(35, 4, (*scene.views[0].mask.shape, 3)).clip(0, 255).astype(np.uint8)
    for k, v in enumerate(scene.views):
        img = cloth.copy()
        img[v.mask] = (40, 140, 50)  # RGB
        paths.append(tmp_path / f"{k:05d}.png")
        cv2.imwrite(str(paths[-1]), img[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 1])
    views = scene.views
    rows = [PairRow(left=paths[k], right=paths[k + 1], view=k,
                    world_from_left=views[k].world_from_camera if poses else None,
                    world_from_right=views[k + 1].world_from_camera if poses else None)
            for k in range(len(views) - 1)]
    cam = CameraIntrinsics(views[0].K, np.zeros(5))
    rel = np.linalg.inv(views[1].world_from_camera) @ views[0].world_from_camera
    calib = StereoCalibration(scene.views[0].mask.shape[::-1], cam, cam, rel[:3, :3], rel[:3, 3])
    return import_rows(rows, calib, tmp_path / "scan.mcap", "multiview")


def cli_error(capsys, *args) -> str:
    """The one-line error of ``phenorig ARGS`` run in this process."""
    from host.cli import main

    assert main(list(args)) != 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in lines[0], lines
    return lines[0]


@pytest.fixture(scope="module")
def log(scene, tmp_path_factory):
    return _write_log(scene, tmp_path_factory.mktemp("log"))


@pytest.fixture(scope="module")
def few_log(scene, tmp_path_factory):
    """Three views of the scene: the settings are checked before any view is read."""
    from tests.multiview_scene import Scene

    few = Scene(scene.views[:3], scene.box, scene.node_positions_m, scene.angles_deg, scene.internodes_m, scene.sense)
    return _write_log(few, tmp_path_factory.mktemp("few"))


def test_analyze_of_a_multiview_log_writes_the_organs_cloud_and_recording(scene, log, tmp_path):
    out = tmp_path / "out"
    box = "[" + ", ".join(repr(float(v)) for v in scene.box) + "]"
    args = ["analyze", str(log), "--out", str(out), "--set", "multiview.voxel_m=0.001", "--set", f"multiview.box_m={box}"]
    proc = phenorig(*args)  # the one end-to-end run in a process of its own: the installed command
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
    # the turntable's plant traits, marked as measured on the carving, and one row per sample and trait
    carved = {r["trait"]: r for r in rows if r["sample"] == "plant" and r["method"].startswith("multiview_carve:")}
    assert {"plant_width", "convex_hull_volume"} <= set(carved)
    assert len({(r["sample"], r["trait"]) for r in rows}) == len(rows)


@pytest.mark.parametrize("bad, needle", [("angle_sense=up", "angle_sense"), ("voxel_m=-1", "voxel_m"),
                                         ("box_m=[0, 1, 0, 1, 0, 1]", "smaller box"),
                                         ("box_m=[1, 0, 0, 1, 0, 1]", "low < high")])
def test_a_setting_that_cannot_work_is_one_line(few_log, tmp_path, capsys, bad, needle):
    assert needle in cli_error(capsys, "analyze", str(few_log), "--out", str(tmp_path / "out"), "--set",
                               f"multiview.{bad}", "--no-rrd")


def test_an_earlier_analysis_stays_unless_forced(few_log, tmp_path, capsys):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "traits.csv").write_text("sample,trait,value,unit,method\n")
    assert "exists" in cli_error(capsys, "analyze", str(few_log), "--out", str(tmp_path / "out"))
    assert (tmp_path / "out" / "traits.csv").read_text() == "sample,trait,value,unit,method\n"


def test_a_multiview_log_without_poses_is_one_line(scene, tmp_path, capsys):
    from tests.multiview_scene import Scene

    few = Scene(scene.views[:3], scene.box, scene.node_positions_m, scene.angles_deg, scene.internodes_m, scene.sense)
    log = _write_log(few, tmp_path, poses=False)
    assert "world_from_left" in cli_error(capsys, "analyze", str(log), "--out", str(tmp_path / "out"))


def test_every_setting_is_documented():
    from analysis import settings as user_settings

    rows = user_settings.describe("multiview")
    assert rows and all(comment for _, _, comment in rows), [n for n, _, c in rows if not c]
    assert math.isfinite(MultiviewSettings().voxel_m)


@pytest.mark.slow
def test_the_romi_scan_imports_and_analyses_end_to_end(tmp_path, capsys):
    from host.cli import main
    from tests.conftest import SHARED_DATA

    scan = SHARED_DATA / "romi" / "real_plant"
    if not (scan / "images").is_dir():
        pytest.skip(f"the ROMI scan is not at {scan}")
    part = tmp_path / "scan"  # every other view: 30 views 12 deg apart still surround the plant
    (part / "images").mkdir(parents=True)
    (part / "metadata" / "images").mkdir(parents=True)
    for k in range(0, 60, 2):
        (part / "images" / f"{k:05d}_rgb.jpg").symlink_to(scan / "images" / f"{k:05d}_rgb.jpg")
        (part / "metadata" / "images" / f"{k:05d}_rgb.json").symlink_to(scan / "metadata" / "images" / f"{k:05d}_rgb.json")
    (part / "metadata" / "images.json").symlink_to(scan / "metadata" / "images.json")
    log = tmp_path / "romi.mcap"
    assert main(["import", "--romi", str(part), "--colmap-metadata",
                 str(SHARED_DATA / "romi" / "real_plant_colmap_camera_metadata"), "--out", str(log)]) == 0
    assert main(["analyze", str(log), "--out", str(tmp_path / "out"), "--no-rrd", "--set",
                 "multiview.voxel_m=0.001"]) == 0, capsys.readouterr().err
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


def _voxels(segments, size=0.001):
    """Integer voxel indices (origin at 0) of the union of (a, b, radius) cylinders (m)."""
    out = []
    for a, b, r in segments:
        a, b = np.asarray(a, float), np.asarray(b, float)
        lo, hi = np.floor((np.minimum(a, b) - r) / size), np.ceil((np.maximum(a, b) + r) / size)
        g = np.stack(np.meshgrid(*[np.arange(l, h + 1) for l, h in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
        c = (g + 0.5) * size
        t = np.clip((c - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        out.append(g[np.linalg.norm(c - (a + t[:, None] * (b - a)), axis=1) <= r])
    idx = np.unique(np.concatenate(out).astype(np.int64), axis=0)
    shift = idx.min(axis=0)
    return idx - shift, shift * size, size


def test_a_leaf_blade_beside_a_fruit_is_not_counted_as_an_organ():
    from analysis.multiview import organs, skeleton

    segs = [((0, 0, 0.0), (0, 0, 0.18), 0.0015)]
    heights = [0.03, 0.06, 0.09, 0.12, 0.15]
    for k, z in enumerate(heights):
        az = math.radians(137.5 * k)
        d = np.array([math.cos(az) * 0.8, math.sin(az) * 0.8, 0.6])
        segs.append(((0, 0, z), tuple(np.array([0, 0, z]) + 0.025 * d), 0.001))
    # a blade 8 mm wide at the second node, standing out 90 deg round from its fruit
    az = math.radians(137.5 + 90)
    out, across = np.array([math.cos(az), math.sin(az), 0.3]), np.array([-math.sin(az), math.cos(az), 0.0])
    for f in np.linspace(-1, 1, 9):
        a = np.array([0, 0, 0.06]) + 0.004 * f * across
        segs.append((tuple(a), tuple(a + 0.02 * out), 0.0006))
    idx, lo, size = _voxels(segs)
    tree = skeleton.build(idx, lo, size, 0.002, 20, 0.0)
    counted = {}
    for leaf_section in (2.0, 0.0):
        s = MultiviewSettings(voxel_m=size, leaf_section=leaf_section)
        stem = organs.main_stem(tree, s)
        counted[leaf_section] = organs.find_organs(tree, stem, s)
    assert len(counted[2.0]) == len(heights)
    assert np.allclose([o.position_m for o in counted[2.0]], heights, atol=0.004)
    assert len(counted[0.0]) == len(heights) + 1  # the blade, kept when the rule is off
