"""The per-pair canopy analysis (analysis/canopy/) on simulator output against its truth."""

import cv2
import numpy as np
import pytest

from analysis.canopy.pair import CanopyPairAnalyzer, segmentation_accuracy
from analysis.stereo import Rectifier
from hil_sim import canopy as C
from hil_sim.render import AMBIENT_DN_PER_S, StereoRenderer

SIZE = (640, 512)


@pytest.fixture(scope="module")
def pair():
    scene = C.CanopyScene.generate(21, lai=1.8, spikes=True)
    rig = C.nadir_rig(*SIZE, scene.params["camera_height_m"])
    scene.footprint_rig = rig
    out = StereoRenderer(scene, rig).render(0.0, C.exposure_for_white_level(300, scene), strobe_overlap_s=0.0,
                                            ambient=AMBIENT_DN_PER_S * C.SKY_LUX / C.REFERENCE_LUX, noise_seed=3)
    rect = Rectifier.from_calibration(rig.calibration)
    analyzer = CanopyPairAnalyzer(rect)
    return {"scene": scene, "rig": rig, "truth": scene.truth(), "out": out, "rect": rect, "analyzer": analyzer,
            "result": analyzer.analyze(out.left.image, out.right.image)}


def true_disparity(p):
    """The renderer's exact depth turned into rectified-left disparity (depth along the rectified axis)."""
    rect, out = p["rect"], p["out"]
    (m1, m2), _ = rect.maps
    depth = cv2.remap(out.left.depth, m1, m2, cv2.INTER_NEAREST)
    w, h = SIZE
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    P1 = rect.P1
    ray_rect = np.stack([(u - P1[0, 2]) / P1[0, 0], (v - P1[1, 2]) / P1[1, 1], np.ones_like(u)], -1)
    z_left_per_z_rect = (ray_rect @ np.asarray(rect.R1))[..., 2]  # the same ray's z in the left frame
    z_rect = depth / z_left_per_z_rect
    d = (rect.focal_px * rect.baseline_m / z_rect).astype(np.float32)
    d[~np.isfinite(d)] = np.nan
    return d


def test_ground_and_heights_from_a_rendered_pair(pair):
    r, t = pair["result"], pair["truth"]
    assert r["diagnostics"]["ground"].startswith("RANSAC plane of the soil")
    assert r["diagnostics"]["camera_height_m"] == pytest.approx(pair["scene"].params["camera_height_m"], abs=0.02)
    for q in ("p50", "p75", "p95"):
        assert r["traits"][f"canopy_height_{q}"][0] == pytest.approx(t[f"canopy_height_{q}"], abs=0.02)
    assert r["traits"]["plant_height"][0] == pytest.approx(t["plant_height"], abs=0.05)
    assert r["traits"]["spike_top_height"][0] == pytest.approx(t["spike_top_height"], abs=0.03)


def test_segmentation_of_a_rendered_pair(pair):
    r = pair["result"]
    acc = segmentation_accuracy(r["mask"], pair["out"].left.labels, pair["rect"])
    assert acc > 0.9
    assert r["diagnostics"]["gap_fraction"] == pytest.approx(1 - pair["truth"]["plant_pixel_share"], abs=0.06)
    assert r["diagnostics"]["spike_objects"] >= 1


