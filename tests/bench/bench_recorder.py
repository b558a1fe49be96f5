"""Recorder throughput: two 1280x1024 cameras at 42 pairs/s through the queue, RGB and Bayer; the disk's raw
speed in the same run; CPU per core; and how many pairs a kill -9 costs after `phenorig recover`.

Frames are pre-rendered once (rendering is far slower than logging) and logged again and again.
PHENORIG_BENCH_SECONDS shortens the 60 s capture runs for a quick look.
"""

from __future__ import annotations

import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

RATE_HZ = 42.0
SECONDS = float(os.environ.get("PHENORIG_BENCH_SECONDS", "60"))
CMD = "make bench  (or: .venv/bin/python -m tests.bench --only bench_recorder)"
MB = 1e6


def fig(name: str, value: float, unit: str, command: str = CMD) -> dict:
    return {"name": name, "value": float(value), "unit": unit, "command": command}


def cpu_times() -> list[tuple[int, int]]:
    """(busy, total) jiffies per core from /proc/stat."""
    out = []
    for line in Path("/proc/stat").read_text().splitlines():
        if line.startswith("cpu") and line[3].isdigit():
            v = [int(x) for x in line.split()[1:]]
            idle = v[3] + v[4]
            out.append((sum(v) - idle, sum(v)))
    return out


def cpu_percent(before, after) -> list[float]:
    return [100.0 * (b1 - b0) / max(1, t1 - t0) for (b0, t0), (b1, t1) in zip(before, after)]


def render_pairs(n: int = 2) -> list[tuple[np.ndarray, np.ndarray]]:
    from hil_sim.optics import SimStereoRig
    from hil_sim.render import StereoRenderer
    from hil_sim.scene import PlantScene

    r = StereoRenderer(PlantScene.generate(0), SimStereoRig.default())
    pairs = []
    for i in range(n):
        p = r.render(np.radians(90 * i), exposure_s=3e-4, noise_seed=i)
        pairs.append((p.left.image, p.right.image))
    return pairs


def disk_raw_write_mb_per_s(directory: str, total: int = 1 << 30) -> float:
    """Sequential os.write of 8 MB blocks and one fsync: what the disk takes without the recorder."""
    buf = os.urandom(8 << 20)
    path = os.path.join(directory, "raw.bin")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        t0 = time.perf_counter()
        n = 0
        while n < total:
            n += os.write(fd, buf)
        os.fsync(fd)
        dt = time.perf_counter() - t0
    finally:
        os.close(fd)
        os.unlink(path)
    return n / dt / MB


def _delete(paths) -> None:
    for p in paths:
        p.unlink(missing_ok=True)


def capture(frames, encoding: str | None, directory: str, seconds: float = SECONDS) -> dict:
    """Log pairs at RATE_HZ on an absolute schedule for `seconds`; closed rotated files are deleted
    as we go so a minute of 330 MB/s fits on the disk."""
    from device.acquisition.recorder import McapRecorder
    from protocol import images, topics

    if encoding:
        frames = [(images.bayer_mosaic(l), images.bayer_mosaic(r)) for l, r in frames]
    rec = McapRecorder(Path(directory) / f"cap-{encoding or 'rgb'}.mcap", max_file_bytes=1 << 30)
    cpu0, t0 = cpu_times(), time.monotonic()
    late = 0
    sent = 0
    wait = threading.Event()
    while True:
        due = t0 + sent / RATE_HZ
        now = time.monotonic()
        if due >= t0 + seconds:
            break
        if due > now:
            wait.wait(due - now)
        elif now - due > 1.0 / RATE_HZ:
            late += 1  # the capture side itself could not keep the schedule
        sent += 1
        left, right = frames[sent % len(frames)]
        stamp = time.monotonic_ns()
        rec.write_image("left", left, stamp, sequence=sent, encoding=encoding)
        rec.write_image("right", right, stamp, sequence=sent, encoding=encoding)
        rec.write_json(topics.PAIR, {"trigger_id": sent, "dropped": False}, sequence=sent)
        if sent % 42 == 0:  # deleting a 1 GB file can take a while: off the trigger schedule's thread
            threading.Thread(target=_delete, args=(rec.paths[:-1],), daemon=True).start()
    capture_s = time.monotonic() - t0  # the trigger schedule: seconds of pairs offered
    rec.close()
    elapsed = time.monotonic() - t0
    drain_s = elapsed - capture_s  # how long the queue took to reach the disk after the last trigger
    cpu = cpu_percent(cpu0, cpu_times())
    state = rec.state()
    _delete(rec.paths)
    image_drops = sum(rec.dropped.values())
    written_pairs = min(rec.counts.get(topics.image_topic("left"), 0), rec.counts.get(topics.image_topic("right"), 0))
    # Sustained = pairs written per second of capture, provided the queue drained promptly (drain_s
    # is reported beside it); MB/s counts the drain too, so it is the disk's real pace.
    return {"sent": sent, "elapsed": capture_s, "pairs_per_s": written_pairs / capture_s, "drops": image_drops,
            "mb_per_s": state["bytes_written"] / elapsed / MB, "cpu": cpu, "late": late, "drain_s": drain_s}


def kill9_pairs_lost(directory: str) -> tuple[int, int]:
    """(pairs older than 1 s at the kill that recover did not bring back, pairs older than 1 s)."""
    from analysis.logread import LogReader
    from device import logtools
    from tests.test_recorder import read_pairs, start_child

    path = Path(directory) / "killed.mcap"
    proc = start_child(path, "plain")
    try:
        reported = read_pairs(proc, 150)
        killed_at = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(60)
    finally:
        proc.kill()
    logtools.recover(path, Path(directory) / "rescued.mcap")
    kept = {p.sequence for p in LogReader(Path(directory) / "rescued.mcap").pairs()}
    older = [s for s, t in reported if t < killed_at - 1_000_000_000]
    return sum(1 for s in older if s not in kept), len(older)


def run() -> list[dict]:
    figs: list[dict] = []
    frames = render_pairs(2)
    with tempfile.TemporaryDirectory(dir=os.environ.get("PHENORIG_BENCH_DIR")) as d:
        raw = disk_raw_write_mb_per_s(d)
        figs.append(fig("recorder_disk_raw_write_mb_per_s", raw, "MB/s"))  # the capture_* names: bench_engine.py
        for encoding, label in ((None, "rgb8"), ("bayer_rggb8", "bayer")):
            r = capture(frames, encoding, d)
            figs += [
                fig(f"capture_{label}_offered_pairs_per_s", r["sent"] / r["elapsed"], "pairs/s"),
                fig(f"capture_{label}_sustained_pairs_per_s", r["pairs_per_s"], "pairs/s"),
                fig(f"capture_{label}_drops", r["drops"], "images"),
                fig(f"capture_{label}_late_triggers", r["late"], "pairs"),
                fig(f"capture_{label}_write_mb_per_s", r["mb_per_s"], "MB/s"),
                fig(f"capture_{label}_write_over_disk_raw_ratio", r["mb_per_s"] / raw, "1"),
                fig(f"capture_{label}_seconds", r["elapsed"], "s"),
                fig(f"capture_{label}_queue_drain_s", r["drain_s"], "s"),
            ]
            figs += [fig(f"capture_{label}_cpu{i}_percent", c, "%") for i, c in enumerate(r["cpu"])]
        lost, older = kill9_pairs_lost(d)
        figs.append(fig("recover_pairs_lost_older_than_1s", lost, "pairs"))
        figs.append(fig("recover_pairs_older_than_1s_checked", older, "pairs"))
    return figs
