"""Sustained capture through the whole acquisition path at 42 pairs/s (3x paper 002's 14).

The real path runs: the trigger controller twin free-runs at 42 Hz over its
pty, both simulated 1280x1024 cameras are exposed on each edge and deliver
their raw BayerRG8 frames, the engine pairs them by trigger id, and the
recorder writes them to MCAP. Only rendering is replaced, by renders made
beforehand (the renderer is not under test). Figures: pairs per second
recorded, drops, MB/s written and its ratio to the disk's raw speed measured
in the same run, CPU per core.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from tests.bench.bench_recorder import MB, cpu_percent, cpu_times, disk_raw_write_mb_per_s

RATE_HZ = 42.0
SECONDS = float(os.environ.get("PHENORIG_BENCH_CAPTURE_S", 60))
CMD = ".venv/bin/python -m tests.bench --only bench_engine"


def capture_through_engine(directory: Path, seconds: float = SECONDS, pixel_format: str = "BayerRG8") -> dict:
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan
    from hil_sim.render import ReplayRenderer

    cfg = config.load(config.builtin("sim")).with_values(
        cameras={"pixel_format": pixel_format}, sim={"record_pixel_truth": False},
        plan={"mode": "free_run", "rate_hz": RATE_HZ, "duration_s": seconds},
        recorder={"max_file_mb": 1024.0})
    with Rig(cfg) as rig:
        world = rig.sim.world
        renders = [world.renderer.render(a, exposure_s=3e-4, noise_seed=i) for i, a in enumerate((0.0, 0.8))]
        world.renderer = ReplayRenderer(renders, rig.sim.optics)

        def drop_closed_files(pair, record):  # keep a minute of frames from filling the disk
            for p in sorted(directory.glob("cap-*.mcap"))[:-1]:
                p.unlink(missing_ok=True)

        engines = []
        cpu0, t0 = cpu_times(), time.monotonic()
        summary = run_scan(rig, directory / "cap.mcap", on_pair=drop_closed_files, on_engine=engines.append)
        elapsed = time.monotonic() - t0
        cpu = cpu_percent(cpu0, cpu_times())
    written = engines[0].rec.state()["bytes_written"]
    return {"pairs_per_s": summary.pairs / seconds, "pairs": summary.pairs, "drops": summary.drops,
            "mb_per_s": written / MB / elapsed, "cpu": cpu, "elapsed": elapsed, "status": summary.status}


def run() -> list[dict]:
    with tempfile.TemporaryDirectory(dir=os.environ.get("PHENORIG_BENCH_DIR")) as d:
        raw = disk_raw_write_mb_per_s(d)
        r = capture_through_engine(Path(d))
    fig = lambda name, value, unit: {"name": name, "value": float(value), "unit": unit, "command": CMD}  # noqa: E731
    return [
        fig("disk_raw_write_mb_per_s", raw, "MB/s"),
        fig("capture_sustained_pairs_per_s", r["pairs_per_s"], "pairs/s"),
        fig("capture_drops", r["drops"], "pairs"),
        fig("capture_duplicate_or_late_frames", r["status"].get("duplicates", 0) + r["status"].get("late", 0), "frames"),
        fig("capture_write_mb_per_s", r["mb_per_s"], "MB/s"),
        fig("capture_write_over_disk_raw_ratio", r["mb_per_s"] / raw, "1"),
        *[fig(f"capture_cpu{i}_percent", c, "%") for i, c in enumerate(r["cpu"])],
    ]
