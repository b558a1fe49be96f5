"""The canopy's traits under a mild change of appearance: the same plots, geometry and truth, another camera look.

Five canopy plots of bench_canopy's conditions (seeds 500..504: never scored by bench_canopy, never trained
on) are analysed twice: as rendered, and through hil_sim.appearance.MILD (white balance R x1.12 / B x0.88,
tone curve gamma 1.25, 0.8 px blur, 3 DN noise, the right camera 6 % brighter). Reported per look: the leaf
area and plant height MAPE and the mean tilt angle MAE against the simulator's truth, and the change the
look alone causes (mean |look - rendered| of the leaf area, relative). A segmenter whose colour model is
fitted to one white balance shows it here.
"""

from __future__ import annotations

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_canopy_look"
SEEDS = range(500, 505)


def measure(seeds=SEEDS, svm=None, three=None, look=None, verbose: bool = True) -> list[dict]:
    """Per seed: truth and the traits as rendered and under ``look`` (default MILD)."""
    from analysis.canopy.pair import CanopyPairAnalyzer
    from analysis.stereo import Rectifier
    from hil_sim import appearance
    from tests.bench.bench_canopy import SIZE, plot, render_pair

    look = appearance.MILD if look is None else look
    rows = []
    for seed in seeds:
        scene, rig, c = plot(seed, SIZE)
        truth = scene.truth()
        out = render_pair(scene, rig, c["white_dn"], seed)
        analyzer = CanopyPairAnalyzer(Rectifier.from_calibration(rig.calibration), svm=svm, three=three)
        left, right, _ = appearance.photometric(out.left.image, out.right.image, np.random.default_rng(seed), look)
        row = {"seed": seed, "truth": {k: truth[k] for k in ("leaf_area", "mean_tilt_angle", "plant_height")}}
        for name, (lt, rt) in (("rendered", (out.left.image, out.right.image)), ("look", (left, right))):
            tr = analyzer.analyze(lt, rt)["traits"]
            row[name] = {k: tr[k][0] for k in row["truth"]}
        rows.append(row)
        if verbose:
            t = row["truth"]
            print(f"   seed {seed}: leaf area {row['rendered']['leaf_area']:.3f} / look {row['look']['leaf_area']:.3f}"
                  f" / truth {t['leaf_area']:.3f}, tilt {row['rendered']['mean_tilt_angle']:.1f} / "
                  f"{row['look']['mean_tilt_angle']:.1f} / {t['mean_tilt_angle']:.1f}", flush=True)
    return rows


def summary(rows) -> dict:
    out = {}
    for name in ("rendered", "look"):
        la = [abs(r[name]["leaf_area"] - r["truth"]["leaf_area"]) / r["truth"]["leaf_area"] for r in rows]
        ph = [abs(r[name]["plant_height"] - r["truth"]["plant_height"]) / r["truth"]["plant_height"] for r in rows]
        out[f"{name}_leaf_area_mape"] = 100 * float(np.mean(la))
        out[f"{name}_leaf_area_max_pct"] = 100 * float(np.max(la))
        out[f"{name}_plant_height_mape"] = 100 * float(np.mean(ph))
        out[f"{name}_mean_tilt_angle_mae_deg"] = float(np.mean(
            [abs(r[name]["mean_tilt_angle"] - r["truth"]["mean_tilt_angle"]) for r in rows]))
    out["look_leaf_area_change_pct"] = 100 * float(np.mean(
        [abs(r["look"]["leaf_area"] - r["rendered"]["leaf_area"]) / r["rendered"]["leaf_area"] for r in rows]))
    return out


def run() -> list[dict]:
    s = summary(measure())
    note = f"canopy seeds {SEEDS.start}..{SEEDS.stop - 1}; look: hil_sim.appearance.MILD"
    return [{"name": f"canopy_mild_look_{k}", "value": v, "unit": "deg" if k.endswith("_deg") else "%",
             "command": CMD, "note": note} for k, v in s.items()]
