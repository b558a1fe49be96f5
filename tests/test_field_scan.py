"""The side-view field pass: distance-triggered pairs along a simulated maize row, the rig moving with the vehicle."""

import json
import time

import numpy as np
from mcap.reader import make_reader

from analysis.logread import LogReader
from device.rig import config
from device.rig import Rig
from device.acquisition.scan import run_scan
from protocol import topics


def test_a_field_pass_shoots_every_spacing_along_the_row(tmp_path):
    # half the field speed: a step that fires late (the simulator's render thread holds the interpreter
    # on a loaded machine) is then half as far off, and the test checks the stepping, not the machine's load
    cfg = config.load(config.builtin("sim-field")).with_values(sim={"width": 320, "height": 256},
                                                               plan={"pairs": 5}, odometry={"speed_m_s": 0.75})
    assert cfg["plan"]["mode"] == "distance" and cfg["sim"]["scene"] == "field"
    with Rig(cfg) as rig:
        summary = run_scan(rig, tmp_path / "field.mcap")
    assert (summary.pairs, summary.drops) == (5, 0)
    with open(tmp_path / "field.mcap", "rb") as f:
        records = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topics.PAIR])]
    distances = [r["distance_m"] for r in records]
    # dead reckoning between the 10 Hz odometry frames: one pair per 0.2 m step, none skipped or doubled;
    # a step may fire a little late when the simulator's render thread holds the interpreter
    assert [r["distance_step"] for r in records] == [1, 2, 3, 4, 5]
    assert all(0.2 * r["distance_step"] - 0.01 <= r["distance_m"] <= 0.2 * r["distance_step"] + 0.15
               for r in records), distances
    pairs = list(LogReader(tmp_path / "field.mcap").pairs())
    first, last = pairs[0].left.astype(float), pairs[-1].left.astype(float)
    assert np.abs(first - last).mean() > 5  # the row moved past the cameras
    assert all(p.truth["left_labels"].max() >= 10 for p in pairs)  # leaves in every view


def test_the_simulated_vehicle_waits_at_the_row_start_until_the_pass_begins(tmp_path):
    """Built, the rig's vehicle is parked (its ECU broadcasting speed 0); however long the session takes to start
    (a loaded machine), the pass begins at the row's start, and the session records where it found the vehicle."""
    cfg = config.load(config.builtin("sim-field")).with_values(sim={"width": 320, "height": 256},
                                                               plan={"pairs": 2})
    with Rig(cfg) as rig:
        time.sleep(0.5)  # 0.75 m at 1.5 m/s, had it been driving
        assert rig.sim.vehicle.distance_m == 0.0 and rig.sim.vehicle.speed_m_s == 0.0
        summary = run_scan(rig, tmp_path / "field.mcap")
        assert rig.sim.vehicle.speed_m_s == cfg["odometry"]["speed_m_s"]  # it drove off with the pass
    assert summary.pairs == 2
    with open(tmp_path / "field.mcap", "rb") as f:
        messages = list(make_reader(f).iter_messages(topics=[topics.PAIR, topics.SIM_PAIR_TRUTH]))
    records = [json.loads(m.data) for _, c, m in messages if c.topic == topics.PAIR]
    truths = [json.loads(m.data) for _, c, m in messages if c.topic == topics.SIM_PAIR_TRUTH]
    assert all(r["odometry_start_m"] < 0.05 for r in records)  # a distance counter that kept counting from ~0
    # the head's true travel at each pair is the session's distance plus where it started
    for r, t in zip(records, truths):
        assert abs(t["travel_m"] - (r["distance_m"] + r["odometry_start_m"])) < 0.1
