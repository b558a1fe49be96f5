"""Logs out and in: `phenorig export`, `phenorig import --pairs`, and the same traits from the round trip."""

from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest

from analysis import pairs_csv
from analysis.logread import LogReader
from analysis.pipeline import analyze
from analysis.turntable.views import rz
from protocol.calibration import StereoCalibration
from tests.test_cli import assert_one_line_error, phenorig

HEADER = ("sequence,time_ns,left,right,view,turntable_angle_deg,distance_m,projection,exposure_s_left,"
          "exposure_s_right,gain_left,gain_right,skew_us,dropped,world_from_left,world_from_right")

# kind -> (built-in config, plan, image size): small simulated logs, only what a rig records (no pixel truth)
SCANS = {
    "turntable": ("sim", {"views": 2}, (640, 512)),
    "canopy": ("sim-canopy", {"pairs": 1}, (640, 512)),
    "row": ("sim-field", {"pairs": 4}, (640, 512)),
    "seedling": ("sim-seedling", {"pairs": 1}, (612, 514)),
}


def scan(path, kind, **cameras):
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    name, plan, (w, h) = SCANS[kind]
    cfg = config.load(config.builtin(name)).with_values(
        sim={"width": w, "height": h, "seed": 3, "record_pixel_truth": False}, plan=plan,
        **({"cameras": cameras} if cameras else {}))
    with Rig(cfg) as rig:
        run_scan(rig, path)
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("logs")
    return {kind: scan(root / f"{kind}.mcap", kind) for kind in ("turntable", "row")}


def traits_rows(folder):
    with open(folder / "traits.csv", newline="") as f:
        return list(csv.reader(f))


def round_trip(log, kind, tmp_path, *export_flags):
    out = tmp_path / "export"
    proc = phenorig("export", str(log), str(out), *export_flags)
    assert proc.returncode == 0, proc.stderr
    proc = phenorig("import", "--pairs", str(out / "pairs.csv"), "--calib", str(out / "calibration.json"),
                    "--kind", kind, "--out", str(tmp_path / "again.mcap"))
    assert proc.returncode == 0, proc.stderr
    return out, tmp_path / "again.mcap"


def assert_same_traits(log, again, kind, tmp_path):
    a = analyze(log, tmp_path / "a", rrd=False, kind=kind, workers=1)
    analyze(again, tmp_path / "b", rrd=False, kind=kind, workers=1)
    assert a.traits, "the original log gave no traits"
    assert traits_rows(tmp_path / "a") == traits_rows(tmp_path / "b")


# ---------------------------------------------------------------- round trip, per kind

@pytest.mark.slow
def test_turntable_round_trip_gives_the_same_traits(logs, tmp_path):
    out, again = round_trip(logs["turntable"], "turntable", tmp_path)
    rows = list(csv.DictReader(open(out / "pairs.csv")))
    assert [float(r["turntable_angle_deg"]) for r in rows] == pytest.approx([0.0, 45.0])
    assert_same_traits(logs["turntable"], again, "turntable", tmp_path)


@pytest.mark.slow
def test_row_round_trip_gives_the_same_traits(logs, tmp_path):
    out, again = round_trip(logs["row"], "row", tmp_path)
    rows = list(csv.DictReader(open(out / "pairs.csv")))
    assert all(float(r["distance_m"]) > 0 for r in rows)
    assert_same_traits(logs["row"], again, "row", tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["canopy", "seedling"])
def test_nadir_round_trip_gives_the_same_traits(kind, tmp_path):
    log = scan(tmp_path / f"{kind}.mcap", kind)
    _, again = round_trip(log, kind, tmp_path)
    assert_same_traits(log, again, kind, tmp_path)


@pytest.mark.slow
def test_raw_bayer_log_exports_mosaics_and_round_trips(tmp_path):
    log = scan(tmp_path / "bayer.mcap", "turntable", pixel_format="BayerRG8")
    out, again = round_trip(log, "turntable", tmp_path / "raw", "--raw")
    rows = list(csv.DictReader(open(out / "pairs.csv")))
    assert {r["bayer"] for r in rows} == {"RGGB"}
    mosaic = cv2.imread(str(out / rows[0]["left"]), cv2.IMREAD_UNCHANGED)
    assert mosaic.ndim == 2 and mosaic.dtype == np.uint8
    assert_same_traits(log, again, "turntable", tmp_path / "raw")
    out, again = round_trip(log, "turntable", tmp_path / "rgb")  # demosaiced as the analysis sees them
    assert cv2.imread(str(out / "000001_left.png"), cv2.IMREAD_UNCHANGED).shape == (512, 640, 3)
    assert_same_traits(log, again, "turntable", tmp_path / "rgb")


# ---------------------------------------------------------------- export