def test_surface_steps_on_the_exact_depth(pair):
    """Mesh and local fits fed with the simulator's exact depth: what is left is the methods' own error."""
    d = true_disparity(pair)
    res = pair["analyzer"].analyze(pair["out"].left.image, pair["out"].right.image, disparity=(d, d))["traits"]
    t = pair["truth"]
    # without paper 000's Canny rule (CanopySettings.canny) the ROIs that pass the depth rules on exact depth
    # favour the flatter leaf parts: 1..4 deg flat on the benchmark's plots (3.2 here when this was written);
    # on matched depth the stereo noise steepens small planes by about as much
    assert -4.5 < res["mean_tilt_angle"][0] - t["mean_tilt_angle_visible"] < 1.0
    assert res["mean_tilt_angle_delaunay"][0] == pytest.approx(t["mean_tilt_angle_visible"], abs=4.0)
    # Paper 000's Delaunay LAI reads low even on exact depth at this test's 640x512: narrow and steep leaves
    # lose triangles to the giant-triangle cut (0.68 against 0.99 visible when this was written; the
    # benchmark's 1280x1024 figure is canopy_lai_delaunay_visible_mape). Held to that known behaviour.
    assert 0.6 * t["lai_visible"] < res["lai_delaunay"][0] < 1.05 * t["lai_visible"]
    assert res["lai"][0] == pytest.approx(t["lai"], rel=0.3)
    lad = np.array([res[f"lad_{5 * i}_{5 * i + 5}"][0] for i in range(18)])
    assert lad.sum() == pytest.approx(1.0)


def test_pair_traits_have_units_and_methods(pair):
    traits = pair["result"]["traits"]
    for name in ("leaf_area", "lai", "mean_tilt_angle", "canopy_height_p50", "canopy_height_p75",
                 "canopy_height_p95", "plant_height", "lad_0_5", "lad_85_90"):
        value, unit, method = traits[name]
        assert unit and method
    assert traits["lai"][1] == "m2/m2" and traits["mean_tilt_angle"][1] == "deg" and traits["plant_height"][1] == "m"


def test_an_imported_log_is_analysed_as_a_canopy():
    from analysis.logread import LogInfo
    from analysis.pipeline import detect_kind

    assert detect_kind(LogInfo(pair_calibration(), {}, None)) == "canopy"


def pair_calibration():
    return C.nadir_rig(*SIZE).calibration


@pytest.mark.slow
def test_scan_then_analyze_from_the_command_line(tmp_path):
    import csv
    import subprocess
    import sys
    from pathlib import Path

    cfg = (Path(__file__).parents[1] / "device/configs/sim-canopy.toml").read_text()
    cfg = cfg.replace("width = 1280", "width = 640").replace("height = 1024", "height = 512")
    cfg = cfg.replace("pairs = 4 ", "pairs = 2 ")
    (tmp_path / "rig.toml").write_text(cfg)
    run = [sys.executable, "-m", "host.cli"]
    scan = subprocess.run(run + ["scan", "--config", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "x.mcap")],
                          capture_output=True, text=True, timeout=600)
    assert scan.returncode == 0, scan.stderr
    ana = subprocess.run(run + ["analyze", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "d"), "--no-rrd"],
                         capture_output=True, text=True, timeout=600)
    assert ana.returncode == 0, ana.stderr
    rows = list(csv.DictReader(open(tmp_path / "d" / "traits.csv")))
    samples = {r["sample"] for r in rows}
    assert samples == {"pair_0000", "pair_0001"}
    names = {r["trait"] for r in rows if r["sample"] == "pair_0000"}
    assert {"leaf_area", "lai", "mean_tilt_angle", "canopy_height_p50", "canopy_height_p75", "canopy_height_p95",
            "plant_height"} <= names and sum(n.startswith("lad_") for n in names) == 18
    truth = list(csv.DictReader(open(tmp_path / "d" / "truth.csv")))
    heights = [r for r in truth if r["trait"] == "canopy_height_p50"]
    assert len(heights) == 2 and all(float(r["abs_error"]) < 0.02 for r in heights)
    # the pairs went through a pool of worker processes (the default); in this process alone, the same table
    one = subprocess.run(run + ["analyze", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "one"), "--no-rrd",
                                "--workers", "1"], capture_output=True, text=True, timeout=600)
    assert one.returncode == 0, one.stderr
    assert (tmp_path / "one" / "traits.csv").read_text() == (tmp_path / "d" / "traits.csv").read_text()


