"""Which stereo pairs a damaged log lost: read every chunk against its CRC and account for every pair.

A log's pairs are numbered 1, 2, 3, ... (the MCAP sequence of a pair's images and its `/rig/pair`
record, one record per trigger even for a pair the rig dropped), so a damaged chunk's pairs can be
named from what is intact around it: a pair whose record or an image is missing, a number missing
between two intact ones, and the pair records that the damaged chunk's message index lists after
the last intact one. Images the recorder itself dropped on a full queue are its own `/rig/fault`
records, not damage. The analysis refuses a damaged log unless asked (`--allow-damaged`), and then
lists the lost pairs in `damaged.csv`. The same pass keeps the session metadata, the attachments and
the simulator's truth record, so what the analysis reads besides the pairs is intact too.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Message, Metadata

from protocol import topics
from protocol.mcapscan import Damage, ScanState, json_fields, read_records

DAMAGED_CSV = "damaged.csv"
SIDES = ("left", "right")
_QUEUE_DROP = re.compile(r"dropped (\S+) sequence (\d+)")


@dataclass
class LogDamage:
    """The damage of one log and the pairs it cost (empty when the log is intact)."""
    path: Path
    state: ScanState
    lost: dict[int, str] = field(default_factory=dict)  # pair number -> the damage that took it
    unknown_after: int | None = None  # pairs after this one may be lost too (a damaged end, no index left)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  # name -> fields (the last record)
    attachments: dict[str, bytes] = field(default_factory=dict)  # name -> data (the last one)
    sim_truth: bytes | None = None  # the last /sim/truth message (truth.csv only)

    @property
    def damaged(self) -> bool:
        return bool(self.state.damages)

    def describe(self) -> str:
        """One line: what is damaged and which pairs were lost."""
        parts = "; ".join(dict.fromkeys(d.reason for d in self.state.damages))
        lost = number_ranges(sorted(self.lost))
        if self.unknown_after is not None:
            lost += f"{', and ' if lost else ''}any after pair {self.unknown_after}"
        return f"{self.path}: damaged log ({parts}); pairs lost: {lost or 'none'}"

    def write_csv(self, out: str | Path) -> Path:
        """out/damaged.csv: pair,reason, one row per lost pair."""
        path = Path(out) / DAMAGED_CSV
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(("pair", "reason"))
            w.writerows(self.rows())
        return path

    def rows(self) -> list[list]:
        rows = [[seq, why] for seq, why in sorted(self.lost.items())]
        if self.unknown_after is not None:
            rows.append([f"after {self.unknown_after}", self.state.damages[-1].reason])
        return rows


def read_damaged(folder: str | Path) -> list[list[str]]:
    """The rows of folder/damaged.csv (none if there is no such file)."""
    path = Path(folder) / DAMAGED_CSV
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.reader(f))[1:]


def check_log(path: str | Path) -> LogDamage:
    """Read the whole log, every chunk checked, and name the pairs a damaged part cost."""
    state = ScanState()
    pair_records: dict[int, tuple[bool, int]] = {}  # number -> (dropped by the rig, log time)
    images: dict[str, dict[int, int]] = {s: {} for s in SIDES}  # side -> number -> log time
    image_topics = {topics.image_topic(s): s for s in SIDES}
    queue_drops: set[tuple[str, int]] = set()
    last_pair_chunk = -1
    result = LogDamage(Path(path), state)
    for rec in read_records(path, state):
        if isinstance(rec, Metadata):
            result.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            result.attachments[rec.name] = rec.data
        if not isinstance(rec, Message) or rec.channel_id not in state.channels:
            continue
        topic = state.channels[rec.channel_id].topic
        if topic == topics.SIM_TRUTH:
            result.sim_truth = rec.data
        elif topic in image_topics:
            images[image_topics[topic]][rec.sequence] = rec.log_time
        elif topic == topics.PAIR:
            pair_records[rec.sequence] = (bool(json_fields(rec.data).get("dropped")), rec.log_time)
            last_pair_chunk = state.chunks[-1][0] if state.chunks else -1
        elif topic == topics.FAULT:
            m = _QUEUE_DROP.search(str(json_fields(rec.data).get("reason", "")))
            if m and m.group(1) in image_topics:
                queue_drops.add((image_topics[m.group(1)], int(m.group(2))))
    damages = [d for d in state.damages if d.end > d.offset]
    if not damages:
        return result
    known_times = {seq: t for seq, (_, t) in pair_records.items()}
    for side in SIDES:
        for seq, t in images[side].items():
            known_times.setdefault(seq, t)
    # The pair records the damaged chunks' message indexes list, in time order, are the numbers missing
    # among the intact records, then those after the last intact one.
    pair_channels = {cid for cid, ch in state.channels.items() if ch.topic == topics.PAIR}
    lost_records = sorted((t, d.reason) for d in damages for cid in pair_channels for t in d.lost.get(cid, ()))
    last_record = max(pair_records, default=0)
    last_time = max((t for _, t in pair_records.values()), default=-1)
    after = sum(1 for t, _ in lost_records if t > last_time)
    unrecorded = [s for s in range(1, last_record + 1) if s not in pair_records]
    unrecorded += range(last_record + 1, last_record + after + 1)
    by_record = dict(zip(unrecorded, (why for _, why in lost_records))) if len(unrecorded) == len(lost_records) else {}
    last = max(max(known_times, default=0), last_record + after)
    for seq in range(1, last + 1):
        record = pair_records.get(seq)
        if record is not None and record[0]:
            continue  # the rig dropped it: not the damage's doing
        missing = [s for s in SIDES if seq not in images[s] and (s, seq) not in queue_drops]
        if record is None or missing:
            result.lost[seq] = by_record.get(seq) or _which(damages, known_times.get(seq) or
                                                            _between(known_times, seq)).reason
    if any(d.lost_messages is None and d.offset > last_pair_chunk for d in damages):
        result.unknown_after = last
    return result



def _between(times: dict[int, int], seq: int) -> int | None:
    """A time for a pair nothing of which is left: midway between its intact neighbours."""
    before = [times[s] for s in times if s < seq]
    after = [times[s] for s in times if s > seq]
    if before and after:
        return (max(before) + min(after)) // 2
    return max(before) if before else min(after) if after else None


def _which(damages: list[Damage], t: int | None) -> Damage:
    """The damaged part a pair at log time t most likely was in."""
    timed = [d for d in damages if d.start_ns is not None]
    if t is None or not timed:
        return damages[0]
    return min(timed, key=lambda d: 0 if d.start_ns <= t <= d.end_ns else min(abs(t - d.start_ns), abs(t - d.end_ns)))


def number_ranges(numbers: list[int]) -> str:
    """Sorted numbers as "1, 3-5, 9"."""
    out, i = [], 0
    while i < len(numbers):
        j = i
        while j + 1 < len(numbers) and numbers[j + 1] == numbers[j] + 1:
            j += 1
        out.append(str(numbers[i]) if i == j else f"{numbers[i]}-{numbers[j]}")
        i = j + 1
    return ", ".join(out)
