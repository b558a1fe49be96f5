"""The shipped simulated configurations as a user runs them: `phenorig scan --config device/configs/<name>.toml`
with fresh scene seeds, then `phenorig analyze`, scored against the truth the log carries.

The per-kind benchmarks render their own scenes under conditions drawn per seed; this one scores what a user
gets from the configurations in device/configs/ (only the seed changed), so the two can be compared. The seeds
(PHENORIG_BENCH_SHIPPED_SEEDS, default 7001,7002,7003) were not used to choose any method or setting.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_shipped"
# configuration -> (the kind it records, its headline traits: angles scored as MAE, the rest as MAPE)
CONFIGS = {"sim-canopy": ("canopy", ("leaf_area", "lai", "mean_tilt_angle", "plant_height")),
           "sim-seedling": ("seedling", ("leaf_area", "plant_height"))}


def seeds() -> list[int]:
    return [int(s) for s in os.environ.get("PHENORIG_BENCH_SHIPPED_SEEDS", "7001,7002,7003").split(",")]


def scan_and_analyze(name: str, seed: int, out: Path):
    from analysis.pipeline import analyze
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    cfg = config.load(config.builtin(name)).with_values(sim={"seed": seed})
    with Rig(cfg) as rig:
        run_scan(rig, out / "scan.mcap")
    return analyze(out / "scan.mcap", out / "analysis", rrd=False)


def run() -> list[dict]:
    figs = []
    used = seeds()
    for name, (kind, scored) in CONFIGS.items():
        note = f"device/configs/{name}.toml as shipped, seeds {', '.join(map(str, used))}"
        errs: dict[str, list] = {}
        for seed in used:
            with tempfile.TemporaryDirectory() as d:
                result = scan_and_analyze(name, seed, Path(d))
            for r in result.truth_rows:
                errs.setdefault(r["trait"], []).append((r["measured"], r["truth"]))
        for trait in scored:
            if trait not in errs:
                continue
            m, t = np.array(errs[trait]).T
            fig = {"command": CMD, "note": f"{note}; {len(m)} samples"}
            if "angle" in trait:
                figs.append({**fig, "name": f"shipped_{kind}_{trait}_mae_deg", "value": float(np.mean(np.abs(m - t))),
                             "unit": "deg"})
                continue
            ok = np.abs(t) > 0
            figs.append({**fig, "name": f"shipped_{kind}_{trait}_mape", "unit": "%",
                         "value": float(100 * np.mean(np.abs(m[ok] - t[ok]) / np.abs(t[ok])))})
            figs.append({**fig, "name": f"shipped_{kind}_{trait}_bias_pct", "unit": "%",
                         "value": float(100 * np.mean((m[ok] - t[ok]) / np.abs(t[ok])))})
    return figs
