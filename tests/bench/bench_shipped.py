"""The shipped simulated configurations as a user runs them: `phenorig scan --config device/configs/<name>.toml`
with fresh scene seeds, then `phenorig analyze`, scored against the truth the log carries.

The per-kind benchmarks render their own scenes under conditions drawn per seed; this one scores what a user
gets from the configurations in device/configs/ (only the seed changed), so the two can be compared. The seeds
(PHENORIG_BENCH_SHIPPED_SEEDS, default 7001,7002,7003) were not used to choose any method or setting. The same
configurations with ``[sim] look = "second"`` (hil_sim/looks.py; the canopy under the look's own low sun) on seeds
7101..7103 give the ``*_second_look`` figures.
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
SECOND_LOOK_SEEDS = (7101, 7102, 7103)  # the same configurations in the second look: never looked at to choose anything


def seeds() -> list[int]:
    return [int(s) for s in os.environ.get("PHENORIG_BENCH_SHIPPED_SEEDS", "7001,7002,7003").split(",")]


def scan_and_analyze(name: str, seed: int, out: Path, look: str = "main"):
    from analysis.pipeline import analyze
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    sim = {"seed": seed, **({"look": look} if look != "main" else {})}
    cfg = config.load(config.builtin(name)).with_values(sim=sim)
    with Rig(cfg) as rig:
        run_scan(rig, out / "scan.mcap")
    return analyze(out / "scan.mcap", out / "analysis", rrd=False)


def run() -> list[dict]:
    return figures(seeds()) + figures(SECOND_LOOK_SEEDS, "second")


def figures(used, look: str = "main") -> list[dict]:
    figs = []
    suffix = "" if look == "main" else f"_{look}_look"
    from analysis.logread import LogError

    for name, (kind, scored) in CONFIGS.items():
        note = f"device/configs/{name}.toml as shipped, seeds {', '.join(map(str, used))}"
        if suffix:
            note += f", [sim] look = \"{look}\" (hil_sim/looks.py)"
        errs: dict[str, list] = {}
        unmeasured = 0  # logs the analysis could measure no pair of (it says why, and stops)
        for seed in used:
            with tempfile.TemporaryDirectory() as d:
                try:
                    result = scan_and_analyze(name, seed, Path(d), look)
                except LogError as e:
                    print(f"   {name} seed {seed}: {e}", flush=True)
                    unmeasured += 1
                    continue
            for r in result.truth_rows:
                errs.setdefault(r["trait"], []).append((r["measured"], r["truth"]))
        if unmeasured or suffix:
            figs.append({"command": CMD, "note": note, "name": f"shipped_{kind}_logs_not_measured{suffix}",
                         "unit": f"of {len(used)} logs", "value": float(unmeasured)})
        for trait in scored:
            if trait not in errs:
                continue
            m, t = np.array(errs[trait]).T
            fig = {"command": CMD, "note": f"{note}; {len(m)} samples"}
            if "angle" in trait:
                figs.append({**fig, "name": f"shipped_{kind}_{trait}_mae_deg{suffix}", "unit": "deg",
                             "value": float(np.mean(np.abs(m - t)))})
                continue
            ok = np.abs(t) > 0
            figs.append({**fig, "name": f"shipped_{kind}_{trait}_mape{suffix}", "unit": "%",
                         "value": float(100 * np.mean(np.abs(m[ok] - t[ok]) / np.abs(t[ok])))})
            figs.append({**fig, "name": f"shipped_{kind}_{trait}_bias_pct{suffix}", "unit": "%",
                         "value": float(100 * np.mean((m[ok] - t[ok]) / np.abs(t[ok])))})
    return figs
