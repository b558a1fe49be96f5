"""The crash-safe recorder: time-based chunk close, rotation, queue overflow policy, signals, disk reserve, Bayer."""

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from analysis.logread import LogReader
from device import logtools
from device.acquisition.recorder import (
    McapRecorder,
    RecorderStopped,
    encode_raw_image,
    is_droppable,
)
from protocol import images, topics
from tests.test_calibration import sample

REPO = Path(__file__).resolve().parents[1]
WAIT = 60.0  # generous real-time limit for a background step to happen; never an assertion on speed

# A recording child process: prints "seq log_time_ns" after handing each pair to the recorder.
CHILD = r"""
import sys, time
import numpy as np
from device.acquisition.recorder import McapRecorder, install_signal_handlers
from protocol import topics
from tests.test_calibration import sample
rec = McapRecorder(sys.argv[1], chunk_size=1 << 20, disk_reserve_bytes=0)
if sys.argv[2] == "handlers":
    install_signal_handlers(rec)
rec.metadata(topics.META_SESSION, {"config": "child"})
rec.write_calibration(sample())
rng = np.random.default_rng(0)
seq = 0
with rec:
    while True:
        seq += 1
        for cam in ("left", "right"):
            rec.write_image(cam, rng.integers(0, 256, (32, 40, 3), dtype=np.uint8), seq, sequence=seq)
        t = time.monotonic_ns()
        rec.write_json(topics.PAIR, {"trigger_id": seq, "dropped": False}, log_time_ns=t, sequence=seq)
        print(seq, t, flush=True)
        time.sleep(0.02)
"""


def start_child(path, mode):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-c", CHILD, str(path), mode], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def read_pairs(proc, n):
    """Lines "seq log_time" until n pairs were reported."""
    out = []
    for line in proc.stdout:
        out.append(tuple(int(x) for x in line.split()))
        if len(out) >= n:
            break
    return out


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def messages(path):
    """(topic, sequence, decoded json or None) of every intact message, in file order."""
    state = logtools.ScanState()
    chans, out = {}, []
    for rec in logtools.read_records(path, state):
        if type(rec).__name__ == "Channel":
            chans[rec.id] = rec
        elif type(rec).__name__ == "Message":
            ch = chans[rec.channel_id]
            out.append((ch.topic, rec.sequence, topics.decode_json(rec.data) if ch.message_encoding == "json" else None))
    return out, state


def write_pair(rec, seq, size=(16, 20)):
    rng = np.random.default_rng(seq)
    for cam in ("left", "right"):
        rec.write_image(cam, rng.integers(0, 256, (*size, 3), dtype=np.uint8), seq, sequence=seq)
    rec.write_json(topics.PAIR, {"trigger_id": seq, "dropped": False}, sequence=seq)


def wait_until(cond):
    done = threading.Event()
    for _ in range(int(WAIT / 0.01)):
        if cond():
            return True
        done.wait(0.01)
    return False


def test_chunks_close_on_the_recorder_clock_not_only_by_size(tmp_path):
    clock = FakeClock()
    rec = McapRecorder(tmp_path / "a.mcap", clock=clock, disk_reserve_bytes=0)
    try:
        rec.write_json(topics.TURNTABLE, {"angle_rad": 0.5, "state": "idle"})
        assert rec.sync(WAIT)
        # no time has passed on the recorder clock: the message sits in the open chunk, not on disk
        assert [m for m in messages(rec.path)[0] if m[0] == topics.TURNTABLE] == []
        assert rec.flushes == 0
        clock.t = rec.flush_interval_s  # half a second later the writer thread closes the chunk and fsyncs
        assert wait_until(lambda: rec.flushes >= 1)
        found, state = messages(rec.path)
        assert (topics.TURNTABLE, 0, {"angle_rad": 0.5, "state": "idle"}) in found
        assert not state.complete  # the file is still being written, yet readable up to the last chunk
    finally:
        rec.close()
    assert messages(rec.path)[1].complete


def test_rotation_by_size_cuts_between_pairs_and_each_file_stands_alone(tmp_path):
    with McapRecorder(tmp_path / "scan.mcap", chunk_size=4096, max_file_bytes=20_000, disk_reserve_bytes=0) as rec:
        rec.metadata(topics.META_SESSION, {"config": "[plan]\nviews = 3\n"})
        rec.write_calibration(sample())
        for seq in range(1, 31):
            write_pair(rec, seq)
    assert len(rec.paths) >= 3
    assert [p.name for p in rec.paths[:2]] == ["scan-0001.mcap", "scan-0002.mcap"]
    seen = []
    for p in rec.paths:
        reader = LogReader(p)
        info = reader.info()  # every file has the session metadata and calibration attachment
        assert info.calibration.image_size == (1280, 1024)
        assert "views = 3" in info.session["config"]
        found = messages(p)[0]
        assert {t for t, _, _ in found} >= {topics.calibration_topic("left"), topics.calibration_topic("right")}
        pair_seqs = [s for t, s, _ in found if t == topics.PAIR]
        image_seqs = {s for t, s, _ in found if t.endswith("/image")}
        assert image_seqs == set(pair_seqs)  # no pair is split across files
        seen += [pr.sequence for pr in reader.pairs()]
    assert seen == list(range(1, 31))


