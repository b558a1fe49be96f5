"""The demo's accuracy on several scene seeds, the time of each analysis step per pair, and render speed."""

from __future__ import annotations

import tempfile
import time

import numpy as np

SEEDS = (0, 1, 2)
CMD = "make bench  (or: .venv/bin/python -m tests.bench --only bench_demo)"


def run() -> list[dict]:
    from host.demo import run_demo

    figs: list[dict] = []
    errors: dict[str, list[float]] = {}
    steps: dict[str, list[float]] = {}
    for seed in SEEDS:
        with tempfile.TemporaryDirectory() as d:
            t0 = time.monotonic()
            scan, result = run_demo(d, seed=seed, rrd=(seed == 0), echo=lambda *a: None)
            elapsed = time.monotonic() - t0
        if seed == 0:
            figs.append(fig("demo_seconds", elapsed, "s", "phenorig demo --out demo-out (scan + analysis)"))
        for r in result.truth_rows:
            if r.get("sample", "plant") != "plant":
                continue  # per-leaf rows: bench_turntable
            diff = r["measured"] - r["truth"]
            err = diff if r["trait"] == "mean_tilt_angle" else 100 * diff / r["truth"]  # signed
            errors.setdefault(r["trait"], []).append(err)
            unit = "deg" if r["trait"] == "mean_tilt_angle" else "%"
            figs.append(fig(f"demo_seed{seed}_{r['trait']}_error", err, unit,
                            f"phenorig demo --seed {seed}"))
        for k, v in result.timings.items():
            steps.setdefault(k, []).extend(v)
    for trait, errs in errors.items():
        if trait == "mean_tilt_angle":
            figs.append(fig("demo_mean_tilt_angle_mae", float(np.mean(np.abs(errs))), "deg", CMD))
        else:
            figs.append(fig(f"demo_{trait}_mape", float(np.mean(np.abs(errs))), "%", CMD))
    for k, v in steps.items():
        per_pair = k not in ("merge_filter", "traits")
        figs.append(fig(f"analysis_{k}_s_per_{'pair' if per_pair else 'scan'}", float(np.median(v)), "s", CMD))
    figs.append(render_speed())
    return figs


def render_speed() -> dict:
    from hil_sim.optics import SimStereoRig
    from hil_sim.render import StereoRenderer
    from hil_sim.scene import PlantScene

    r = StereoRenderer(PlantScene.generate(0), SimStereoRig.default())
    r.render(0.0, exposure_s=0.0003)  # warm the caches
    times = []
    for i in range(5):
        t0 = time.perf_counter()
        r.render(np.radians(45 * i), exposure_s=0.0003, noise_seed=i)
        times.append(time.perf_counter() - t0)
    return fig("render_1280x1024_s_per_pair", float(np.median(times)), "s", CMD)


def fig(name: str, value: float, unit: str, command: str) -> dict:
    return {"name": name, "value": float(value), "unit": unit, "command": command}
