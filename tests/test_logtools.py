"""`phenorig info` and `phenorig recover` on complete, truncated, killed and bad logs."""

import argparse
import signal
import struct
import time

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk

from analysis.logread import LogReader
from device import logtools
from device.recorder import McapRecorder
from protocol import topics
from protocol.errors import UserError
from tests.test_calibration import sample
from tests.test_recorder import WAIT, messages, read_pairs, start_child


def write_log(path, n=12):
    rng = np.random.default_rng(0)
    with McapRecorder(path, chunk_size=8 * 1024, disk_reserve_bytes=0, state_interval_s=1e9) as rec:
        rec.metadata(topics.META_SESSION, {"config": "[plan]\nviews = 3\n", "phenorig": "0"})
        rec.write_calibration(sample(), log_time_ns=10**8)
        for seq in range(1, n + 1):
            for cam in ("left", "right"):
                rec.write_image(cam, rng.integers(0, 256, (24, 32, 3), dtype=np.uint8), seq, log_time_ns=seq * 10**8,
                                sequence=seq)
            rec.write_json(topics.PAIR, {"trigger_id": seq, "dropped": seq == 5}, log_time_ns=seq * 10**8,
                           sequence=seq)
        rec.write_json(topics.FAULT, {"device": "camera left", "reason": "no frame for trigger 5"},
                       log_time_ns=5 * 10**8)
    return path


def chunk_messages(path):
    """For each chunk of a complete file: its end offset and the (channel, sequence, log_time) inside."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            msgs = [(r.channel_id, r.sequence, r.log_time) for r in breakup_chunk(chunk) if hasattr(r, "sequence")]
            out.append((ci.chunk_start_offset + ci.chunk_length, msgs))
    return out


def test_info_on_a_complete_log(tmp_path, capsys):
    path = write_log(tmp_path / "a.mcap")
    s = logtools.summarise(path)
    assert s.state.complete
    assert s.topics[topics.image_topic("left")].count == 12
    assert s.pair_records == 12 and s.pairs_dropped == 1 and s.complete_pairs == 11
    assert s.fault_count == 1 and s.faults == ["camera left: no frame for trigger 5"]
    assert s.metadata[topics.META_SESSION] == ["config", "phenorig"]
    assert s.duration_s == pytest.approx(1.1)
    assert logtools.info_main(argparse.Namespace(log=str(path))) == 0
    out = capsys.readouterr().out
    assert "complete" in out and "11 complete, 1 dropped" in out and "phenorig.session: config, phenorig" in out
    assert "10.00 Hz" in out  # 12 image messages over 1.1 s of log time


def test_info_on_a_truncated_log_says_so_and_summarises_what_is_there(tmp_path, capsys):
    data = write_log(tmp_path / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    s = logtools.summarise(tmp_path / "cut.mcap")
    assert not s.state.complete and 0 < s.complete_pairs < 11
    assert logtools.info_main(argparse.Namespace(log=str(tmp_path / "cut.mcap"))) == 1
    out = capsys.readouterr().out
    assert "TRUNCATED" in out and "phenorig.session" in out


@pytest.mark.parametrize("fraction", [0.15, 0.4, 0.55, 0.7, 0.85, 0.97])
def test_recover_keeps_every_complete_message_before_the_cut(tmp_path, fraction):
    path = write_log(tmp_path / "a.mcap")
    data = path.read_bytes()
    cut = int(len(data) * fraction)
    chunks = chunk_messages(path)
    assert len(chunks) >= 6
    expected = sorted(m for end, msgs in chunks if end <= cut for m in msgs)
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    result = logtools.recover(tmp_path / "cut.mcap", tmp_path / "out.mcap")
    with open(tmp_path / "out.mcap", "rb") as f:
        reader = make_reader(f)
        topic_ids = {c.topic: c.id for c in reader.get_summary().channels.values()}
        got = [(ch.topic, m.sequence, m.log_time) for _, ch, m in reader.iter_messages()]
    with open(path, "rb") as f:
        original = {c.id: c.topic for c in make_reader(f).get_summary().channels.values()}
    assert sorted(got) == sorted((original[c], s, t) for c, s, t in expected)
    assert result.messages == len(got)
    assert not result.state.complete and result.state.size == cut and 0 < result.bytes_dropped < cut
    assert set(topic_ids) <= set(original.values())
    info = LogReader(tmp_path / "out.mcap").info()  # metadata and calibration attachment carried over
    assert "views = 3" in info.session["config"]
    assert result.pairs == len(list(LogReader(tmp_path / "out.mcap").pairs()))


def test_recover_of_a_complete_log_keeps_everything(tmp_path):
    path = write_log(tmp_path / "a.mcap")
    result = logtools.recover(path, tmp_path / "out.mcap")
    assert result.state.complete and result.bytes_dropped == 0
    assert result.messages == logtools.summarise(path).messages and result.pairs == 11


def test_kill_9_of_a_recording_child_then_recover_keeps_every_pair_older_than_1s(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = start_child(path, "plain")
    try:
        reported = read_pairs(proc, 100)  # about 2 to 3 s of recording
        killed_at = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(WAIT)
    finally:
        proc.kill()
    assert not logtools.summarise(path).state.complete
    result = logtools.recover(path, tmp_path / "rescued.mcap")
    kept = {p.sequence for p in LogReader(tmp_path / "rescued.mcap").pairs()}
    older = [seq for seq, t in reported if t < killed_at - 1_000_000_000]
    assert older, "the child did not record for more than a second"
    assert [s for s in older if s not in kept] == []
    assert result.pairs == len(kept)


def test_bad_input_is_a_one_line_user_error_naming_the_file(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"hello, not mcap" * 10)
    for bad in (tmp_path / "x.mcap", tmp_path / "missing.mcap"):
        with pytest.raises(UserError, match=str(bad.name)) as e:
            logtools.info_main(argparse.Namespace(log=str(bad)))
        assert "\n" not in str(e.value)
        with pytest.raises(UserError, match=str(bad.name)):
            logtools.recover_main(argparse.Namespace(input=str(bad), output=str(tmp_path / "out.mcap")))
    assert not (tmp_path / "out.mcap").exists()
    path = write_log(tmp_path / "a.mcap")
    with pytest.raises(UserError, match="new file"):
        logtools.recover(path, path)


def test_a_garbage_length_in_the_tail_is_damage_not_a_crash(tmp_path):
    path = write_log(tmp_path / "a.mcap")
    data = path.read_bytes()
    cut = chunk_messages(path)[2][0]  # right after a chunk record: the next record is the garbage one
    (tmp_path / "g.mcap").write_bytes(data[:cut] + struct.pack("<BQ", 0x06, 2**62) + b"x" * 100)
    found, state = messages(tmp_path / "g.mcap")
    assert not state.complete and "cut short" in state.damage
    assert {sq for t, sq, _ in found if t == topics.PAIR} >= {1}
