"""Analysis settings from the command line (--settings, --set, --print-settings) and the inputs each kind needs."""

from __future__ import annotations

import csv
import json
import tomllib

import pytest

from analysis import settings as S
from analysis.canopy.settings import CanopySettings
from analysis.turntable.settings import AnalysisSettings
from analysis.seedling.settings import SeedlingSettings
from tests.test_cli import assert_one_line_error, phenorig
from tests.test_export_import import SCANS, scan, write_pairs


@pytest.fixture(scope="module")
def turntable_log(tmp_path_factory):
    return scan(tmp_path_factory.mktemp("log") / "t.mcap", "turntable")


def plant(folder):
    with open(folder / "traits.csv", newline="") as f:
        return {r["trait"]: float(r["value"]) for r in csv.DictReader(f) if r["sample"] == "plant"}


# ---------------------------------------------------------------- settings

def test_a_setting_changed_with_set_changes_the_result_and_is_recorded(turntable_log, tmp_path):
    base = phenorig("analyze", str(turntable_log), "--out", str(tmp_path / "a"), "--no-rrd", "--workers", "1")
    assert base.returncode == 0, base.stderr
    changed = phenorig("analyze", str(turntable_log), "--out", str(tmp_path / "b"), "--no-rrd", "--workers", "1",
                       "--set", "turntable.merge_voxel_m=0.004", "--set", "turntable.leaf_test.position=0.2")
    assert changed.returncode == 0, changed.stderr
    assert plant(tmp_path / "a")["plant_width"] != plant(tmp_path / "b")["plant_width"]
    recorded = tomllib.loads((tmp_path / "b" / "settings.toml").read_text())["turntable"]
    assert recorded["merge_voxel_m"] == 0.004 and recorded["leaf_test"]["position"] == 0.2
    assert tomllib.loads((tmp_path / "a" / "settings.toml").read_text())["turntable"]["merge_voxel_m"] == 0.0015
    # the recorded file reproduces the result
    again = phenorig("analyze", str(turntable_log), "--out", str(tmp_path / "c"), "--no-rrd", "--workers", "1",
                     "--settings", str(tmp_path / "b" / "settings.toml"))
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "c" / "traits.csv").read_text() == (tmp_path / "b" / "traits.csv").read_text()


def test_set_wins_over_the_file_and_tables_of_other_kinds_are_checked_not_applied(tmp_path):
    (tmp_path / "s.toml").write_text("[canopy]\nmin_rois = 10\n\n[row]\nvoxel_m = 0.008\n")
    values = S.gather(str(tmp_path / "s.toml"), ["canopy.min_rois=12", "canopy.canny=[50, 150]"])
    canopy = S.build("canopy", values["canopy"])
    assert canopy.min_rois == 12 and canopy.canny == (50.0, 150.0) and canopy.depth_min_m == CanopySettings().depth_min_m
    assert S.build("seedling", values.get("seedling")) == SeedlingSettings()


def test_printed_settings_read_back_as_every_default(tmp_path):
    assert set(SCANS) | {"multiview"} == set(S.KINDS)  # multiview logs are imported scans, not simulated ones
    for kind in S.KINDS:
        (tmp_path / f"{kind}.toml").write_text(S.print_settings(kind))
        values = S.load_file(tmp_path / f"{kind}.toml")
        assert list(values) == [kind]
        assert S.build(kind, values[kind]) == S.build(kind)
    assert S.build("turntable", {"stem_radius_m": "none"}) == AnalysisSettings()
    assert S.build("turntable", {"stem_radius_m": 0.01}).stem_radius_m == 0.01