def test_rotation_by_duration_on_the_recorder_clock(tmp_path):
    clock = FakeClock()
    with McapRecorder(tmp_path / "scan.mcap", max_file_seconds=10.0, clock=clock, disk_reserve_bytes=0) as rec:
        rec.write_calibration(sample())
        for seq in range(1, 10):
            write_pair(rec, seq)
            assert rec.sync(WAIT)
            clock.t += 4.0  # pairs at 0, 4, 8 | 12, 16 | 20 ... s: a new file every 10 s (at a pair boundary)
    per_file = [[pr.sequence for pr in LogReader(p).pairs()] for p in rec.paths]
    assert per_file == [[1, 2, 3], [4, 5, 6], [7, 8, 9]]


def test_full_queue_drops_newest_images_only_and_logs_each_drop(tmp_path):
    clock_open = threading.Event()
    clock_open.set()
    writer_blocked = threading.Event()
    t = [0.0]

    def clock():  # lets the test hold the writer thread still while the queue fills
        if not clock_open.is_set():
            writer_blocked.set()
            clock_open.wait()
        return t[0]

    img = np.zeros((10, 20, 3), np.uint8)  # 600 bytes
    rec = McapRecorder(tmp_path / "a.mcap", queue_bytes=1500, clock=clock, disk_reserve_bytes=0)
    clock_open.clear()
    assert writer_blocked.wait(WAIT)
    for seq in range(1, 6):
        rec.write_image("left", img, seq, sequence=seq)
        rec.write_json(topics.PAIR, {"trigger_id": seq, "dropped": False}, sequence=seq)
    assert rec.dropped == {topics.image_topic("left"): 3}
    t[0] = 5.0  # a state record is due when the writer runs again
    clock_open.set()
    rec.close()
    found, state = messages(rec.path)
    assert state.complete
    assert [s for tp, s, _ in found if tp == topics.image_topic("left")] == [1, 2]
    assert [s for tp, s, _ in found if tp == topics.PAIR] == [1, 2, 3, 4, 5]  # rig records never dropped
    faults = [m["reason"] for tp, _, m in found if tp == topics.FAULT]
    assert len(faults) == 3 and all("queue full" in f for f in faults)
    assert [f.endswith(f"sequence {s}") for f, s in zip(faults, (3, 4, 5))] == [True] * 3
    states = [m for tp, _, m in found if tp == topics.RECORDER]
    assert states and states[-1]["dropped"] == 3
    assert states[-1]["dropped_by_topic"] == {topics.image_topic("left"): 3}
    assert logtools.summarise(rec.path).recorder_drops == 3


def test_droppable_topics():
    assert is_droppable(topics.image_topic("left")) and is_droppable(topics.sim_depth_topic("right"))
    for topic in (topics.PAIR, topics.FAULT, topics.TRIGGER, topics.TF, topics.SIM_TRUTH, topics.RECORDER,
                  topics.calibration_topic("left")):
        assert not is_droppable(topic)


def test_sigterm_to_a_recording_child_leaves_a_complete_readable_file(tmp_path):
    path = tmp_path / "child.mcap"
    proc = start_child(path, "handlers")
    try:
        reported = read_pairs(proc, 20)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(WAIT) == 128 + signal.SIGTERM, proc.stderr.read()
    finally:
        proc.kill()
    summary = logtools.summarise(path)
    assert summary.state.complete
    assert summary.complete_pairs >= len(reported)  # everything handed over before the signal is in
    assert any("SIGTERM received" in f for f in summary.faults)
    assert len(list(LogReader(path).pairs())) == summary.complete_pairs


