"""The seedling analysis (paper 003): every step on simulator output against its truth, and the command line."""

import csv
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from analysis import evaluation as ev
from analysis.seedling import analyze as sa, pair as sp
from analysis.logread import LogError, StereoPair
from analysis.stereo import Rectifier
from hil_sim import seedlings as sd
from hil_sim.render import StereoRenderer
from protocol import labels as L

SIZE = (1226, 1028)  # half of paper 003's sensor: 0.42 mm per pixel on the leaves


def render_pair(scene, size=SIZE, seed=0):
    rig = sd.seedling_rig(*size)
    out = StereoRenderer(scene, rig).render(0.0, 7e-5, noise_seed=seed)
    pair = StereoPair(1, 0, 0.0, out.left.image, out.right.image, {"left_labels": out.left.labels})
    return rig, pair


@pytest.fixture(scope="module")
def seedling():
    scene = sd.SeedlingScene.generate(2, n_leaves=4)
    rig, pair = render_pair(scene, seed=2)
    rect = Rectifier.from_calibration(rig.calibration)
    analyzer = sp.SeedlingAnalyzer(rect)
    view = analyzer.process(pair, {})
    (m1, m2), _ = rect.maps
    labels = cv2.remap(pair.truth["left_labels"], m1, m2, cv2.INTER_NEAREST)
    return {"scene": scene, "truth": scene.truth(), "pair": pair, "rect": rect, "analyzer": analyzer, "view": view,
            "labels": labels}


def test_leaf_mask_edges_are_unbiased(seedling):
    labels, mask = seedling["labels"], seedling["view"]["mask"]
    leaf = L.is_leaf(labels)
    extra = np.sum(mask & ~leaf & (labels != L.STEM))
    missing = np.sum(leaf & ~mask)
    assert abs(int(extra) - int(missing)) < 0.01 * leaf.sum()  # the colour window alone: +1.5 %
    assert extra + missing < 0.03 * leaf.sum()


def test_blade_mask_drops_petioles_keeps_blades(seedling):
    labels, blade = seedling["labels"], seedling["view"]["blade"]
    stem = labels == L.STEM
    assert np.sum(blade & stem) < 0.2 * stem.sum()
    assert np.mean(blade[L.is_leaf(labels)]) > 0.99


def test_one_instance_per_leaf(seedling):
    view, labels = seedling["view"], seedling["labels"]
    assert len(view["leaves"]) == seedling["truth"]["leaf_count"]
    inst = view["instances"]
    for leaf in view["leaves"]:
        lab = labels[inst == leaf["instance"]]
        lab = lab[L.is_leaf(lab)]
        assert np.bincount(lab).max() > 0.97 * len(lab)  # one simulator leaf per instance
    names = sa.leaf_names(view)
    assert sorted(names) == [f"leaf_{k:02d}" for k in range(4)]
    areas = {name: lf["area"] for name, lf in zip(names, view["leaves"])}
    assert [areas[f"leaf_{k:02d}"] for k in range(4)] == sorted(areas.values(), reverse=True)
    matches = ev.match_seedling_leaves([(n, lf["rows"], lf["cols"]) for n, lf in zip(names, view["leaves"])], labels)
    assert sorted(matches.values()) == [0, 1, 2, 3]


def test_reference_planes(seedling):
    planes = seedling["view"]["planes"]
    for name, z in (("soil", sd.SOIL_Z), ("rim", sd.RIM_Z)):
        n, d, _ = planes[name]
        assert math.degrees(math.acos(n[2])) < 1.0
        assert -d / n[2] == pytest.approx(z, abs=0.0015), name


def test_plant_traits_against_truth(seedling):
    view = seedling["view"]
    names = sa.leaf_names(view)
    rows, diag = sa.pair_traits(view, seedling["analyzer"], "p", names)
    got = {(r.sample, r.trait): r for r in rows}
    truth = seedling["truth"]
    matches = ev.match_seedling_leaves([(n, lf["rows"], lf["cols"]) for n, lf in zip(names, view["leaves"])],
                                       seedling["labels"])
    name_of = {k: name for name, k in matches.items()}
    assert diag["reference"] == "pot rim"
    assert got[("p/plant", "plant_height")].value == pytest.approx(truth["plant_height"], rel=0.03)
    assert got[("p/plant", "leaf_area")].value == pytest.approx(truth["leaf_area"], rel=0.03)
    assert got[("p/plant", "leaf_count")].value == truth["leaf_count"]
    for leaf in truth["leaves"]:
        row = got[(f"p/{name_of[leaf['index']]}", "leaf_area")]
        # the youngest leaf is small and steep (~60 deg): its area is the hardest to get
        assert row.unit == "m2" and row.value == pytest.approx(leaf["leaf_area"], rel=0.15)
    assert got[("p/leaf_00", "ff")].unit == "1" and got[("p/leaf_00", "par")].unit == "1/m"
    assert got[("p/leaf_00", "adi")].unit == "m" and got[("p/leaf_00", "aaic")].unit == "m2"


