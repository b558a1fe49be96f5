"""The row's leaves come from the images alone: the same traits from a pass with and without its simulator topics."""

from __future__ import annotations

import csv

import pytest

from analysis.pipeline import analyze
from tests.strip_sim import strip_sim, topics_of


def _scan(path, keep_truth: bool):
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    cfg = config.load(config.builtin("sim-field")).with_values(
        sim={"width": 640, "height": 512, "seed": 3, "record_pixel_truth": keep_truth}, plan={"pairs": 4})
    with Rig(cfg) as rig:
        run_scan(rig, path)
    return path


def _rows(folder):
    with open(folder / "traits.csv", newline="") as f:
        return list(csv.reader(f))


@pytest.fixture(scope="module")
def passes(tmp_path_factory):
    root = tmp_path_factory.mktemp("row")
    log = _scan(root / "pass.mcap", keep_truth=True)
    bare = root / "bare.mcap"
    strip_sim(log, bare)
    return log, bare


@pytest.mark.slow
def test_a_row_pass_without_its_simulator_topics_gives_the_same_leaf_traits(passes, tmp_path):
    log, bare = passes
    assert any(t.startswith("/sim/") for t in topics_of(log))
    assert not any(t.startswith("/sim/") for t in topics_of(bare))
    a = analyze(log, tmp_path / "a", rrd=False, kind="row", workers=1)
    analyze(bare, tmp_path / "b", rrd=False, kind="row", workers=1)
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
    traits = {t.trait for t in a.traits}
    assert {"leaf_angle", "node_height", "plant_height", "position_along_row", "position_across_row"} <= traits
    assert all("detected" in t.method for t in a.traits if t.trait == "leaf_angle")
    assert a.truth_rows and not (tmp_path / "b" / "truth.csv").exists()


@pytest.mark.slow
def test_the_annotation_oracle_is_asked_for_and_said(passes, tmp_path):
    log, bare = passes
    a = analyze(log, tmp_path / "a", rrd=False, kind="row", workers=1,
                settings_values={"row": {"keypoints": "annotations"}})
    leaf_methods = {t.method for t in a.traits if t.trait == "leaf_angle"}
    assert leaf_methods and all("annotations" in m for m in leaf_methods)
    with pytest.raises(Exception, match="row.keypoints"):
        analyze(log, tmp_path / "c", rrd=False, kind="row", workers=1, settings_values={"row": {"keypoints": "x"}})


@pytest.mark.slow
def test_a_detector_setting_reaches_the_detector(passes, tmp_path):
    log, _ = passes
    a = analyze(log, tmp_path / "a", rrd=False, kind="row", workers=1,
                settings_values={"row": {"keypoints": "geometric", "geometric.min_points": 10**6}})
    assert not [t for t in a.traits if t.trait == "leaf_angle"]
    assert "geometric.min_points = 1000000" in (tmp_path / "a" / "settings.toml").read_text()
