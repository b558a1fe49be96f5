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
from device.acquisition.recorder import McapRecorder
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


def three_pair_log(path):
    """Three pairs, written synchronously in chunks of about one pair: the first chunk holds the calibration
    and pair 1's images, each later one a pair record and the next pair's images."""
    from protocol.logwrite import LogWriter

    rng = np.random.default_rng(1)
    with LogWriter(path, chunk_size=16 * 1024) as log:
        log.metadata(topics.META_SESSION, {"config": "[plan]\nviews = 3\n"})
        log.write_calibration(sample(), 10**8)
        for seq in (1, 2, 3):
            for cam in ("left", "right"):
                log.write_image(cam, rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), seq, seq * 10**8, seq)
            log.write_json(topics.PAIR, {"trigger_id": seq, "dropped": False}, seq * 10**8 + 1, seq)
    return path


def zero_4_kb(path, chunk: int, out, keep_summary: bool = True):
    """out: path with 4 KB of zeros from 32 bytes into its chunk number `chunk` (cut before the summary,
    as a crash leaves a file, unless keep_summary); the chunk's index."""
    with open(path, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[chunk]
    assert ci.chunk_length > 4096 + 64
    data = bytearray(path.read_bytes())
    data[ci.chunk_start_offset + 32:ci.chunk_start_offset + 32 + 4096] = bytes(4096)
    out.write_bytes(bytes(data if keep_summary else data[:chunk_messages(path)[-1][0]]))
    return ci


def test_recover_resyncs_after_4_kb_of_zeros_in_the_first_chunk(tmp_path):
    path = three_pair_log(tmp_path / "a.mcap")
    assert {s for _, s, _ in chunk_messages(path)[0][1] if s} == {1}  # pair 1's images, nothing of pairs 2 and 3
    first = zero_4_kb(path, 0, tmp_path / "zeros.mcap")
    result = logtools.recover(tmp_path / "zeros.mcap", tmp_path / "out.mcap")
    assert result.pairs == 2
    assert [p.sequence for p in LogReader(tmp_path / "out.mcap").pairs()] == [2, 3]
    text = result.describe()
    assert f"byte {first.chunk_start_offset}" in text and "DAMAGED" in text and "truncated" not in text.lower()
    assert "4 messages lost" in text  # the calibration's two and pair 1's two images, from the chunk index
    assert result.state.complete and not result.state.intact


def test_recover_without_a_summary_finds_the_next_chunk_by_its_crc(tmp_path):
    path = three_pair_log(tmp_path / "a.mcap")
    third = zero_4_kb(path, 2, tmp_path / "zeros.mcap", keep_summary=False)  # pair 2's record, pair 3's images
    result = logtools.recover(tmp_path / "zeros.mcap", tmp_path / "out.mcap")
    assert [p.sequence for p in LogReader(tmp_path / "out.mcap").pairs()] == [1] and result.pairs == 1
    with open(path, "rb") as f:
        last = make_reader(f).get_summary().chunk_indexes[3]
    assert (result.state.damages[0].offset, result.state.damages[0].end) == (third.chunk_start_offset,
                                                                             last.chunk_start_offset)
    assert result.messages == logtools.summarise(path).messages - 3  # all but pair 2's record, pair 3's images
    zero_4_kb(path, 0, tmp_path / "first.mcap", keep_summary=False)  # the image channels' records go with it:
    # without a summary nothing else says which topic their messages are on
    text = logtools.recover(tmp_path / "first.mcap", tmp_path / "out2.mcap").describe()
    assert "4 messages whose channel record was lost" in text


def test_a_bit_flip_is_a_crc_error_not_a_truncation(tmp_path, capsys):
    path = write_log(tmp_path / "a.mcap")
    with open(path, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[2]
    data = bytearray(path.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length // 2] ^= 0x01
    (tmp_path / "flip.mcap").write_bytes(bytes(data))
    s = logtools.summarise(tmp_path / "flip.mcap")
    assert s.state.complete and [d.reason for d in s.state.damages] == [
        f"a chunk at byte {ci.chunk_start_offset} fails its CRC check"]
    assert logtools.info_main(argparse.Namespace(log=str(tmp_path / "flip.mcap"))) == 1
    first = capsys.readouterr().out.splitlines()[0]
    assert "DAMAGED" in first and "CRC" in first and "TRUNCATED" not in first
    kept = logtools.recover(tmp_path / "flip.mcap", tmp_path / "out.mcap")
    whole = logtools.summarise(path)
    assert kept.messages == whole.messages - s.state.damages[0].lost_messages
    with open(path, "rb") as f:
        after = make_reader(f).get_summary().chunk_indexes[3]
    assert kept.state.damages[0].end == after.chunk_start_offset  # reading resumed at the next chunk


def test_info_on_a_folder_says_it_is_a_folder(tmp_path):
    with pytest.raises(UserError, match="is a folder, not a log file"):
        logtools.info_main(argparse.Namespace(log=str(tmp_path)))


def test_info_into_a_closed_pipe_ends_quietly(tmp_path):
    import os
    import subprocess
    import sys

    write_log(tmp_path / "a.mcap")
    read_end, write_end = os.pipe()
    os.close(read_end)  # as `| head` does once it has its lines
    try:
        proc = subprocess.run([sys.executable, "-m", "host.cli", "info", str(tmp_path / "a.mcap")], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write_end)
    assert proc.stderr == "" and proc.returncode == 141
