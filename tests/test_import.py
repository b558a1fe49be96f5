"""`phenorig import`: image pairs in, a normal phenorig log out; every bad input is one line naming the file."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from analysis import importer
from analysis.logread import LogReader
from analysis.pipeline import detect_kind
from hil_sim.optics import SimStereoRig
from protocol import topics
from tests.test_cli import assert_one_line_error, phenorig

W, H = 64, 48


@pytest.fixture
def archive(tmp_path):
    """A lab's folder: 12 pairs named img1..img12 (natural order differs from lexicographic), a calibration."""
    rng = np.random.default_rng(0)
    pairs = []
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
    for k in range(1, 13):
        left, right = rng.integers(0, 256, (2, H, W, 3), dtype=np.uint8)
        cv2.imwrite(str(tmp_path / "left" / f"img{k}.png"), left[:, :, ::-1])
        cv2.imwrite(str(tmp_path / "right" / f"img{k}.png"), right[:, :, ::-1])
        pairs.append((left, right))
    SimStereoRig.default(W, H).calibration.save(tmp_path / "calib.json")
    return tmp_path, pairs


def run_import(root, *extra, left=None, right=None, calib=None, out="log.mcap"):
    return phenorig("import", "--left", *(left or [str(root / "left")]), "--right", *(right or [str(root / "right")]),
                    "--calib", str(calib or root / "calib.json"), "--out", str(root / out), *extra)


def test_import_gives_back_the_same_pixels_in_natural_order(archive):
    root, pairs = archive
    proc = run_import(root)
    assert proc.returncode == 0, proc.stderr
    assert "12 pairs of 64x48" in proc.stdout
    reader = LogReader(root / "log.mcap")
    got = list(reader.pairs())
    assert [p.sequence for p in got] == list(range(1, 13))
    for p, (left, right) in zip(got, pairs):
        assert np.array_equal(p.left, left) and np.array_equal(p.right, right)
    info = reader.info()
    assert info.calibration.image_size == (W, H)
    assert np.allclose(info.calibration.left.K, SimStereoRig.default(W, H).K[0])
    assert info.session["source"] == "phenorig import" and "kind" not in info.session
    files = json.loads(info.session["imported_files"])
    assert [f[0].rsplit("/", 1)[1] for f in files[:3]] == ["img1.png", "img2.png", "img3.png"]
    assert detect_kind(info) == "canopy"  # what analysis makes of an imported log without --kind


def test_shell_globs_and_files_are_sorted_naturally(archive):
    root, pairs = archive
    left = sorted(str(p) for p in (root / "left").glob("*.png"))  # lexicographic: img1, img10, img11, img12, img2
    proc = run_import(root, left=left, right=[str(root / "right" / "img*.png")])
    assert proc.returncode == 0, proc.stderr
    got = list(LogReader(root / "log.mcap").pairs())
    assert all(np.array_equal(p.left, l) and np.array_equal(p.right, r) for p, (l, r) in zip(got, pairs))


def test_kind_goes_into_the_session(archive):
    root, _ = archive
    assert run_import(root, "--kind", "seedling").returncode == 0
    info = LogReader(root / "log.mcap").info()
    assert info.session["kind"] == "seedling" and detect_kind(info) == "seedling"
    assert run_import(root, "--kind", "auto", out="auto.mcap").returncode == 0
    assert "kind" not in LogReader(root / "auto.mcap").info().session


def test_grey_16_bit_and_jpeg_images_become_rgb8(tmp_path):
    g = np.tile(np.arange(W, dtype=np.uint8) * 4, (H, 1))
    cv2.imwrite(str(tmp_path / "l.png"), g)
    cv2.imwrite(str(tmp_path / "r.tif"), g.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "j.jpg"), np.dstack([g] * 3))
    for name in ("l.png", "r.tif"):
        img = importer.read_image(tmp_path / name)
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert np.abs(img[:, :, 1].astype(int) - g).max() <= 1
    assert importer.read_image(tmp_path / "j.jpg").shape == (H, W, 3)


def test_imported_log_passes_phenorig_info(archive):
    root, _ = archive
    assert run_import(root).returncode == 0
    proc = phenorig("info", str(root / "log.mcap"))
    assert proc.returncode == 0, proc.stderr
    assert "complete" in proc.stdout and "12 complete, 0 dropped" in proc.stdout
    assert topics.ATTACH_CALIBRATION in proc.stdout


def test_wrong_image_size_is_one_line_and_writes_nothing(archive):
    root, _ = archive
    (root / "log.mcap").write_bytes(b"an older log that must survive")
    cv2.imwrite(str(root / "right" / "img7.png"), np.zeros((50, 70, 3), np.uint8))
    proc = run_import(root, "--force")  # even when asked to replace it, a failed import leaves it as it was
    assert_one_line_error(proc, "img7.png", "70x50", "64x48", "calib.json")
    assert (root / "log.mcap").read_bytes() == b"an older log that must survive"
    assert sorted(p.name for p in root.iterdir()) == ["calib.json", "left", "log.mcap", "right"]


def test_unequal_counts_are_one_line(archive):
    root, _ = archive
    (root / "left" / "img13.png").write_bytes((root / "left" / "img1.png").read_bytes())
    assert_one_line_error(run_import(root), "13 images", "12", "img13.png")


def test_missing_file_and_empty_folder_are_one_line(archive):
    root, _ = archive
    assert_one_line_error(run_import(root, left=[str(root / "left" / "nope.png")]), "nope.png", "no such file")
    (root / "empty").mkdir()
    assert_one_line_error(run_import(root, right=[str(root / "empty")]), "empty", "no images")
    assert_one_line_error(run_import(root, right=[str(root / "right" / "*.jpg")]), "*.jpg", "no file matches")


def test_unreadable_image_is_one_line(archive):
    root, _ = archive
    data = (root / "left" / "img3.png").read_bytes()
    (root / "left" / "img3.png").write_bytes(data[: len(data) // 3])  # a truncated PNG
    assert_one_line_error(run_import(root), "img3.png", "not a readable image")


@pytest.mark.parametrize("text, message", [
    ("{oops", "not valid JSON"),
    ('{"image_size": [64, 48], "left": {}}', "missing field"),
    ("[1, 2]", "JSON object"),
])
def test_invalid_calibration_is_one_line(archive, text, message):
    root, _ = archive
    (root / "bad.json").write_text(text)
    assert_one_line_error(run_import(root, calib=root / "bad.json"), "bad.json", message)
    assert not (root / "log.mcap").exists()
