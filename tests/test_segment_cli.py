"""`phenorig segment`: the plant mask of image files by a kind's segmenter or a named one."""

import cv2
import numpy as np
import pytest

from analysis import segment_cli as sc
from host.cli import main

LEAF, SOIL = (40, 140, 30), (120, 90, 70)  # RGB


def _scene() -> np.ndarray:
    img = np.full((60, 80, 3), SOIL, np.uint8)
    img[10:40, 10:40] = LEAF
    return img


def _write(path, rgb) -> str:
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return str(path)


def _read(path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


@pytest.mark.parametrize("kind", ["turntable", "canopy", "row", "seedling"])
def test_each_kind_writes_a_255_0_mask_of_the_leaf(tmp_path, kind):
    img = _write(tmp_path / "plant.png", _scene())
    out = tmp_path / "mask.png"
    assert main(["segment", img, "--out", str(out), "--kind", kind]) == 0
    m = _read(out)
    assert m.dtype == np.uint8 and m.shape == (60, 80) and set(np.unique(m)) == {0, 255}
    assert (m[12:38, 12:38] == 255).all() and (m[45:, :] == 0).all() and (m[:, 45:] == 0).all()


def test_kind_runs_its_own_segmenter():
    """--kind picks the segmenter its analysis runs; the row's gives back the thin parts the median removes."""
    rgb = _scene()
    assert np.array_equal(sc.segment_rgb(rgb, sc.method_for("canopy", None)), sc.segment_rgb(rgb, "svm"))
    assert sc.method_for(None, None) == sc.DEFAULT_METHOD == "hsv"
    assert sc.method_for("row", None) == "hsv_thin" and sc.method_for(None, "exg") == "exg"
    blade = np.full((40, 60, 3), SOIL, np.uint8)
    blade[10:30, 5:20] = LEAF
    blade[19:21, 20:50] = LEAF  # 2 px wide: the median removes it, the row's keep_thin gives it back
    assert sc.segment_rgb(blade, "hsv_thin")[19:21, 25:50].all()
    assert not sc.segment_rgb(blade, "hsv")[19:21, 25:50].any()


def test_several_images_go_to_a_folder_by_stem(tmp_path):
    a = _write(tmp_path / "a.jpg", _scene())
    b = _write(tmp_path / "b.png", np.full((20, 30, 3), SOIL, np.uint8))
    out = tmp_path / "masks"
    assert main(["segment", a, b, "--out", str(out), "--method", "exg"]) == 0
    assert _read(out / "a.png").shape == (60, 80) and _read(out / "b.png").shape == (20, 30)


def test_refuses_to_overwrite_without_force(tmp_path, capsys):
    img = _write(tmp_path / "plant.png", _scene())
    out = tmp_path / "mask.png"
    out.write_bytes(b"keep")
    assert main(["segment", img, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and err.count("\n") == 1 and out.read_bytes() == b"keep"
    assert main(["segment", img, "--out", str(out), "--force"]) == 0
    assert _read(out).shape == (60, 80)
    assert main(["segment", img, "--out", img, "--force"]) == 2  # never over its own input
    assert "inputs" in capsys.readouterr().err


def test_nothing_is_written_when_one_of_several_outputs_is_taken(tmp_path, capsys):
    a, b = _write(tmp_path / "a.png", _scene()), _write(tmp_path / "b.png", _scene())
    out = tmp_path / "masks"
    out.mkdir()
    (out / "b.png").write_bytes(b"keep")
    assert main(["segment", a, b, "--out", str(out)]) == 2
    assert "b.png: already exists" in capsys.readouterr().err and not (out / "a.png").exists()


@pytest.mark.parametrize("args, message", [
    (["missing.png", "--out", "m.png"], "missing.png: no such file"),
    (["notimage.png", "--out", "m.png"], "not an image"),
    (["grey.png", "--out", "m.png"], "needs colour"),
    (["deep.png", "--out", "m.png"], "uint16 pixels; 8-bit images only"),
    (["sub", "--out", "m.png"], "sub: not a file"),
    (["rgb.png", "--out", "m.jpg"], "PNG"),
    (["rgb.png", "--out", "m.png", "--kind", "forest"], "unknown kind 'forest'"),
    (["rgb.png", "--out", "m.png", "--method", "magic"], "unknown method 'magic'"),
    (["rgb.png", "--out", "m.png", "--kind", "row", "--method", "svm"], "not both"),
    (["rgb.png", "sub/rgb.png", "--out", "masks"], "would both write"),
    (["rgb.png", "grey.png", "--out", "notimage.png"], "this is a file"),
])
def test_bad_input_gets_one_line(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / "rgb.png", _scene())
    (tmp_path / "sub").mkdir()
    _write(tmp_path / "sub" / "rgb.png", _scene())
    cv2.imwrite(str(tmp_path / "grey.png"), np.zeros((10, 10), np.uint8))
    (tmp_path / "notimage.png").write_text("not a png")
    cv2.imwrite(str(tmp_path / "deep.png"), np.zeros((10, 10, 3), np.uint16))
    assert main(["segment", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "m.png").exists() and not (tmp_path / "masks").exists()