def test_disk_reserve_stops_cleanly_with_a_fault(tmp_path):
    free = [10 * 1024 * 1024]
    rec = McapRecorder(tmp_path / "a.mcap", chunk_size=64 * 1024, disk_reserve_bytes=9 * 1024 * 1024,
                       free_space=lambda d: free[0], clock=FakeClock())
    img = np.random.default_rng(0).integers(0, 256, (100, 100, 3), dtype=np.uint8)  # 30 kB, incompressible
    with pytest.raises(RecorderStopped, match="disk nearly full"):
        for seq in range(1, 1000):
            rec.write_image("left", img, seq, sequence=seq)
            rec.write_json(topics.PAIR, {"trigger_id": seq, "dropped": False}, sequence=seq)
            rec.sync(WAIT)
    rec.close()
    assert rec.stopped_reason.startswith("disk nearly full")
    size = rec.path.stat().st_size
    assert size <= 1024 * 1024  # stopped before eating into the reserve
    summary = logtools.summarise(rec.path)
    assert summary.state.complete
    assert any("recording stopped: disk nearly full" in f for f in summary.faults)


def test_byte_budget_stops_cleanly(tmp_path):
    rec = McapRecorder(tmp_path / "a.mcap", chunk_size=64 * 1024, max_bytes_total=500_000, disk_reserve_bytes=0)
    img = np.random.default_rng(0).integers(0, 256, (100, 100, 3), dtype=np.uint8)
    with pytest.raises(RecorderStopped, match="byte budget"):
        for seq in range(1, 1000):
            rec.write_image("left", img, seq, sequence=seq)
            rec.sync(WAIT)
    rec.close()
    assert rec.path.stat().st_size <= 500_000
    assert logtools.summarise(rec.path).state.complete


def test_refuses_to_start_below_the_reserve(tmp_path):
    with pytest.raises(RecorderStopped, match="MB free"):
        McapRecorder(tmp_path / "a.mcap", free_space=lambda d: 100, disk_reserve_bytes=1000)


def test_disk_reserve_on_a_real_small_tmpfs(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=20m", "tmpfs", str(mnt)], capture_output=True, text=True,
                       check=False)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        rec = McapRecorder(mnt / "a.mcap", chunk_size=256 * 1024, disk_reserve_bytes=4 * 1024 * 1024,
                           disk_check_interval_s=0.0)
        img = np.random.default_rng(0).integers(0, 256, (512, 512, 3), dtype=np.uint8)  # 786 kB
        with pytest.raises(RecorderStopped, match="disk nearly full"):
            for seq in range(1, 100):
                rec.write_image("left", img, seq, sequence=seq)
                rec.sync(WAIT)
        rec.close()
        summary = logtools.summarise(rec.path)
        assert summary.state.complete and summary.topics[topics.image_topic("left")].count >= 10
        assert any("disk nearly full" in f for f in summary.faults)
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_writes_after_close_are_refused(tmp_path):
    rec = McapRecorder(tmp_path / "a.mcap", disk_reserve_bytes=0)
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RuntimeError, match="already closed"):
        rec.write_json(topics.FAULT, {"device": "x", "reason": "y"})


def test_fast_image_encoding_parses_to_the_same_message():
    img = np.random.default_rng(0).integers(0, 256, (7, 9, 3), dtype=np.uint8)
    msg = images.RawImage()
    msg.ParseFromString(encode_raw_image(img, "cam_left", 123_456_789_012))
    assert msg == images.raw_image(img, "cam_left", 123_456_789_012)
    assert np.array_equal(images.decode_raw_image(msg), img)


def test_bayer_mosaic_round_trip_and_colour_order(tmp_path):
    rgb = np.zeros((16, 20, 3), np.uint8)
    rgb[...] = (200, 100, 30)  # a flat colour survives demosaicing exactly, so R and B must not swap
    mosaic = images.bayer_mosaic(rgb)
    msg = images.raw_image(mosaic, "cam_left", 0, encoding="bayer_rggb8")
    assert msg.encoding == "bayer_rggb8" and len(msg.data) == 16 * 20
    assert np.array_equal(images.decode_raw_image(msg, demosaic=False), mosaic)
    assert np.array_equal(images.decode_raw_image(msg)[4:-4, 4:-4], rgb[4:-4, 4:-4])
    with pytest.raises(ValueError):
        images.raw_image(rgb, "cam_left", 0, encoding="bayer_rggb8")
    with McapRecorder(tmp_path / "b.mcap", disk_reserve_bytes=0) as rec:
        rec.write_calibration(sample())
        for cam in ("left", "right"):
            rec.write_image(cam, mosaic, 1, sequence=1, encoding="bayer_rggb8")
        rec.write_json(topics.PAIR, {"trigger_id": 1, "dropped": False}, sequence=1)
    (pair,) = LogReader(tmp_path / "b.mcap").pairs()
    assert pair.left.shape == (16, 20, 3) and tuple(pair.left[8, 10]) == (200, 100, 30)