def test_tilted_disc_area_and_flattened_shape():
    """A flat green disc tilted 40 deg: its area, and the 19 traits of its mask flattened onto its plane,
    are the disc's (the image shows an ellipse)."""
    from hil_sim import textures as tex
    from hil_sim.scene import Scene, disc_surface

    r = 0.04
    tilt = math.radians(40)
    normal = [math.sin(tilt), 0.0, math.cos(tilt)]
    rng = np.random.default_rng(0)
    scene = Scene([disc_surface("leaf", [0.0, 0.0, sd.RIM_Z + 0.03], normal, r, L.leaf(0), tex.leaf_texture(rng)),
                   *sd._pot_and_belt(rng)])
    rig, pair = render_pair(scene)
    analyzer = sp.SeedlingAnalyzer(Rectifier.from_calibration(rig.calibration))
    view = analyzer.process(pair, {})
    assert len(view["leaves"]) == 1
    leaf = view["leaves"][0]
    assert leaf["area"] == pytest.approx(math.pi * r * r, rel=0.015)
    shape = leaf["shape"]
    for k in ("aa", "e", "ac", "s", "c"):
        assert shape[k] == pytest.approx(1.0, abs=0.03), k
    assert shape["ff"] == pytest.approx(1.0, abs=0.04)
    assert shape["r"] == pytest.approx(math.pi / 4, rel=0.03)
    assert shape["eni"] == 0 and shape["nic"] == 0


def test_lattice_area_of_a_fronto_parallel_plane():
    """Constant disparity: the mesh area is exactly the pixel count times the footprint (Pick's theorem)."""
    rig = sd.seedling_rig(*SIZE)
    an = sp.SeedlingAnalyzer(Rectifier.from_calibration(rig.calibration))
    yy, xx = np.mgrid[:400, :400]
    mask = ((xx - 200) ** 2 + (yy - 180) ** 2 < 90**2) | ((xx > 250) & (yy > 300))
    disp = np.full(mask.shape, 120.0)
    rows, cols = np.nonzero(mask)
    leaf = an.leaf(rows, cols, disp, mask.shape)
    Z = an.fb / 120.0
    assert leaf["area"] == pytest.approx(mask.sum() * (Z / an.f) ** 2, rel=1e-9)


def test_log_without_pairs_is_an_error(tmp_path):
    from protocol.logwrite import LogWriter

    with LogWriter(tmp_path / "empty.mcap") as w:
        w.metadata("phenorig.session", {"kind": "seedling"})
        w.write_calibration(sd.seedling_rig(320, 256).calibration, 0)
    from analysis.pipeline import analyze

    with pytest.raises(LogError, match="empty.mcap: the log has no complete stereo pairs"):
        analyze(tmp_path / "empty.mcap", tmp_path / "out", rrd=False)


