"""The turntable path (paper 004) on rendered views: ICP against a wrong turntable pose, leaf matching, truth."""

import math

import numpy as np
import pytest

from analysis import cloud
from analysis.evaluation import match_leaves, merged_point_labels, turntable_truth, view_point_labels
from analysis.logread import StereoPair
from analysis.turntable.plant import compute_traits
from analysis.turntable.settings import AnalysisSettings
from analysis.turntable.views import ViewProcessor, merge_views, register_views, rz
from analysis.stereo import Rectifier
from hil_sim import scene as sc
from hil_sim.optics import SimStereoRig
from hil_sim.render import StereoRenderer
from protocol import labels as L

VIEWS = 8
SIZE = (640, 512)


@pytest.fixture(scope="module")
def rendered():
    """Eight views of seed 5 at 640x512 through the analysis' own per-view step, with truth labels."""
    plant = sc.PlantScene.generate(5)
    rig = SimStereoRig.default(*SIZE)
    renderer = StereoRenderer(plant, rig)
    rect = Rectifier.from_calibration(rig.calibration)
    settings = AnalysisSettings()
    proc = ViewProcessor(rect, settings)
    views = []
    for k in range(VIEWS):
        angle = 2 * math.pi * k / VIEWS
        r = renderer.render(angle, exposure_s=0.0003, noise_seed=k)
        pair = StereoPair(k, k, angle, r.left.image, r.right.image)
        v = proc.process(pair, {})
        v["labels"] = view_point_labels(v, rect.rectify_left_labels(r.left.labels))
        views.append({key: v[key] for key in ("points", "colors", "labels")})
    return plant, views, settings


def _relative_errors(transforms, probe):
    """Per view: largest displacement (m) of probe points under its pose relative to view 0's."""
    ref = np.linalg.inv(transforms[0])
    return [float(np.abs(cloud.transform(probe, ref @ T) - probe).max()) for T in transforms]


PROBE = np.array([[0.15, 0.0, 0.2], [-0.15, 0.0, 0.35], [0.0, 0.15, 0.25], [0.0, -0.15, 0.15]])


def test_icp_keeps_exact_poses_nearly_exact(rendered):
    """On exact poses no correction cuts the alignment error by 10 %: the recorded poses stand."""
    _, views, settings = rendered
    diag = {}
    corrections = register_views([v["points"] for v in views], settings, diag)
    assert max(_relative_errors(corrections, PROBE)) < 0.001  # < 1 mm at 15 cm from the axis
    assert len(diag["icp"]) == 2 * (VIEWS - 1)


def test_icp_recovers_a_wrong_turntable_angle_and_axis(rendered):
    """Each view's angle off by up to 3 deg and the axis 5.8 mm off: ICP removes most of the misregistration."""
    _, views, settings = rendered
    rng = np.random.default_rng(1)
    errors_deg = np.concatenate([[0.0], rng.uniform(-3, 3, VIEWS - 1)])
    axis_offset = np.array([0.005, -0.003, 0.0])
    wrong = []
    for k, v in enumerate(views):
        T = rz(-math.radians(errors_deg[k]))  # the recorded angle is off by errors_deg
        T[:3, 3] = rz(-2 * math.pi * k / VIEWS)[:3, :3] @ axis_offset  # rotating about the wrong axis
        wrong.append(T)
    corrections = register_views([cloud.transform(v["points"], T) for v, T in zip(views, wrong)], settings)
    before = _relative_errors(wrong, PROBE)
    after = _relative_errors([C @ T for C, T in zip(corrections, wrong)], PROBE)
    assert max(before) > 0.015
    # at this half resolution the views are noisier than the demo's: ICP takes away a third of the error
    # here (at 1280x1024 four fifths, tests/bench/bench_turntable.py)
    assert max(after) < 0.85 * max(before)
    assert np.mean(after[1:]) < 0.75 * np.mean(before[1:])


