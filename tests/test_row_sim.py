"""Every step of the row analysis on simulator output, against the simulator's truth (640x512 renders)."""

import csv

import cv2
import numpy as np
import pytest

from analysis.row import geometry as row_geometry, keypoints as rk, pair as ra, truth as row_truth
from analysis.row.settings import RowSettings
from analysis import segment
from analysis.logread import StereoPair
from analysis.stereo import Rectifier
from hil_sim.field import FieldScene
from hil_sim.optics import SimStereoRig
from hil_sim.render import StereoRenderer
from protocol import labels as L

T_S, TRAVEL = 0.37, 1.0


@pytest.fixture(scope="module")
def view():
    scene = FieldScene.generate(3, n_plants=9, wind_m_s=3.0)
    rig = SimStereoRig.field_side_view(640, 512)
    out = StereoRenderer(scene, rig).render(0.0, 3e-4, rig_offset_m=(TRAVEL, 0, 0), surfaces=scene.at_time(T_S))
    pair = StereoPair(1, 0, 0.0, out.left.image, out.right.image,
                      {"left_depth": out.left.depth, "left_labels": out.left.labels})
    rect = Rectifier.from_calibration(rig.calibration)
    proc = ra.RowPairProcessor(rect, RowSettings(), rk.AnnotationKeypoints())
    left, right = rect.rectify(pair.left, pair.right)
    gl, gr = (cv2.cvtColor(i, cv2.COLOR_RGB2GRAY) for i in (left, right))
    disp = ra.compute_disparity(gl, gr, proc.stereo)
    disp[cv2.blur(gl, (5, 5)) < proc.s.min_intensity] = np.nan
    P = proc.points_image(disp)
    (m1, m2), _ = rect.maps
    truth_ids = cv2.remap(out.left.plant_ids, m1, m2, cv2.INTER_NEAREST)
    truth_labels = cv2.remap(out.left.labels, m1, m2, cv2.INTER_NEAREST)
    pt = scene.pair_truth(T_S, TRAVEL)
    return {"scene": scene, "pair": pair, "proc": proc, "left": left, "P": P, "truth_ids": truth_ids,
            "truth_labels": truth_labels, "pt": pt, "colour": segment.plant_mask(left)}


@pytest.fixture(scope="module")
def pre(view):
    proc = view["proc"]
    pix, pix_vox, V, ground, loose = proc.preprocess(view["P"], 1, colour_mask=view["colour"])
    stems = proc.find_stems(view["P"].reshape(-1, 3)[pix[~loose[pix_vox]]], ground)  # as process() does
    return pix, pix_vox, V, ground, stems


def test_pair_truth_is_the_scene_at_that_instant(view):
    pt, scene = view["pt"], view["scene"]
    full = {p["plant_id"]: p for p in scene.truth(T_S)["plants"]}
    assert pt["travel_m"] == TRAVEL and pt["time_s"] == T_S and pt["plants"]
    for p in pt["plants"]:
        assert p["row"] == "front" and abs(p["position"][0] - TRAVEL) <= 1.6
        assert p == full[p["plant_id"]]
        assert 0.01 < p["stem_diameter"] < 0.03 and p["convex_hull_volume"] > 0 and p["surface_area"] > p["leaf_area"]
    still = {p["plant_id"]: p for p in scene.pair_truth(0.0, TRAVEL)["plants"]}
    angles = [(lf["leaf_angle_deg"], still[p["plant_id"]]["leaves"][i]["leaf_angle_deg"])
              for p in pt["plants"] for i, lf in enumerate(p["leaves"])]
    assert max(abs(a - b) for a, b in angles) > 0.5  # the wind moved the leaves between the two instants
    nodes = [(lf["node_height"], still[p["plant_id"]]["leaves"][i]["node_height"])
             for p in pt["plants"] for i, lf in enumerate(p["leaves"])]
    assert all(a == b for a, b in nodes)  # and not the collars


