"""Damaged logs: every chunk is checked against its CRC while reading; analyze and batch refuse a damaged
log unless --allow-damaged, and then list the pairs it lost in damaged.csv.

The damage is a few bit flips inside one chunk of a log, chosen from the intact file's own chunk
index, so the pairs it costs are known from what that chunk held.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from analysis.logdamage import check_log, number_ranges
from analysis.logread import LogDamaged, LogReader
from protocol import topics
from tests.test_cli import assert_one_line_error, phenorig
from tests.test_logtools import chunk_messages, write_log

PAIR_TOPICS = {topics.PAIR, topics.image_topic("left"), topics.image_topic("right")}


def flip_bits(src: Path, dst: Path, chunk: int) -> None:
    """dst: src with three bits flipped in the middle of its chunk number `chunk`."""
    with open(src, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[chunk]
    data = bytearray(src.read_bytes())
    for k in (1, 2, 3):
        data[ci.chunk_start_offset + ci.chunk_length * k // 4] ^= 0x08
    dst.write_bytes(bytes(data))


def pairs_in_chunk(path: Path, chunk: int) -> set[int]:
    """The pairs with a message (an image or the pair record) in chunk number `chunk`, less the ones whose
    intact pair record elsewhere says the rig dropped them."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        topic = {c.id: c.topic for c in reader.get_summary().channels.values()}
        dropped = {m.sequence for _, c, m in reader.iter_messages(topics=[topics.PAIR])
                   if json.loads(m.data).get("dropped")}
    chunks = chunk_messages(path)
    inside = {(c, s) for c, s, _ in chunks[chunk][1] if topic[c] in PAIR_TOPICS}
    records_inside = {s for c, s in inside if topic[c] == topics.PAIR}
    return {s for _, s in inside if s not in dropped or s in records_inside}