def test_leaves_are_found_and_matched_to_the_true_leaves(rendered):
    plant, views, settings = rendered
    pts, _, provenance = merge_views(views, settings)
    labels = merged_point_labels([v["labels"] for v in views], provenance)
    assert len(labels) == len(pts)
    details, diag = {}, {}
    measured = compute_traits(pts, settings, diag, details)
    truth = plant.truth()
    by_sample = turntable_truth(truth, labels, details, diag)
    det = diag["leaf_detection"]
    assert det["true_leaves"] == 8
    assert det["recall"] >= 7 / 8 and det["precision"] == 1.0
    # every matched leaf's area and tilt are those of the true leaf it was matched to
    # at 640x512 a leaf hidden in some views comes out partial: the median leaf is tight, none is far off
    rows = {(t.sample, t.trait): t.value for t in measured}
    leaves = [s for s in by_sample if s.startswith("plant/leaf_")]
    area_err = [abs(rows[(s, "leaf_area")] / by_sample[s]["leaf_area"] - 1) for s in leaves]
    length_err = [abs(rows[(s, "leaf_length")] - by_sample[s]["leaf_length"]) for s in leaves]
    tilt_err = [abs(rows[(s, "mean_tilt_angle")] - by_sample[s]["mean_tilt_angle"]) for s in leaves]
    assert np.median(area_err) < 0.08 and max(area_err) < 0.3
    assert np.median(length_err) < 0.008 and max(length_err) < 0.025
    assert np.median(tilt_err) < 2.0 and max(tilt_err) < 6.0
    internodes = [s for s in by_sample if s.startswith("plant/internode_")]
    assert len(internodes) >= 5
    for s in internodes:
        assert rows[(s, "internode_distance")] == pytest.approx(by_sample[s]["internode_distance"], abs=0.012)


def test_match_leaves_rule():
    labels = np.array([10] * 6 + [11] * 4 + [11] * 5 + [4] * 5 + [12] * 2 + [4] * 3)
    members = [np.arange(0, 10), np.arange(10, 20), np.arange(20, 25)]
    # leaf 0: 6 of 10 points are 10 -> 10; leaf 1: 5 of 10 are 11 (half) -> 11; leaf 2: 2 of 5 are 12 -> none
    assert match_leaves(labels, members, [10, 11, 12]) == {0: 10, 1: 11}
    # two measured leaves claiming label 10: the one with more of its points wins
    labels2 = np.array([10] * 10 + [10] * 7 + [4] * 3)
    assert match_leaves(labels2, [np.arange(10), np.arange(10, 20)], [10]) == {0: 10}


def test_truth_obb_internodes_and_width_of_known_leaves():
    tex = np.full((4, 4, 3), 0.5, np.float32)
    leaves = [sc.leaf_surface(f"r{i}", [0, 0, z], math.radians(az), 0.12, 0.05, 0.0, label=L.leaf(i),
                              texture=tex, outline="rectangle", grid=(6, 4))
              for i, (z, az) in enumerate([(0.15, 0.0), (0.20, 180.0)])]
    stem = sc.Surface("stem", *sc.revolve([[0.004, 0.11], [0.004, 0.25]], 24), L.STEM, tex)
    truth = sc.Scene([stem, *leaves]).truth()
    for leaf in truth["leaves"]:
        assert leaf["obb_length"] == pytest.approx(0.12, abs=1e-9)
        assert leaf["obb_width"] == pytest.approx(0.05, abs=1e-9)
    assert truth["internode_distances"] == pytest.approx([0.05])
    # width from above: the two flat leaves point opposite ways from the axis, 0.24 m tip to tip,
    # and their far corners are 0.025 m to either side: diagonal of 0.24 x 0.05
    assert truth["plant_width"] == pytest.approx(math.hypot(0.24, 0.05), abs=1e-9)
    assert truth["surface_area"] == pytest.approx(2 * 0.12 * 0.05 + stem.triangle_areas_normals()[0].sum())


def test_log_without_camera_pose_is_a_one_line_error(tmp_path):
    """Without world_from_left the views cannot be placed on the turntable: the error names it, not "no plant"."""
    import dataclasses

    from analysis.logread import LogError
    from analysis.pipeline import analyze
    from protocol.logwrite import LogWriter

    calib = dataclasses.replace(SimStereoRig.default(320, 256).calibration, world_from_left=None)
    rng = np.random.default_rng(0)
    with LogWriter(tmp_path / "nopose.mcap") as w:
        w.metadata("phenorig.session", {"kind": "turntable"})
        w.write_calibration(calib, 0)
        for cam in ("left", "right"):
            w.write_image(cam, rng.integers(0, 256, (256, 320, 3), dtype=np.uint8), 1, 1, sequence=1)
        w.write_json("/rig/pair", {"trigger_id": 1, "view": 0, "turntable_angle_rad": 0.0}, 1, sequence=1)
    with pytest.raises(LogError, match=r"nopose.mcap: a turntable analysis needs the camera's pose.*no world_from_left.*calibration.json") as e:
        analyze(tmp_path / "nopose.mcap", tmp_path / "out", rrd=False)
    assert "\n" not in str(e.value)
