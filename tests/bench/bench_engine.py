"""Sustained capture through the whole acquisition path at 42 pairs/s (3x paper 002's 14), and the
highest rate it sustains.

The real path runs: the trigger controller twin free-runs at the offered rate over its pty, both
simulated 1280x1024 cameras are exposed on each edge and deliver their raw BayerRG8 frames, the
engine pairs them by trigger id, and the recorder writes them to MCAP. Only rendering is replaced,
by renders made beforehand (the renderer is not under test). Figures: pairs per second recorded,
drops, MB/s written and its ratio to the disk's raw speed measured in the same run, CPU per core,
and the load average of the machine (shared machines skew every figure here).

capture_max_sustained_pairs_per_s: rates are asked of the controller upwards for PROBE_S each;
the highest that recorded every pair offered with no drop is then run for the full SECONDS, and
if that run drops, the next lower one. The figure is the rate offered in the first full run with
zero drops: the triggers the controller twin fired per second, which falls short of the rate asked
when the twin (a Python thread in the same process, unlike the controller's hardware timer) is
starved of CPU and sleeps through slots (`capture_max_rate_slots_skipped`).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from tests.bench.bench_recorder import MB, cpu_percent, cpu_times, disk_raw_write_mb_per_s

RATE_HZ = 42.0
SECONDS = float(os.environ.get("PHENORIG_BENCH_CAPTURE_S", 60))
PROBE_S = min(SECONDS, 12.0)
PROBE_RATES_HZ = (42.0, 60.0, 75.0, 90.0, 100.0, 110.0, 120.0, 135.0, 150.0)
CMD = ".venv/bin/python -m tests.bench --only bench_engine"


def capture_through_engine(directory: Path, seconds: float = SECONDS, pixel_format: str = "BayerRG8",
                           rate_hz: float = RATE_HZ, compression: str | None = None) -> dict:
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan
    from hil_sim.render import ReplayRenderer

    cfg = config.load(config.builtin("sim")).with_values(
        cameras={"pixel_format": pixel_format}, sim={"record_pixel_truth": False},
        plan={"mode": "free_run", "rate_hz": rate_hz, "duration_s": seconds},
        recorder={"max_file_mb": 1024.0, **({"compression": compression} if compression else {})})
    with Rig(cfg) as rig:
        world = rig.sim.world
        renders = [world.renderer.render(a, exposure_s=3e-4, noise_seed=i) for i, a in enumerate((0.0, 0.8))]
        world.renderer = ReplayRenderer(renders, rig.sim.optics)

        def drop_closed_files(pair, record):  # keep a minute of frames from filling the disk
            for p in sorted(directory.glob("cap-*.mcap"))[:-1]:
                p.unlink(missing_ok=True)

        engines = []
        overruns0 = rig.sim.trigger.logic.overruns
        cpu0, t0 = cpu_times(), time.monotonic()
        summary = run_scan(rig, directory / "cap.mcap", on_pair=drop_closed_files, on_engine=engines.append)
        elapsed = time.monotonic() - t0
        cpu = cpu_percent(cpu0, cpu_times())
        skipped = rig.sim.trigger.logic.overruns - overruns0  # free-run slots the controller twin slept through
    state = engines[0].rec.state()
    late = summary.status.get("duplicates", 0) + summary.status.get("late", 0)
    fired = summary.status.get("engine_events", 0)
    # zero drops: every trigger fired is a recorded pair with both images (the last one may fire as
    # the stream stops)
    clean = summary.drops == 0 and state["dropped"] == 0 and late == 0 and summary.pairs >= fired - 1
    return {"pairs_per_s": summary.pairs / seconds, "offered_per_s": fired / seconds, "pairs": summary.pairs,
            "drops": summary.drops, "fired": fired, "skipped": skipped, "image_drops": state["dropped"], "late": late,
            "clean": clean, "rate_hz": rate_hz, "mb_per_s": state["bytes_written"] / MB / elapsed, "cpu": cpu,
            "elapsed": elapsed, "status": summary.status}


def _line(what: str, rate: float, seconds: float, r: dict) -> str:
    return (f"   {what} {rate:g} pairs/s for {seconds:g} s: {r['fired']} fired ({r['skipped']} slots skipped), "
            f"{r['pairs']} pairs, {r['drops']} drops, {r['image_drops']} images dropped, load {os.getloadavg()[0]:.1f}")


def max_sustained(directory: Path, log=print) -> dict | None:
    """The full-length run at the highest rate asked that recorded every pair offered (None: none did)."""
    probes = []
    for rate in PROBE_RATES_HZ:
        r = capture_through_engine(directory, PROBE_S, rate_hz=rate)
        probes.append(r)
        log(_line("probe", rate, PROBE_S, r))
        if not r["clean"]:
            break
    passed = [r["rate_hz"] for r in probes if r["clean"]]
    for rate in sorted(passed, reverse=True)[:3]:
        r = capture_through_engine(directory, SECONDS, rate_hz=rate)
        log(_line("full", rate, SECONDS, r))
        if r["clean"]:
            return r
    return None


def run() -> list[dict]:
    with tempfile.TemporaryDirectory(dir=os.environ.get("PHENORIG_BENCH_DIR")) as d:
        load0 = os.getloadavg()[0]
        raw = disk_raw_write_mb_per_s(d)
        r = capture_through_engine(Path(d))
        none = {"offered_per_s": 0.0, "rate_hz": 0.0, "skipped": 0, "mb_per_s": 0.0}
        best = max_sustained(Path(d)) or none
        load1 = os.getloadavg()[0]
    fig = lambda name, value, unit: {"name": name, "value": float(value), "unit": unit, "command": CMD}  # noqa: E731
    return [
        fig("capture_max_sustained_pairs_per_s", best["offered_per_s"], "pairs/s"),
        fig("capture_max_rate_asked_pairs_per_s", best["rate_hz"], "pairs/s"),
        fig("capture_max_rate_slots_skipped", best["skipped"], "triggers"),
        fig("capture_max_rate_write_mb_per_s", best["mb_per_s"], "MB/s"),
        fig("capture_load_average_at_start", load0, "1"),
        fig("capture_load_average_at_end", load1, "1"),
        fig("disk_raw_write_mb_per_s", raw, "MB/s"),
        fig("capture_sustained_pairs_per_s", r["pairs_per_s"], "pairs/s"),
        fig("capture_drops", r["drops"], "pairs"),
        fig("capture_duplicate_or_late_frames", r["status"].get("duplicates", 0) + r["status"].get("late", 0), "frames"),
        fig("capture_write_mb_per_s", r["mb_per_s"], "MB/s"),
        fig("capture_write_over_disk_raw_ratio", r["mb_per_s"] / raw, "1"),
        *[fig(f"capture_cpu{i}_percent", c, "%") for i, c in enumerate(r["cpu"])],
    ]