def rechunk(src: Path, dst: Path, chunk_size: int) -> None:
    """dst: the messages, metadata and attachments of src in chunks of about chunk_size bytes."""
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(out, chunk_size=chunk_size)
        w.start()
        schemas = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        channels = {c.id: w.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0))
                    for c in summary.channels.values()}
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _, c, m in reader.iter_messages(log_time_order=False):
            w.add_message(channels[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


@pytest.mark.parametrize("chunk", [1, 3, 6])
def test_the_lost_pairs_are_those_of_the_damaged_chunk(tmp_path, chunk):
    path = write_log(tmp_path / "a.mcap")
    flip_bits(path, tmp_path / "bad.mcap", chunk)
    damage = check_log(tmp_path / "bad.mcap")
    assert damage.damaged and len(damage.state.damages) == 1
    assert "CRC" in damage.state.damages[0].reason
    expected = pairs_in_chunk(path, chunk)
    assert expected and set(damage.lost) == expected and damage.unknown_after is None
    assert "pairs lost:" in damage.describe() and "\n" not in damage.describe()
    assert not check_log(path).damaged and check_log(path).lost == {}


def test_the_reader_refuses_a_damaged_log_unless_allowed_and_then_skips_only_its_chunk(tmp_path):
    path = write_log(tmp_path / "a.mcap")
    flip_bits(path, tmp_path / "bad.mcap", 3)
    expected = pairs_in_chunk(path, 3)
    with pytest.raises(LogDamaged, match=f"pairs lost: {number_ranges(sorted(expected))}$"):
        list(LogReader(tmp_path / "bad.mcap").pairs())
    whole = [p.sequence for p in LogReader(path).pairs()]
    kept = [p.sequence for p in LogReader(tmp_path / "bad.mcap", allow_damaged=True).pairs()]
    assert kept == [s for s in whole if s not in expected]


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory):
    """A three-view simulated scan in one chunk per pair, and a copy with bit flips in the second pair's chunk."""
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    root = tmp_path_factory.mktemp("damaged")
    cfg = config.load(config.builtin("sim")).with_values(
        sim={"seed": 3, "width": 320, "height": 256, "record_pixel_truth": False}, plan={"views": 3})
    with Rig(cfg) as rig:
        assert run_scan(rig, root / "scan.mcap").pairs == 3
    with open(root / "scan.mcap", "rb") as f:
        image_bytes = max(len(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topics.image_topic("left")]))
    rechunk(root / "scan.mcap", root / "good.mcap", image_bytes * 3 // 2)  # a chunk closes after a pair's images
    chunks = chunk_messages(root / "good.mcap")
    second = next(k for k, (_, msgs) in enumerate(chunks) if 2 in pairs_in_chunk(root / "good.mcap", k))
    flip_bits(root / "good.mcap", root / "bad.mcap", second)
    lost = pairs_in_chunk(root / "good.mcap", second)
    assert 0 < len(lost) < 3
    return root, lost


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_analyze_stops_on_a_damaged_log_and_goes_on_only_when_allowed(sim_logs):
    root, lost = sim_logs
    proc = phenorig("analyze", str(root / "bad.mcap"), "--out", str(root / "refused"))
    assert_one_line_error(proc, "bad.mcap", "CRC", f"pairs lost: {number_ranges(sorted(lost))};", "--allow-damaged")
    assert not (root / "refused" / "traits.csv").exists()
    proc = phenorig("analyze", str(root / "bad.mcap"), "--out", str(root / "allowed"), "--allow-damaged")
    assert proc.returncode == 0, proc.stderr
    assert f"analysed {3 - len(lost)} pairs" in proc.stdout
    assert "damaged" in proc.stderr and "damaged.csv" in proc.stderr
    rows = read_rows(root / "allowed" / "damaged.csv")
    assert [int(r["pair"]) for r in rows] == sorted(lost) and all("CRC" in r["reason"] for r in rows)
    assert (root / "allowed" / "traits.csv").is_file()
    proc = phenorig("analyze", str(root / "good.mcap"), "--out", str(root / "whole"), "--no-rrd")
    assert proc.returncode == 0, proc.stderr
    assert not (root / "whole" / "damaged.csv").exists()


def test_batch_fails_a_damaged_log_and_lists_its_lost_pairs_when_allowed(sim_logs):
    root, lost = sim_logs
    proc = phenorig("batch", str(root / "bad.mcap"), "--out", str(root / "batch"), "--workers", "1")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    failures = read_rows(root / "batch" / "failures.csv")
    assert len(failures) == 1 and "pairs lost" in failures[0]["reason"] and "CRC" in failures[0]["reason"]
    proc = phenorig("batch", str(root / "bad.mcap"), "--out", str(root / "batch"), "--workers", "1",
                    "--allow-damaged")
    assert proc.returncode == 0, proc.stderr
    found = list((root / "batch" / "logs").glob("*/damaged.csv"))
    assert len(found) == 1 and [int(r["pair"]) for r in read_rows(found[0])] == sorted(lost)


def test_two_damaged_chunks_in_a_row_are_two_damages_each_with_its_pairs(tmp_path):
    path = write_log(tmp_path / "a.mcap")
    flip_bits(path, tmp_path / "one.mcap", 2)
    flip_bits(tmp_path / "one.mcap", tmp_path / "two.mcap", 3)
    damage = check_log(tmp_path / "two.mcap")
    with open(path, "rb") as f:
        index = make_reader(f).get_summary().chunk_indexes
    assert [d.offset for d in damage.state.damages] == [index[2].chunk_start_offset, index[3].chunk_start_offset]
    assert set(damage.lost) == pairs_in_chunk(path, 2) | pairs_in_chunk(path, 3)
    for chunk, other in ((2, 3), (3, 2)):  # a pair wholly in one chunk is put down to that chunk's damage
        for seq in pairs_in_chunk(path, chunk) - pairs_in_chunk(path, other):
            assert f"byte {index[chunk].chunk_start_offset}" in damage.lost[seq], seq
    whole = chunk_messages(path)
    assert [d.lost_messages for d in damage.state.damages] == [len(whole[2][1]), len(whole[3][1])]


def test_a_truncated_log_is_damage_too_and_its_intact_part_is_analysed_when_allowed(sim_logs):
    root, _ = sim_logs
    with open(root / "good.mcap", "rb") as f:
        index = make_reader(f).get_summary().chunk_indexes
    last_pair = max(k for k in range(len(index)) if pairs_in_chunk(root / "good.mcap", k))
    (root / "cut.mcap").write_bytes((root / "good.mcap").read_bytes()[:index[last_pair].chunk_start_offset + 100])
    proc = phenorig("analyze", str(root / "cut.mcap"), "--out", str(root / "cut"), "--no-rrd")
    assert_one_line_error(proc, "cut.mcap", "truncated", "--allow-damaged")
    proc = phenorig("analyze", str(root / "cut.mcap"), "--out", str(root / "cut"), "--no-rrd", "--allow-damaged")
    assert proc.returncode == 0, proc.stderr
    rows = read_rows(root / "cut" / "damaged.csv")
    assert rows[-1]["pair"].startswith("after ") and "truncated" in rows[-1]["reason"]
    assert (root / "cut" / "truth.csv").is_file()  # the truth record was in an intact chunk
