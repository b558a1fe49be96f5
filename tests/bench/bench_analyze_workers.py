"""`phenorig analyze` of a canopy, a row, a seedling and a turntable log: seconds per pair with 1 and 2 workers.

The logs are the simulator's own scans (`device/configs/sim-canopy.toml`, 8 pairs at 1280x1024;
`sim-field.toml`, its 12-pair pass at 1280x1024, keypoints from the learned detector; `sim-seedling.toml`,
4 pairs at its 2452x2056; `sim.toml`, 8 turntable views at 1280x1024), each analysed as the command line
does it (`python -m host.cli analyze LOG --out DIR --no-rrd --workers N`), wall clock from start to the
written tables, so the pool's start-up (spawned processes, each loading its models) is included.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

CMD = ".venv/bin/python -m tests.bench --only bench_analyze_workers"
REPO = Path(__file__).resolve().parents[2]
LOGS = {"canopy": ("sim-canopy", 8), "row": ("sim-field", 12), "seedling": ("sim-seedling", 4),
        "turntable": ("sim", 8)}


def scan(config_name: str, pairs: int, out: Path) -> None:
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    cfg = config.load(config.builtin(config_name))
    plan = {"views": pairs} if cfg["plan"]["mode"] == "turntable" else {"pairs": pairs}
    cfg = cfg.with_values(plan=plan, sim={"record_pixel_truth": False})  # the analysis reads no truth
    with Rig(cfg) as rig:
        run_scan(rig, out)


def timed_analyze(log: Path, out: Path, workers: int) -> float:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "host.cli", "analyze", str(log), "--out", str(out), "--no-rrd",
                           "--workers", str(workers)], cwd=REPO, capture_output=True, text=True)
    elapsed = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"analyze failed: {proc.stderr.strip()[-500:]}")
    return elapsed


def table_difference(a: Path, b: Path) -> str:
    """'identical', or the largest relative difference of the values (OpenCV's float32 reductions depend on
    its thread count, one per worker against all cores in one process), or what differs in the rows."""
    import csv

    if a.read_text() == b.read_text():
        return "identical"
    ra, rb = (list(csv.DictReader(p.read_text().splitlines())) for p in (a, b))
    if [(r["sample"], r["trait"]) for r in ra] != [(r["sample"], r["trait"]) for r in rb]:
        return "DIFFERENT rows"
    rel = max(abs(float(x["value"]) - float(y["value"])) / max(abs(float(x["value"])), 1e-12) for x, y in zip(ra, rb))
    return f"same rows, values within {rel:.1e} relative"


def run() -> list[dict]:
    figs = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for kind, (config_name, pairs) in LOGS.items():
            log = d / f"{kind}.mcap"
            scan(config_name, pairs, log)
            seconds = {w: timed_analyze(log, d / f"{kind}-{w}", w) for w in (1, 2)}
            note = f"{pairs} pairs, {config_name}.toml; traits.csv of 1 and 2 workers: " + table_difference(
                d / f"{kind}-1" / "traits.csv", d / f"{kind}-2" / "traits.csv")
            for w, s in seconds.items():
                figs.append({"name": f"analyze_{kind}_{w}_worker{'s' if w > 1 else ''}_s_per_pair",
                             "value": s / pairs, "unit": "s per pair (start-up included)", "command": CMD,
                             "note": note})
            figs.append({"name": f"analyze_{kind}_speedup_2_workers", "value": seconds[1] / seconds[2], "unit": "x",
                         "command": CMD, "note": note})
    return figs
