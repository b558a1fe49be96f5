"""tests/strip_sim.py: the copy keeps everything a rig records and drops only the simulator's channels."""

import numpy as np

from analysis.logread import LogReader
from device.acquisition.recorder import McapRecorder
from protocol import images, topics
from tests.strip_sim import strip_sim, topics_of
from tests.test_calibration import sample


def test_strip_sim_drops_only_the_sim_channels(tmp_path):
    rng = np.random.default_rng(0)
    src, dst = tmp_path / "sim.mcap", tmp_path / "rig.mcap"
    with McapRecorder(src) as rec:
        rec.metadata(topics.META_SESSION, {"config": "[plan]\nviews = 2\n"})
        rec.write_calibration(sample())
        rec.write_json(topics.SIM_TRUTH, {"traits": {"plant_height": 0.3}})
        for seq in (1, 2):
            for cam in ("left", "right"):
                rec.write_image(cam, rng.integers(0, 256, (8, 10, 3), dtype=np.uint8), stamp_ns=seq, sequence=seq)
            rec.write_protobuf(topics.sim_labels_topic("left"),
                               images.raw_image(np.full((8, 10), 10, np.uint8), "cam_left", seq), sequence=seq)
            rec.write_json(topics.PAIR, {"trigger_id": seq, "view": seq - 1, "turntable_angle_rad": 0.5 * seq},
                           sequence=seq)
    dropped = strip_sim(src, dst)
    assert dropped == {topics.SIM_TRUTH: 1, topics.sim_labels_topic("left"): 2}
    assert topics_of(dst) == {t for t in topics_of(src) if not t.startswith("/sim/")}
    a, b = LogReader(src), LogReader(dst)
    ia, ib = a.info(), b.info()
    assert ia.sim_truth is not None and ib.sim_truth is None
    assert ib.session == ia.session and ib.calibration.to_json() == ia.calibration.to_json()
    pa, pb = list(a.pairs()), list(b.pairs())
    assert [p.sequence for p in pb] == [1, 2] and all(p.truth == {} for p in pb)
    assert [p.turntable_angle_rad for p in pb] == [p.turntable_angle_rad for p in pa]
    assert all(np.array_equal(x.left, y.left) and np.array_equal(x.right, y.right) for x, y in zip(pa, pb))
