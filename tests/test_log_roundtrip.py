"""The recorder's log read back by analysis's reader: pairs by trigger id, calibration, truth."""

import numpy as np
import pytest

from analysis.logread import LogError, LogReader
from device.acquisition.recorder import McapRecorder
from protocol import topics
from tests.test_calibration import sample


def write_log(path, n=3, drop=None):
    calib = sample()
    rng = np.random.default_rng(0)
    frames = {}
    with McapRecorder(path) as rec:
        rec.metadata(topics.META_SESSION, {"config": "[plan]\nviews = 3\n"})
        rec.write_calibration(calib)
        rec.write_json(topics.SIM_TRUTH, {"traits": {"plant_height": 0.3}})
        for tid in range(1, n + 1):
            for cam in ("left", "right"):
                img = rng.integers(0, 256, (8, 10, 3), dtype=np.uint8)
                frames[(tid, cam)] = img
                if (tid, cam) != drop:
                    rec.write_image(cam, img, stamp_ns=tid * 1000, sequence=tid)
            rec.write_json(topics.PAIR, {"trigger_id": tid, "view": tid - 1, "turntable_angle_rad": 0.1 * tid,
                                         "dropped": (tid, "left") == drop or (tid, "right") == drop},
                           sequence=tid)
    return frames


def test_pairs_come_back_by_sequence(tmp_path):
    frames = write_log(tmp_path / "a.mcap")
    reader = LogReader(tmp_path / "a.mcap")
    info = reader.info()
    assert info.calibration.image_size == (1280, 1024)
    assert info.sim_truth["traits"]["plant_height"] == 0.3
    assert "views = 3" in info.session["config"]
    pairs = list(reader.pairs())
    assert [p.sequence for p in pairs] == [1, 2, 3]
    for p in pairs:
        assert np.array_equal(p.left, frames[(p.sequence, "left")])
        assert np.array_equal(p.right, frames[(p.sequence, "right")])
        assert p.turntable_angle_rad == pytest.approx(0.1 * p.sequence)


def test_dropped_pair_is_skipped(tmp_path):
    write_log(tmp_path / "a.mcap", drop=(2, "right"))
    assert [p.sequence for p in LogReader(tmp_path / "a.mcap").pairs()] == [1, 3]


def test_truncated_log_is_a_clear_error(tmp_path):
    write_log(tmp_path / "a.mcap")
    data = (tmp_path / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match="cut.mcap: not a readable MCAP log"):
        LogReader(tmp_path / "cut.mcap").info()


def test_garbage_is_a_clear_error(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"hello, not mcap" * 10)
    with pytest.raises(LogError, match="x.mcap"):
        LogReader(tmp_path / "x.mcap").info()


@pytest.mark.parametrize("angle_rad", [0.0, 1.2])
def test_turntable_transforms_always_carry_translation_and_rotation(tmp_path, angle_rad):
    """A zero translation (and, at 0 rad, a rotation with z = 0) is still on the wire, as a reader wants it."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from protocol import images

    with McapRecorder(tmp_path / "tf.mcap", disk_reserve_bytes=0) as rec:
        rec.write_protobuf(topics.TF, images.turntable_transform(angle_rad, 1000), 1000)
    with open(tmp_path / "tf.mcap", "rb") as f:
        [(_, _, _, tf)] = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topics.TF])
    assert tf.HasField("translation") and tf.HasField("rotation")
    assert (tf.translation.x, tf.translation.y, tf.translation.z) == (0.0, 0.0, 0.0)
    assert tf.rotation.w == pytest.approx(np.cos(angle_rad / 2)) and tf.rotation.z == pytest.approx(np.sin(angle_rad / 2))
