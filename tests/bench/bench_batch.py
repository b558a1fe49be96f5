"""`phenorig batch` throughput: logs per minute with 1 and 2 local workers and on a 2-worker Dask LocalCluster.

Eight logs (copies of two simulated 2-view 640x512 turntable scans), each
batch run as the command line does it (`python -m host.cli batch`, fresh
output folder), wall clock from start to the written tables and plots, so the
pool's start-up is included.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LOGS = 8
CMD = ".venv/bin/python -m tests.bench --only bench_batch"
REPO = Path(__file__).resolve().parents[2]


def make_logs(folder: Path) -> list[Path]:
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    scans = []
    for seed in (0, 1):
        cfg = config.load(config.builtin("sim")).with_values(
            sim={"seed": seed, "width": 640, "height": 512, "record_pixel_truth": False},
            plan={"views": 2, "step_deg": 180.0}, turntable={"max_rate_deg_s": 1440.0, "accel_deg_s2": 14400.0})
        with Rig(cfg) as rig:
            run_scan(rig, folder / f"scan{seed}.mcap")
        scans.append(folder / f"scan{seed}.mcap")
    logs = []
    for i in range(LOGS):
        dst = folder / "logs" / f"plot{i:02d}" / "scan.mcap"
        dst.parent.mkdir(parents=True)
        shutil.copy(scans[i % len(scans)], dst)
        logs.append(dst)
    return logs


def timed_batch(logs_dir: Path, out: Path, *extra: str) -> float:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "host.cli", "batch", str(logs_dir), "--out", str(out), *extra],
                          cwd=REPO, capture_output=True, text=True)
    elapsed = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"batch failed: {proc.stderr.strip()[-500:]}")
    return elapsed


def run() -> list[dict]:
    figs = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        make_logs(d)
        for workers in (1, 2):
            s = timed_batch(d / "logs", d / f"out{workers}", "--workers", str(workers))
            figs.append({"name": f"batch_{workers}_worker{'s' if workers > 1 else ''}_logs_per_min",
                         "value": 60 * LOGS / s, "unit": "logs/min",
                         "command": f"{CMD}  ({LOGS} logs of 2 views 640x512, phenorig batch --workers {workers})"})
        try:
            from distributed import LocalCluster
        except ImportError:
            return figs
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=40) as cluster:
            s = timed_batch(d / "logs", d / "out-dask", "--scheduler", cluster.scheduler_address)
        figs.append({"name": "batch_dask_2_workers_logs_per_min", "value": 60 * LOGS / s, "unit": "logs/min",
                     "command": f"{CMD}  ({LOGS} logs, phenorig batch --scheduler on a 2-worker LocalCluster)"})
    return figs