def test_ground_and_background_row_removed(view, pre):
    pix, _, _, ground, _ = pre
    assert np.degrees(np.arccos(ground.normal[2])) < 1.0 and abs(ground.d) < 0.005  # the soil is z = 0
    pts = view["P"].reshape(-1, 3)[pix]
    assert pts[:, 1].max() <= view["proc"].s.background_cut_m
    front = {p["plant_id"] for p in view["pt"]["plants"]}
    ids = view["truth_ids"].reshape(-1)[pix]
    assert np.isin(ids, list(front)).mean() > 0.9  # what is left is the front row's plants


def test_stems_are_found_where_the_plants_stand(view, pre):
    _, _, _, ground, stems = pre
    pt = view["pt"]
    proc = view["proc"]
    xs = [float(row_geometry.stem_point_at(s, ground, 0.1)[0]) for s in stems]
    truth_x = {p["plant_id"]: p["position"][0] - TRAVEL for p in pt["plants"]}
    for x in xs:
        assert min(abs(x - t) for t in truth_x.values()) < 0.015
    # every front-row stem standing in the matched part of the image is found
    w = proc.size[0]
    for pid, tx in truth_x.items():
        u = proc._project(np.array([[tx, pt["plants"][0]["position"][1], 0.1]]))[0, 0]
        if proc.valid_from_col + 20 < u < w - 20:
            assert min(abs(x - tx) for x in xs) < 0.015, f"plant {pid} at {tx:.3f} m not found"


def test_most_plant_points_go_to_their_own_plant(view, pre):
    pix, pix_vox, V, ground, stems = pre
    plant_of = view["proc"].assign_plants(V, ground, stems)[pix_vox]
    ids = view["truth_ids"].reshape(-1)[pix]
    right = 0
    for k, s in enumerate(stems):
        tp = row_truth.truth_plant(view["pt"], float(row_geometry.stem_point_at(s, ground, 0.1)[0]))
        right += int(((plant_of == k) & (ids == tp["plant_id"])).sum())
    assert right / max(1, (plant_of >= 0).sum()) > 0.6


def test_stem_diameter_of_the_stems_in_view(view, pre):
    _, _, _, ground, stems = pre
    proc, errs = view["proc"], []
    for s in stems:
        r = proc.stem_radius(view["colour"], view["P"], ground, s)
        tp = row_truth.truth_plant(view["pt"], float(row_geometry.stem_point_at(s, ground, 0.1)[0]))
        if r is not None:
            errs.append(2 * r - tp["stem_diameter"])
    assert len(errs) >= 3
    assert np.median(np.abs(errs)) < 0.003  # 2 mm pixels at 640x512


def test_annotated_keypoints_lie_on_their_leaf(view):
    proc = view["proc"]
    trips = proc.keypoints.triplets(rk.PairContext(view["pair"], proc.rect, view["left"], pair_truth=view["pt"]))
    assert len(trips) >= 10
    labels, ids = view["truth_labels"], view["truth_ids"]
    on = 0
    for t in trips:
        pid, index = t.ref
        # the midrib half way between C and M shows that leaf of that plant
        u, v = np.rint(0.5 * (t.c + t.m)).astype(int)
        on += int(labels[v, u] == L.leaf(index) and ids[v, u] == pid)
    assert on / len(trips) > 0.85


def test_leaf_angle_and_node_height_from_the_stereo_points(view):
    res = view["proc"].process(view["pair"], view["pt"])
    truth = {(p["plant_id"], lf["index"]): lf for p in view["pt"]["plants"] for lf in p["leaves"]}
    angle = [lv.leaf_angle - truth[lv.ref]["leaf_angle_deg"] for lv in res.leaves]
    node = [lv.node_height - truth[lv.ref]["node_height"] for lv in res.leaves]
    assert len(angle) >= 8
    assert np.mean(np.abs(angle)) < 5.0  # paper 002: MAE < 5 deg
    assert np.mean(np.abs(node)) < 0.02  # paper 002: MAE < 3.5 cm
    whole = [p for p in res.plants if p is not None and p.whole]
    assert whole and all(set(p.traits) >= {"plant_height", "plant_width", "convex_hull_volume", "surface_area"}
                         for p in whole)


