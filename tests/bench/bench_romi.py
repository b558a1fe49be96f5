"""The ROMI real scan end to end: its divergence angles and internodes against the hand measurements.

The scan (../shared/data/romi, or PHENORIG_SHARED_DATA/romi): 60 views of a flowering Arabidopsis from a
camera on a circle, with COLMAP camera poses, and measures.json (29 divergence angles and 29 internodes
between 30 successive organs along the main stem, measured by hand). The benchmark imports the scan
(`phenorig import --romi`), analyses the log (`phenorig analyze`, the multiview analysis's defaults) and
scores the organ sequence (analysis/multiview/score.py): the measured sequence aligned to the hand one by
the best shift of at most 3 organs, the angle MAE by circular difference, the internode MAE in mm, and the
number of angles found (the hand has 29). Beside it, the same figures on synthetic scenes of the ROMI
geometry (tests/multiview_scene.py, with pose and mask-edge noise), plain and with the real lower stem's
harder organs (hard=True), the kinds of scene the method was chosen on (on seeds 100 and up; these are 0-2).
Without the data folder the ROMI figures are not reported, and the benchmark says why.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_romi"
DATA = Path(os.environ.get("PHENORIG_SHARED_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
SIM_SEEDS = range(int(os.environ.get("PHENORIG_BENCH_ROMI_SIM_SEEDS", "3")))
SIM_NOISE = {"pose_noise": (0.05, 0.0005), "edge_noise_px": 0.5}  # deg, m, px (1 sigma)


def _sequence(traits_csv: Path) -> tuple[list[float], list[float]]:
    """(divergence angles deg, internodes mm) in stem order from an analysis's traits.csv."""
    with open(traits_csv, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["sample"].startswith("plant/organ_")]
    key = lambda r: int(r["sample"].rsplit("_", 1)[1])
    angles = [float(r["value"]) for r in sorted(rows, key=key) if r["trait"] == "divergence_angle"]
    internodes = [1000 * float(r["value"]) for r in sorted(rows, key=key) if r["trait"] == "internode_distance"]
    return angles, internodes


def romi() -> list[dict]:
    from analysis import importer, pipeline
    from analysis.multiview import score

    scan = DATA / "romi" / "real_plant"
    colmap = DATA / "romi" / "real_plant_colmap_camera_metadata"
    if not (scan / "images").is_dir() or not (scan / "measures.json").is_file():
        print(f"   bench_romi: no ROMI scan under {DATA / 'romi'}; ROMI figures skipped", file=sys.stderr)
        return []
    from analysis import romi as romi_scan

    with tempfile.TemporaryDirectory(dir=os.environ.get("PHENORIG_BENCH_DIR")) as d:
        calib, rows = romi_scan.read_scan(scan, colmap)
        box = romi_scan.read_workspace(scan)
        log = importer.import_rows(rows, calib, Path(d) / "romi.mcap", romi_scan.MULTIVIEW, "COLMAP",
                                   session_extra={"workspace_m": json.dumps(box)} if box else None)
        res = pipeline.analyze(log, Path(d) / "out", rrd=False)
        angles, internodes = _sequence(Path(d) / "out" / "traits.csv")
    truth_a, truth_d = score.read_measures(scan / "measures.json")
    s = score.score(angles, internodes, truth_a, truth_d)
    note = (f"ROMI real_plant, 60 views; {len(angles) + 1} organs found, {s['compared']} angles and internodes "
            f"compared at shift {s['shift']:+d}; angle sense {res.diagnostics.get('angle_sense')}; a constant guess "
            f"scores {s['constant_angle_mae_deg']:.1f} deg and {s['constant_internode_mae_mm']:.1f} mm; targets "
            f"<= 15 deg, <= 3 mm, 29 +- 3 angles")
    return [{"name": "romi_angle_mae_deg", "value": s["angle_mae_deg"], "unit": "deg", "command": CMD, "note": note},
            {"name": "romi_internode_mae_mm", "value": s["internode_mae_mm"], "unit": "mm", "command": CMD,
             "note": note},
            {"name": "romi_angles_found", "value": float(s["angles_found"]), "unit": "count", "command": CMD,
             "note": note}]


def simulated(hard: bool = False) -> list[dict]:
    from analysis.multiview import score
    from analysis.multiview.analyze import measure
    from analysis.multiview.settings import MultiviewSettings
    from tests.multiview_scene import make_scene

    a, d, found = [], [], []
    for seed in SIM_SEEDS:
        scene = make_scene(seed, fruits=30, hard=hard, **SIM_NOISE)
        rows, _ = measure(scene.views, scene.box, MultiviewSettings(turntable_traits=False))
        angles = [r.value for r in rows if r.trait == "divergence_angle"]
        internodes = [1000 * r.value for r in rows if r.trait == "internode_distance"]
        s = score.score(angles, internodes, scene.angles_deg, 1000 * scene.internodes_m)
        a.append(s["angle_mae_deg"])
        d.append(s["internode_mae_mm"])
        found.append(len(angles))
    what = ("the real lower stem's harder organs: the lowest four within 1-5 mm, a fifth of the fruits hanging or "
            "lying along the stem, bowed fruits, long pedicels partly in the masks, a cauline leaf at each of the "
            "lowest three nodes; " if hard else "")
    note = (f"synthetic ROMI-geometry scenes (tests/multiview_scene.py{', hard=True' if hard else ''}), seeds "
            f"{list(SIM_SEEDS)}, 30 fruits on stalks the masks lose, internodes 2-40 mm, {what}pose noise "
            f"{SIM_NOISE['pose_noise'][0]} deg / {1000 * SIM_NOISE['pose_noise'][1]:g} mm, edge noise "
            f"{SIM_NOISE['edge_noise_px']} px; angles found {found} of 29; scored as the ROMI scan")
    prefix = "multiview_sim_hard" if hard else "multiview_sim"
    return [{"name": f"{prefix}_angle_mae_deg", "value": float(np.mean(a)), "unit": "deg", "command": CMD,
             "note": note},
            {"name": f"{prefix}_internode_mae_mm", "value": float(np.mean(d)), "unit": "mm", "command": CMD,
             "note": note}]


def run() -> list[dict]:
    return romi() + simulated() + simulated(hard=True)