def test_export_writes_the_header_calibration_and_lossless_images(logs, tmp_path):
    out = tmp_path / "x"
    proc = phenorig("export", str(logs["row"]), str(out))
    assert proc.returncode == 0, proc.stderr
    assert "import it back with --kind row" in proc.stdout
    assert (out / "pairs.csv").read_text().splitlines()[0] == HEADER
    assert json.loads((out / "calibration.json").read_text()) == json.loads(LogReader(logs["row"]).info().calibration.to_json())
    rows = list(csv.DictReader(open(out / "pairs.csv")))
    pairs = list(LogReader(logs["row"]).pairs())
    assert [int(r["sequence"]) for r in rows] == [p.sequence for p in pairs]
    for r, p in zip(rows, pairs):
        assert float(r["distance_m"]) == p.record["distance_m"]
        assert float(r["exposure_s_left"]) > 0 and float(r["gain_right"]) > 0
        assert np.array_equal(cv2.imread(str(out / r["left"]))[:, :, ::-1], p.left)
        assert np.array_equal(cv2.imread(str(out / r["right"]))[:, :, ::-1], p.right)


def write_log_with_a_drop(path):
    """Three pairs of 64x48, the second dropped (its left frame never came), angles 0.1, 0.2, 0.3 rad."""
    from hil_sim.optics import SimStereoRig
    from protocol import topics
    from protocol.logwrite import LogWriter

    rng = np.random.default_rng(1)
    with LogWriter(path) as log:
        log.write_calibration(SimStereoRig.default(64, 48).calibration, 1000)
        for seq in (1, 2, 3):
            t = seq * 10**9
            for side in ("left", "right"):
                if (seq, side) != (2, "left"):
                    log.write_image(side, rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), t, t, seq)
            log.write_json(topics.PAIR, {"trigger_id": seq, "dropped": seq == 2, "view": seq - 1,
                                         "turntable_angle_rad": 0.1 * seq}, t + 1000, seq)


def test_dropped_pairs_are_rows_without_files_and_import_back(tmp_path):
    write_log_with_a_drop(tmp_path / "d.mcap")
    out = tmp_path / "x"
    assert phenorig("export", str(tmp_path / "d.mcap"), str(out)).returncode == 0
    rows = list(csv.DictReader(open(out / "pairs.csv")))
    assert [(r["dropped"], r["left"], r["right"]) for r in rows] == [
        ("false", "000001_left.png", "000001_right.png"), ("true", "", ""), ("false", "000003_left.png",
                                                                             "000003_right.png")]
    assert sorted(p.name for p in out.glob("*.png")) == ["000001_left.png", "000001_right.png", "000003_left.png",
                                                         "000003_right.png"]
    proc = phenorig("import", "--pairs", str(out / "pairs.csv"), "--calib", str(out / "calibration.json"),
                    "--out", str(tmp_path / "again.mcap"))
    assert proc.returncode == 0, proc.stderr
    assert [(p.sequence, p.turntable_angle_rad) for p in LogReader(tmp_path / "again.mcap").pairs()] == [
        (1, pytest.approx(0.1)), (3, pytest.approx(0.3))]


def test_export_into_a_folder_in_use_is_one_line(logs, tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "keep.txt").write_text("mine")
    assert_one_line_error(phenorig("export", str(logs["row"]), str(tmp_path / "used")), "used", "not empty")
    assert_one_line_error(phenorig("export", str(tmp_path / "none.mcap"), str(tmp_path / "o")), "no such log file")


# ---------------------------------------------------------------- import --pairs