def test_the_processor_needs_the_heads_pose():
    import dataclasses

    calib = dataclasses.replace(SimStereoRig.field_side_view(320, 256).calibration, world_from_left=None)
    with pytest.raises(ValueError, match="world_from_left"):
        ra.RowPairProcessor(Rectifier.from_calibration(calib), RowSettings())


@pytest.mark.slow
def test_scan_then_analyze_a_field_pass(tmp_path):
    """`phenorig scan --config sim-field.toml` then `phenorig analyze`: kind 'row' by itself, traits per plant
    and leaf, truth of the same samples."""
    from analysis.logread import LogReader
    from analysis.pipeline import analyze, detect_kind
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    # 30 plants: the simulated vehicle drives from the moment the rig is built, and a loaded machine takes a while
    cfg = config.load(config.builtin("sim-field")).with_values(sim={"width": 640, "height": 512, "n_plants": 30},
                                                               plan={"pairs": 4})
    with Rig(cfg) as rig:
        run_scan(rig, tmp_path / "field.mcap")
    assert detect_kind(LogReader(tmp_path / "field.mcap").info()) == "row"
    result = analyze(tmp_path / "field.mcap", tmp_path / "out", rrd=False)
    with open(tmp_path / "out" / "traits.csv") as f:
        rows = list(csv.DictReader(f))
    traits = {r["trait"] for r in rows}
    assert {"leaf_angle", "node_height"} <= traits
    assert all(r["unit"] and r["method"] for r in rows)
    assert any("/leaf_" in r["sample"] for r in rows)
    angle = [r for r in result.truth_rows if r["trait"] == "leaf_angle"]
    # At 640x512, with 32-48 leaves, the figures move between runs (the trigger instants, and so the views and the
    # wind's phase, differ): over 22 runs here (10 without wind) the median error was 1.8-3.2 deg and the mean
    # 2.7-8.2 deg, and 12.8 deg once, from a tail of a few leaves; one CI run had a median of 4.06. The margins
    # catch a broken measurement (tens of degrees on most leaves), not a drift: bench_row does.
    errors = [r["abs_error"] for r in angle]
    assert len(angle) >= 5 and np.median(errors) < 5.0 and np.mean(errors) < 16.0
    assert (tmp_path / "out" / "truth.csv").exists() and (tmp_path / "out" / "cloud.ply").exists()
    # the offline re-selection (tests/bench/row_reselect.py) gives what analyze gave, from its cached pairs too
    from tests.bench.row_reselect import pair_results, truth_rows

    for _ in range(2):
        again = truth_rows(*pair_results(tmp_path / "field.mcap", tmp_path / "cache"), RowSettings())
        assert again == result.truth_rows


def test_the_neither_set_of_the_keypoint_scores_keeps_leaves_whose_m_or_s_leaves_the_image(view):
    proc = view["proc"]
    ctx = rk.PairContext(view["pair"], proc.rect, view["left"], pair_truth=view["pt"])
    whole = rk.AnnotationKeypoints(min_visible=0.0).triplets(ctx)
    collar_in = rk.AnnotationKeypoints(min_visible=0.0, whole_in_image=False).triplets(ctx)
    refs = {t.ref for t in whole}
    assert refs <= {t.ref for t in collar_in}
    extra = [t for t in collar_in if t.ref not in refs]
    assert extra  # in this view some leaves reach out of the image
    h, w = view["left"].shape[:2]
    for t in extra:
        assert 0 <= t.c[0] < w and 0 <= t.c[1] < h
        assert not all(8 <= p[0] < w - 8 and 8 <= p[1] < h - 8 for p in (t.c, t.m, t.s))