@pytest.mark.parametrize("args,needles", [
    (["--set", "row.no_such=1"], ["[row] has no setting 'no_such'"]),
    (["--set", "row.voxel_m=big"], ["[row] voxel_m must be a number, got 'big'"]),
    (["--set", "row.min_cluster_voxels=2.5"], ["min_cluster_voxels must be an integer"]),
    (["--set", "row.stem_band_m=[0.1]"], ["stem_band_m must be a list of 2 values"]),
    (["--set", "canopy.three_class=1"], ["three_class must be true or false"]),
    (["--set", "tree.voxel_m=0.1"], ["unknown analysis kind [tree]", "turntable"]),
    (["--set", "voxel_m=0.1"], ["expected KIND.NAME=VALUE"]),
    (["--set", "turntable.leaf_test.colour=1"], ["has no setting 'leaf_test.colour'", "leaf_test.size"]),
])
def test_bad_setting_is_one_line(tmp_path, args, needles):
    proc = phenorig("analyze", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o"), *args)
    assert_one_line_error(proc, *needles)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("text,needles", [
    ("[row\nvoxel_m = 1", ["s.toml", "not valid TOML"]),
    ("voxel_m = 0.1\n", ["s.toml", "'voxel_m' must be a [voxel_m] table"]),
    ("[seedling]\nmax_top_m = \"high\"\n", ["s.toml", "[seedling] max_top_m must be a number"]),
])
def test_bad_settings_file_is_one_line(tmp_path, text, needles):
    (tmp_path / "s.toml").write_text(text)
    proc = phenorig("batch", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o"),
                    "--settings", str(tmp_path / "s.toml"))
    assert_one_line_error(proc, *needles)


def test_print_settings_needs_no_log_and_lists_every_setting_with_its_comment():
    proc = phenorig("analyze", "--print-settings", "--kind", "seedling")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == "[seedling]"
    names = [line.split(" = ")[0] for line in lines[1:]]
    assert names == [f for f in SeedlingSettings.__dataclass_fields__]
    assert "max_top_m = 0.4  # highest anything reaches above the world ground" in proc.stdout
    assert_one_line_error(phenorig("analyze", "--print-settings"), "--print-settings needs --kind")
    row = phenorig("analyze", "--print-settings", "--kind", "row").stdout
    assert "mesh_step_px = 2\n" in row  # a comment continued below a field stays with that field
    assert "if its top is this far above every cut pixel" in row


@pytest.mark.slow
def test_batch_takes_the_settings_and_reanalyses_when_they_change(turntable_log, tmp_path):
    (tmp_path / "s.toml").write_text("[turntable]\nmerge_voxel_m = 0.004\n")
    proc = phenorig("batch", str(turntable_log), "--out", str(tmp_path / "b"), "--workers", "1",
                    "--settings", str(tmp_path / "s.toml"))
    assert proc.returncode == 0, proc.stderr
    (written,) = (tmp_path / "b").glob("logs/*/settings.toml")
    assert tomllib.loads(written.read_text())["turntable"]["merge_voxel_m"] == 0.004
    proc = phenorig("batch", str(turntable_log), "--out", str(tmp_path / "b"), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    assert "0 already done" in proc.stdout + proc.stderr
    assert tomllib.loads(written.read_text())["turntable"]["merge_voxel_m"] == 0.0015


# ---------------------------------------------------------------- what a kind needs and the log lacks

def exported(log, tmp_path):
    out = tmp_path / "export"
    assert phenorig("export", str(log), str(out)).returncode == 0
    rows = list(csv.DictReader(open(out / "pairs.csv")))
    return out, rows


def reimport(out, rows, kind, calib_edit=None, drop_columns=()):
    header = [c for c in rows[0] if c not in drop_columns]
    write_pairs(out, [[r[c] for c in header] for r in rows], tuple(header))
    if calib_edit:
        d = json.loads((out / "calibration.json").read_text())
        calib_edit(d)
        (out / "calibration.json").write_text(json.dumps(d))
    log = out.parent / "again.mcap"
    log.unlink(missing_ok=True)
    proc = phenorig("import", "--pairs", str(out / "pairs.csv"), "--calib", str(out / "calibration.json"),
                    "--kind", kind, "--out", str(log))
    assert proc.returncode == 0, proc.stderr
    return log


def analyze_cli(log, tmp_path):
    return phenorig("analyze", str(log), "--out", str(tmp_path / "o"), "--no-rrd", "--workers", "1")


def test_turntable_without_angles_names_the_angle_column(turntable_log, tmp_path):
    out, rows = exported(turntable_log, tmp_path)
    log = reimport(out, rows, "turntable", drop_columns=("turntable_angle_deg",))
    assert_one_line_error(analyze_cli(log, tmp_path), "2 of 2 pairs have no turntable angle", "turntable_angle_deg",
                          "world_from_left")
    assert not (tmp_path / "o").exists()


def test_turntable_without_any_pose_names_the_pose_not_a_missing_plant(turntable_log, tmp_path):
    out, rows = exported(turntable_log, tmp_path)
    log = reimport(out, rows, "turntable", calib_edit=lambda d: d.pop("world_from_left"))
    assert_one_line_error(analyze_cli(log, tmp_path), "needs the camera's pose", "world_from_left")


def test_row_without_distances_names_the_distance_column(tmp_path):
    log = scan(tmp_path / "row.mcap", "row")
    out, rows = exported(log, tmp_path)
    again = reimport(out, rows, "row", drop_columns=("distance_m",))
    assert_one_line_error(analyze_cli(again, tmp_path), "4 of 4 pairs have no travelled distance", "distance_m")
    again = reimport(out, rows, "row", calib_edit=lambda d: d.pop("world_from_left"))
    assert_one_line_error(analyze_cli(again, tmp_path), "head's pose", "world_from_left")


def test_seedling_without_pose_or_height_says_so(tmp_path):
    log = scan(tmp_path / "s.mcap", "seedling")
    out, rows = exported(log, tmp_path)

    def no_pose(d):
        d.pop("world_from_left")
        d.pop("camera_height_m", None)

    again = reimport(out, rows, "seedling", calib_edit=no_pose)
    assert_one_line_error(analyze_cli(again, tmp_path), "camera's pose or height", "camera_height_m")


@pytest.mark.parametrize("columns", [("world_from_left",), ("world_from_left", "world_from_right")])
def test_per_pair_poses_are_refused_where_they_are_not_used(tmp_path, columns):
    import cv2
    import numpy as np

    from hil_sim.optics import SimStereoRig

    rng = np.random.default_rng(0)
    for side in ("l", "r"):
        cv2.imwrite(str(tmp_path / f"{side}.png"), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    SimStereoRig.default(64, 48).calibration.save(tmp_path / "calib.json")
    eye = " ".join(str(x) for x in np.eye(4).ravel())
    write_pairs(tmp_path, [("l.png", "r.png", *[eye] * len(columns))], ("left", "right", *columns))
    proc = phenorig("import", "--pairs", str(tmp_path / "pairs.csv"), "--calib", str(tmp_path / "calib.json"),
                    "--kind", "canopy", "--out", str(tmp_path / "log.mcap"))
    assert proc.returncode == 0, proc.stderr
    assert_one_line_error(analyze_cli(tmp_path / "log.mcap", tmp_path), "turntable analysis only", "canopy")



def test_an_error_names_where_the_bad_value_came_from(tmp_path):
    (tmp_path / "s.toml").write_text("[row]\nvoxel_m = 0.008\n")
    with pytest.raises(S.SettingsError, match=r"^--set: \[row\] voxel_m must be a number"):
        S.gather(str(tmp_path / "s.toml"), ["row.voxel_m=fine"])
    (tmp_path / "s.toml").write_text("[row]\nvoxel_m = true\n")
    with pytest.raises(S.SettingsError, match=r"s\.toml: \[row\] voxel_m must be a number"):
        S.gather(str(tmp_path / "s.toml"), ["row.voxel_m=0.01"])


def test_analyze_without_a_log_or_out_is_one_line(tmp_path):
    assert_one_line_error(phenorig("analyze", str(tmp_path / "x.mcap")), "a LOG and --out DIR are needed")
    assert_one_line_error(phenorig("analyze", "--out", str(tmp_path / "o")), "a LOG and --out DIR are needed")