def test_pairs_that_do_not_match_are_skipped_and_a_log_of_noise_is_refused(pair, tmp_path):
    import csv

    from tests.test_cli import assert_one_line_error, phenorig

    w, h = SIZE
    noise = np.random.default_rng(0).integers(0, 256, (2, h, w, 3), dtype=np.uint8)
    pair["rig"].calibration.save(tmp_path / "calib.json")

    def log_of(pairs, name):
        for side in ("left", "right"):
            (tmp_path / name / side).mkdir(parents=True)
        for k, (left, right) in enumerate(pairs):
            for side, img in (("left", left), ("right", right)):
                cv2.imwrite(str(tmp_path / name / side / f"{k}.png"), img[:, :, ::-1])
        proc = phenorig("import", "--left", str(tmp_path / name / "left"), "--right", str(tmp_path / name / "right"),
                        "--calib", str(tmp_path / "calib.json"), "--out", str(tmp_path / f"{name}.mcap"))
        assert proc.returncode == 0, proc.stderr
        return str(tmp_path / f"{name}.mcap")

    proc = phenorig("analyze", log_of([noise], "noise"), "--out", str(tmp_path / "a"), "--no-rrd")
    assert_one_line_error(proc, "noise.mcap", "none of its 1 pairs could be measured", "left-right check")
    out = pair["out"]
    proc = phenorig("analyze", log_of([noise, (out.left.image, out.right.image)], "mixed"), "--out",
                    str(tmp_path / "b"), "--no-rrd")
    assert proc.returncode == 0, proc.stderr
    assert "1 of 2 pairs skipped (pair_0000)" in proc.stderr
    assert {r["sample"] for r in csv.DictReader(open(tmp_path / "b" / "traits.csv"))} == {"pair_0001"}


def test_a_closed_canopy_takes_the_ground_from_the_calibration_or_names_what_is_missing(pair):
    """Too little soil to fit the ground: the calibration's pose (or height) places it; without either the pair
    is skipped with a reason naming both, never measured from a guessed plane."""
    import dataclasses

    from analysis.canopy import geometry as canopy
    from analysis.canopy.pair import calibration_ground
    from analysis.canopy.settings import CanopySettings

    closed = CanopySettings(min_soil_points=10**9)
    calib = pair["rect"].calib
    assert calib.world_from_left is not None
    normal, d = calibration_ground(pair["rect"])
    ground_in_world = np.array([0.3, -0.2, 0.0, 1.0])  # a point on the ground (world z = 0)
    in_rect = np.linalg.inv(pair["rect"].world_from_rectified()) @ ground_in_world
    assert canopy.heights(in_rect[:3], normal, d) == pytest.approx(0.0, abs=1e-9)
    posed = CanopyPairAnalyzer(pair["rect"], closed).analyze(pair["out"].left.image, pair["out"].right.image)
    assert posed["diagnostics"]["ground"].startswith("the calibration's camera pose")
    assert posed["traits"]["canopy_height_p95"][0] == pytest.approx(pair["truth"]["canopy_height_p95"], abs=0.02)

    bare = Rectifier.from_calibration(dataclasses.replace(calib, world_from_left=None, camera_height_m=None))
    skipped = CanopyPairAnalyzer(bare, closed).analyze(pair["out"].left.image, pair["out"].right.image)
    assert not skipped["traits"]
    reason = skipped["diagnostics"]["skipped"]
    assert "world_from_left" in reason and "camera_height_m" in reason and "\n" not in reason

    height = Rectifier.from_calibration(dataclasses.replace(calib, world_from_left=None,
                                                            camera_height_m=float(calib.world_from_left[2, 3])))
    by_height = CanopyPairAnalyzer(height, closed).analyze(pair["out"].left.image, pair["out"].right.image)
    assert by_height["traits"]["canopy_height_p95"][0] == pytest.approx(pair["truth"]["canopy_height_p95"], abs=0.03)
