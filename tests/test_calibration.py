import json

import numpy as np
import pytest

from protocol.calibration import CalibrationError, CameraIntrinsics, StereoCalibration


def sample() -> StereoCalibration:
    K = np.array([[1200.0, 0, 640], [0, 1200.0, 512], [0, 0, 1]])
    cam = CameraIntrinsics(K, np.array([-0.05, 0.01, 0, 0, 0]))
    return StereoCalibration((1280, 1024), cam, cam, np.eye(3), np.array([-0.089, 0, 0]), np.eye(4))


def test_round_trip(tmp_path):
    c = sample()
    c.save(tmp_path / "c.json")
    d = StereoCalibration.load(tmp_path / "c.json")
    assert d.image_size == (1280, 1024)
    assert np.allclose(d.left.K, c.left.K) and np.allclose(d.T, c.T)
    assert d.baseline_m == pytest.approx(0.089)
    assert np.allclose(d.world_from_left, np.eye(4))


@pytest.mark.parametrize("change, message", [
    (lambda d: d.pop("R"), "missing field 'R'"),
    (lambda d: d.update(image_size=[1280]), r"image_size must have shape \[2\]"),
    (lambda d: d["left"].update(K=[[0, 0, 0], [0, 1, 0], [0, 0, 1]]), "left.K is not a camera matrix"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "R is not a rotation matrix"),
    (lambda d: d.update(T=[0, 0, 0]), "T is zero"),
    (lambda d: d["right"].update(D=[0.1]), "right.D must be a list"),
])
def test_invalid_fields_are_named(change, message):
    d = sample().to_dict()
    change(d)
    with pytest.raises(CalibrationError, match=message):
        StereoCalibration.loads(json.dumps(d), "c.json")


def test_not_json():
    with pytest.raises(CalibrationError, match="c.json: not valid JSON"):
        StereoCalibration.loads("{", "c.json")


def test_a_calibration_that_is_not_utf8_is_one_line(tmp_path):
    from tests.test_cli import assert_one_line_error, phenorig

    (tmp_path / "calib.json").write_bytes(b'{"note": "\xff"}')
    with pytest.raises(CalibrationError, match=r"calib.json: not UTF-8 text \(byte 10 is 0xff\)"):
        StereoCalibration.load(tmp_path / "calib.json")
    proc = phenorig("import", "--left", str(tmp_path), "--right", str(tmp_path), "--calib", str(tmp_path / "calib.json"),
                    "--out", str(tmp_path / "x.mcap"))
    assert_one_line_error(proc, "calib.json", "not UTF-8")