def write_pairs(folder, rows, header=("left", "right")):
    with open(folder / "pairs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return folder / "pairs.csv"


@pytest.fixture
def archive(tmp_path):
    from hil_sim.optics import SimStereoRig

    rng = np.random.default_rng(0)
    (tmp_path / "img").mkdir()
    for k in range(3):
        for side in ("l", "r"):
            cv2.imwrite(str(tmp_path / "img" / f"{side}{k}.png"), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    SimStereoRig.default(64, 48).calibration.save(tmp_path / "calib.json")
    return tmp_path


def import_csv(root, csv_path, *extra):
    return phenorig("import", "--pairs", str(csv_path), "--calib", str(root / "calib.json"),
                    "--out", str(root / "log.mcap"), *extra)


def test_import_reads_every_column_relative_to_the_csv(archive):
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.3]
    header = ("left", "right", "turntable_angle_deg", "distance_m", "view", "exposure_s_left", "skew_us",
              "world_from_left", "time_ns")
    rows = [(f"img/l{k}.png", f"img/r{k}.png", 90 * k, 0.2 * k, 10 + k, 0.001, 25, pairs_csv.format_pose(pose),
             10**12 + k * 10**9) for k in range(3)]
    proc = import_csv(archive, write_pairs(archive, rows, header), "--kind", "turntable")
    assert proc.returncode == 0, proc.stderr
    pairs = list(LogReader(archive / "log.mcap").pairs())
    assert [p.view for p in pairs] == [10, 11, 12]
    assert [p.turntable_angle_rad for p in pairs] == pytest.approx([0, math.pi / 2, math.pi])
    assert [p.record["distance_m"] for p in pairs] == pytest.approx([0, 0.2, 0.4])
    assert [p.record["left_log_time_ns"] for p in pairs] == [10**12 + k * 10**9 for k in range(3)]
    assert pairs[0].record["skew_ns"] == 25_000 and pairs[0].record["left_exposure_s"] == 0.001
    assert np.array_equal(np.reshape(pairs[2].record["world_from_left"], (4, 4)), pose)
    assert np.array_equal(pairs[1].left, cv2.imread(str(archive / "img" / "l1.png"))[:, :, ::-1])


@pytest.mark.parametrize("header,row,needles", [
    (("left",), ("img/l0.png",), ["no 'right' column"]),
    (("left", "right", "angle"), ("img/l0.png", "img/r0.png", "3"), ["unknown column 'angle'"]),
    (("left", "right", "distance_m"), ("img/l0.png", "img/r0.png", "far"), ["line 2: distance_m", "number"]),
    (("left", "right", "world_from_left"), ("img/l0.png", "img/r0.png", "1 0 0"), ["world_from_left", "16 numbers"]),
    (("left", "right", "world_from_left"), ("img/l0.png", "img/r0.png", " ".join(["2"] * 16)), ["not a rigid"]),
    (("left", "right"), ("img/l0.png", ""), ["line 2: no right image"]),
    (("left", "right"), ("img/l0.png", "img/missing.png"), ["missing.png"]),
    (("left", "right", "bayer"), ("img/l0.png", "img/r0.png", "GRBG"), ["bayer pattern 'GRBG'"]),
    (("left", "right", "bayer"), ("img/l0.png", "img/r0.png", "RGGB"), ["l0.png", "single-channel"]),
])
def test_bad_pairs_csv_is_one_line_and_writes_nothing(archive, header, row, needles):
    assert_one_line_error(import_csv(archive, write_pairs(archive, [row], header)), *needles)
    assert not (archive / "log.mcap").exists()


def test_import_needs_one_form(archive):
    csv_path = write_pairs(archive, [("img/l0.png", "img/r0.png")])
    proc = phenorig("import", "--pairs", str(csv_path), "--left", str(archive / "img/l0.png"), "--calib",
                    str(archive / "calib.json"), "--out", str(archive / "log.mcap"))
    assert_one_line_error(proc, "one of --pairs, --romi or --left/--right")
    proc = phenorig("import", "--calib", str(archive / "calib.json"), "--out", str(archive / "log.mcap"))
    assert_one_line_error(proc, "--pairs", "--left")


# ---------------------------------------------------------------- per-pair camera poses

def _posed_turntable(logs, tmp_path, with_right: bool):
    """The turntable log exported, its views given as camera poses instead of turntable angles (and the
    calibration's own pose removed); with_right: the right camera's pose too, and a wrong R, T in the file."""
    out = tmp_path / "export"
    assert phenorig("export", str(logs["turntable"]), str(out)).returncode == 0
    calib = StereoCalibration.load(out / "calibration.json")
    right_from_left = np.eye(4)
    right_from_left[:3, :3], right_from_left[:3, 3] = calib.R, calib.T
    d = json.loads((out / "calibration.json").read_text())
    del d["world_from_left"]
    if with_right:
        d["T"] = [2 * t for t in d["T"]]
        d["R"] = np.eye(3).tolist()
    (out / "calibration.json").write_text(json.dumps(d))
    rows = list(csv.DictReader(open(out / "pairs.csv")))
    for r in rows:
        wfl = rz(-math.radians(float(r.pop("turntable_angle_deg")))) @ calib.world_from_left
        r["world_from_left"] = pairs_csv.format_pose(wfl)
        r["world_from_right"] = pairs_csv.format_pose(wfl @ np.linalg.inv(right_from_left)) if with_right else ""
    write_pairs(out, [[r[k] for k in rows[0]] for r in rows], tuple(rows[0]))
    proc = phenorig("import", "--pairs", str(out / "pairs.csv"), "--calib", str(out / "calibration.json"),
                    "--kind", "turntable", "--out", str(tmp_path / "posed.mcap"))
    assert proc.returncode == 0, proc.stderr
    return tmp_path / "posed.mcap"


def _plant_traits(result):
    return {t.trait: t.value for t in result.traits if t.sample == "plant"}


@pytest.mark.slow
@pytest.mark.parametrize("with_right", [False, True])
def test_views_merge_at_their_own_camera_poses(logs, tmp_path, with_right):
    posed = _posed_turntable(logs, tmp_path, with_right)
    a = _plant_traits(analyze(logs["turntable"], tmp_path / "a", rrd=False, kind="turntable"))
    b = _plant_traits(analyze(posed, tmp_path / "b", rrd=False, kind="turntable"))
    assert a["leaf_count"] > 0 and set(b) == set(a)
    for trait in a:  # the same views in the same place, up to rounding of the poses' products
        assert b[trait] == pytest.approx(a[trait], rel=1e-9), trait