@pytest.mark.slow
def test_scan_and_analyze_end_to_end(tmp_path):
    """`phenorig scan` of the seedling config (at half size) then `phenorig analyze`."""
    from pathlib import Path

    text = Path("device/configs/sim-seedling.toml").read_text()
    text = text.replace("width = 2452", f"width = {SIZE[0]}").replace("height = 2056", f"height = {SIZE[1]}")
    cfg = tmp_path / "seedling.toml"
    cfg.write_text(text)
    exe = [sys.executable, "-m", "host.cli"]
    log, out = tmp_path / "s.mcap", tmp_path / "out"
    subprocess.run([*exe, "scan", "--config", str(cfg), "--out", str(log)], check=True, capture_output=True, timeout=300)
    proc = subprocess.run([*exe, "analyze", str(log), "--out", str(out)], check=False, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    traits = list(csv.DictReader((out / "traits.csv").read_text().splitlines()))
    plant = {r["trait"]: r for r in traits if r["sample"].endswith("/plant")}
    assert set(plant) == {"plant_height", "leaf_area", "leaf_count", "leaf_shape_class"}
    assert plant["leaf_area"]["unit"] == "m2" and plant["plant_height"]["unit"] == "m"
    truth = {(r["sample"], r["trait"]): r for r in csv.DictReader((out / "truth.csv").read_text().splitlines())}
    sample = traits[0]["sample"].split("/")[0]
    for trait in ("plant_height", "leaf_area"):
        assert float(truth[(f"{sample}/plant", trait)]["rel_error"]) < 0.05, trait
    assert (f"{sample}/leaf_00", "ff") in truth
    assert (out / "analysis.rrd").stat().st_size > 0 and (out / "cloud.ply").exists()


def test_camera_height_comes_from_the_log_or_is_an_error(tmp_path):
    """Without a camera pose the depth searched needs the cameras' height: camera_height_m, or a one-line error."""
    import dataclasses

    from analysis.pipeline import analyze
    from protocol.logwrite import LogWriter

    calib = sd.seedling_rig(320, 256).calibration
    assert sp.camera_height(calib) == pytest.approx(sd.CAMERA_Z)
    bare = dataclasses.replace(calib, world_from_left=None, camera_height_m=None)
    given = dataclasses.replace(bare, camera_height_m=0.55)
    assert sp.SeedlingAnalyzer(Rectifier.from_calibration(given)).cam_z == 0.55
    rig, pair = render_pair(sd.SeedlingScene.generate(2, n_leaves=3), size=(640, 512), seed=2)
    heights = []
    for c in (rig.calibration, dataclasses.replace(rig.calibration, world_from_left=None,
                                                   camera_height_m=float(rig.calibration.world_from_left[2, 3]))):
        an = sp.SeedlingAnalyzer(Rectifier.from_calibration(c))
        view = an.process(pair, {})
        rows, diag = sa.pair_traits(view, an, "p", sa.leaf_names(view))
        assert diag["reference"] == "pot rim"
        heights.append(next(r.value for r in rows if r.trait == "plant_height"))
    assert heights[1] == pytest.approx(heights[0], rel=1e-6)  # the height alone: looking straight down
    with LogWriter(tmp_path / "nopose.mcap") as w:
        w.metadata("phenorig.session", {"kind": "seedling"})
        w.write_calibration(bare, 0)
    with pytest.raises(LogError, match=r"nopose.mcap: the calibration has neither world_from_left nor "
                                       r"camera_height_m: .*camera_height_m.* to calibration.json") as e:
        analyze(tmp_path / "nopose.mcap", tmp_path / "out", rrd=False)
    assert "\n" not in str(e.value)


def test_shape_class_rows_per_leaf_and_plant(seedling):
    """Each leaf with shape traits gets paper 003's class from the shipped SVM, the plant the class with the most
    leaf area; scored against the scene's class on the measured leaves."""
    from analysis.shape_classifier import METHOD_ID, ShapeClassifier
    from protocol.shape_traits import CLASSES

    view = seedling["view"]
    names = sa.leaf_names(view)
    rows, _ = sa.pair_traits(view, seedling["analyzer"], "p", names, ShapeClassifier.load())
    classes = {r.sample: r for r in rows if r.trait == "leaf_shape_class"}
    assert set(classes) == {f"p/{n}" for n, lf in zip(names, view["leaves"]) if lf.get("shape")} | {"p/plant"}
    assert all(r.value in (0.0, 1.0, 2.0) and METHOD_ID in r.method for r in classes.values())
    truth = ev.seedling_truth({"traits": seedling["truth"]}, "p", ev.match_seedling_leaves(
        [(n, lf["rows"], lf["cols"]) for n, lf in zip(names, view["leaves"])], seedling["labels"]))
    assert truth["p/plant"]["leaf_shape_class"] == CLASSES.index(seedling["truth"]["shape_class"])
    assert classes["p/plant"].value == truth["p/plant"]["leaf_shape_class"]
    leaf_truth = [truth[s]["leaf_shape_class"] for s in classes if s != "p/plant"]
    assert leaf_truth == [truth["p/plant"]["leaf_shape_class"]] * len(leaf_truth)  # one class per plant
