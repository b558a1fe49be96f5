"""Stereo matching: accuracy on the Middlebury v2 scenes and time per pair.

Accuracy: bad pixels (|d - GT| > 1 px) over each scene's non-occluded mask,
counted densely (a pixel without a disparity is bad), for the refined matcher
(analysis.disparity, default settings: `phenorig disparity`'s; the canopy and
seedling analyses add the full left-right check, reported as `*_full_lr_check`) and for the
bare SGBM call (analysis.stereo.sgbm_disparity with its defaults, gray
images). Paper 000 reports SGBM 7.4 % (cones) and 9.5 % (teddy); the optimised
method it cites (Li et al. 2017) 2.9 % and 7.0 %. Density = fraction of the
mask's pixels with a disparity *before* hole filling.

Time: median of REPEATS runs after one warm-up, wall clock, on whatever else the
machine is doing (the development machine has 2 cores shared with other jobs).
The 1280x1024 pair is Middlebury venus scaled up (bicubic) to 1280x1024, given
128 disparities (its disparities, 9..58 px, fall inside). The refined matcher
narrows that to the scene's range first (search="auto": 80 disparities here);
its time is also reported over the whole given range (search="given"), and the
bare call over both, so the two parts of the overhead can be told apart.

Also: the simulator's demo plant (one rendered 1280x1024 view, rectified),
scored against its exact disparity on plant pixels, for the refined matcher and
the bare call (the matcher's ``method="bare"``, what the live view shows).
"""

from __future__ import annotations

import os
import time

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_stereo"
REPEATS = 5
SCENES = ("cones", "teddy", "tsukuba", "venus")


def fig(name: str, value: float, unit: str) -> dict:
    return {"name": name, "value": float(value), "unit": unit, "command": CMD}


def median_seconds(f, repeats: int = REPEATS) -> float:
    f()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bare_sgbm(left: np.ndarray, right: np.ndarray, num: int, lo: int = 0) -> np.ndarray:
    import cv2

    from analysis.stereo import SgbmParams, sgbm_disparity

    gray = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in (left, right)]
    return sgbm_disparity(*gray, SgbmParams(min_disparity=lo, num_disparities=num))


def middlebury_scores(root, settings=None) -> dict:
    """scene -> {refined, bare, density, bad_valid, seconds} with the refined matcher's settings."""
    from dataclasses import replace

    from analysis.disparity import DisparitySettings, compute_disparity_details
    from analysis.middlebury import evaluate, load_scene

    base = settings or DisparitySettings()
    out = {}
    for name in SCENES:
        sc = load_scene(root, name)
        s = replace(base, num_disparities=sc.num_disparities)
        res = compute_disparity_details(sc.left, sc.right, s)
        final, checked = evaluate(res.disparity, sc), evaluate(res.checked, sc)
        bare = evaluate(bare_sgbm(sc.left, sc.right, sc.num_disparities), sc)
        out[name] = {"refined": final["bad_dense_percent"], "bare": bare["bad_dense_percent"],
                     "density": checked["density"], "bad_valid": checked["bad_valid_percent"],
                     "bare_density": bare["density"], "scene": sc, "settings": s}
    return out


def run() -> list[dict]:
    from analysis.disparity import DisparitySettings, compute_disparity_details
    from analysis.middlebury import RIGHT_GT, evaluate, load_right_view, load_scene
    from tests.conftest import SHARED_DATA

    root = SHARED_DATA / "middlebury"
    figs = []
    if not (root / "cones").is_dir():
        print(f"   skipped: no Middlebury data in {root}")
        return figs
    scores = middlebury_scores(root)
    for name, r in scores.items():
        figs += [
            fig(f"middlebury_{name}_bad1_dense", r["refined"], "%"),
            fig(f"middlebury_{name}_density", 100 * r["density"], "% of nonocc pixels, before filling"),
            fig(f"middlebury_{name}_bad1_matched", r["bad_valid"], "% of matched nonocc pixels, before filling"),
            fig(f"middlebury_{name}_bad1_dense_bare_sgbm", r["bare"], "%"),
            fig(f"middlebury_{name}_density_bare_sgbm", 100 * r["bare_density"], "% of nonocc pixels"),
        ]
    # options: the weighted-median edge filter (slower, better on 3 of 4), the full left-right check (a second
    # SGBM pass: more accurate, twice the time), and both; and the default without its edge median
    for suffix, settings in (("no_edge_median", DisparitySettings(edge_median_px=0)),
                             ("wmf", DisparitySettings(edge_filter="wmf")),
                             ("full_lr_check", DisparitySettings(lr_check="full")),
                             ("full_lr_check_wmf", DisparitySettings(lr_check="full", edge_filter="wmf"))):
        for name, r in middlebury_scores(root, settings).items():
            figs.append(fig(f"middlebury_{name}_bad1_dense_{suffix}", r["refined"], "%"))
    per_pair = [median_seconds(lambda r=r: compute_disparity_details(r["scene"].left, r["scene"].right, r["settings"]))
                for r in scores.values()]
    figs.append(fig("middlebury_s_per_pair", float(np.mean(per_pair)), "s (mean over the 4 scenes of the median of 5 runs)"))
    bare_pp = [median_seconds(lambda r=r: bare_sgbm(r["scene"].left, r["scene"].right, r["settings"].num_disparities))
               for r in scores.values()]
    figs.append(fig("middlebury_bare_sgbm_s_per_pair", float(np.mean(bare_pp)), "s (mean over the 4 scenes of the median of 5 runs)"))

    # the views the settings were tuned on: mirrored right views with right-view ground truth
    for name in RIGHT_GT:
        sc = load_right_view(root, name)
        res = compute_disparity_details(sc.left, sc.right, DisparitySettings(num_disparities=sc.num_disparities))
        figs.append(fig(f"middlebury_tuning_{name}_right_view_bad1_dense", evaluate(res.disparity, sc)["bad_dense_percent"],
                        "% (mask: GT cross-check)"))
    figs += sim_plant_figures()
    figs += time_1280x1024(load_scene(root, "venus"))
    return figs


def exact_disparity(rig, render, rect) -> tuple[np.ndarray, tuple]:
    """(disparity of the rendered surface in the rectified left view, the float rectification maps used)."""
    import cv2

    w, h = rig.image_size
    points = rig.rays(0).reshape(h, w, 3) * render.left.depth[..., None]  # left camera frame, inf = no hit
    z_rect = (points @ rect.R1.T)[..., 2].astype(np.float32)  # depth along the rectified axis
    c = rig.calibration
    mx, my = cv2.initUndistortRectifyMap(c.left.K, c.left.D, rect.R1, rect.P1, (w, h), cv2.CV_32FC1)
    z = cv2.remap(z_rect, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=float("inf"))
    return (rect.focal_px * rect.baseline_m / z).astype(np.float32), (mx, my)


def sim_plant_pair(seed: int = 0, angle_rad: float = 0.0):
    """A rendered 1280x1024 pair of the demo plant, rectified, with its exact disparity on plant pixels."""
    import cv2

    from analysis.stereo import Rectifier
    from hil_sim.optics import SimStereoRig
    from hil_sim.render import StereoRenderer
    from hil_sim.scene import PlantScene
    from protocol import labels

    rig = SimStereoRig.default()
    render = StereoRenderer(PlantScene.generate(seed), rig).render(angle_rad, exposure_s=3e-4, noise_seed=0)
    rect = Rectifier.from_calibration(rig.calibration)
    left, right = rect.rectify(render.left.image, render.right.image)
    truth, (mx, my) = exact_disparity(rig, render, rect)
    lab = cv2.remap(render.left.labels, mx, my, cv2.INTER_NEAREST)
    mask = labels.is_plant(lab) & np.isfinite(truth) & (truth > 0)
    d = truth[mask]
    lo = max(0, int(np.floor(d.min() * 0.95)))
    num = int(np.ceil((d.max() * 1.05 - lo) / 16.0)) * 16
    return left, right, truth, mask, lo, num


def sim_plant_figures() -> list[dict]:
    """bad 1.0 px over every plant pixel (occluded and silhouette pixels included), counted densely."""
    from analysis.disparity import DisparitySettings, compute_disparity_details
    from analysis.stereo import SgbmParams, sgbm_disparity

    left, right, truth, mask, lo, num = sim_plant_pair()

    def bad(d):
        return 100.0 * float(np.mean(~(np.abs(d - truth)[mask] <= 1.0)))

    res = compute_disparity_details(left, right, DisparitySettings(min_disparity=lo, num_disparities=num))
    wmf = compute_disparity_details(left, right, DisparitySettings(min_disparity=lo, num_disparities=num,
                                                                   edge_filter="wmf"))
    bare = sgbm_disparity(left, right, SgbmParams(min_disparity=lo, num_disparities=num))  # the pipeline's call
    unit = "% of plant pixels (rendered demo plant, seed 0, view 0)"
    return [
        fig("sim_plant_bad1_dense", bad(res.disparity), unit),
        fig("sim_plant_bad1_dense_wmf", bad(wmf.disparity), unit),
        fig("sim_plant_bad1_dense_bare_sgbm", bad(bare), unit),
        fig("sim_plant_density", 100.0 * float(np.isfinite(res.checked[mask]).mean()), "% of plant pixels, before filling"),
    ]


def time_1280x1024(venus) -> list[dict]:
    """Seconds per 1280x1024 pair, 128 disparities; the variants run interleaved so load hits them alike."""
    import cv2

    from analysis.disparity import DisparitySettings, compute_disparity_details

    left, right = (cv2.resize(i, (1280, 1024), interpolation=cv2.INTER_CUBIC) for i in (venus.left, venus.right))
    searched = compute_disparity_details(left, right, DisparitySettings(num_disparities=128)).searched
    variants = {
        "refined": DisparitySettings(num_disparities=128),
        "refined_given_range": DisparitySettings(num_disparities=128, search="given"),
        "full_lr_check": DisparitySettings(num_disparities=128, lr_check="full"),
        "binned": DisparitySettings(num_disparities=128, binning=2),
    }
    times: dict[str, list[float]] = {k: [] for k in ("bare", "bare_searched_range", *variants)}
    cpu: dict[str, list[float]] = {"bare": [], "refined": []}
    steps: list[dict] = []
    for i in range(REPEATS + 1):  # the first round is a warm-up
        t0, c0 = time.perf_counter(), time.process_time()
        bare_sgbm(left, right, 128)
        if i:
            times["bare"].append(time.perf_counter() - t0)
            cpu["bare"].append(time.process_time() - c0)
        t0 = time.perf_counter()
        bare_sgbm(left, right, searched[1], searched[0])
        if i:
            times["bare_searched_range"].append(time.perf_counter() - t0)
        for name, settings in variants.items():
            t0, c0 = time.perf_counter(), time.process_time()
            res = compute_disparity_details(left, right, settings)
            if i:
                times[name].append(time.perf_counter() - t0)
                if name == "refined":
                    cpu["refined"].append(time.process_time() - c0)
                    steps.append(res.seconds)
    med = {k: float(np.median(v)) for k, v in times.items()}
    sgbm = float(np.median([s["sgbm"] for s in steps]))
    post = float(np.median([sum(v for k, v in s.items() if not k.startswith("sgbm")) for s in steps]))
    t_wmf = median_seconds(lambda: compute_disparity_details(
        left, right, DisparitySettings(num_disparities=128, edge_filter="wmf")), 3)
    unit = "s (median of 5 runs)"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return [
        fig("stereo_bench_load_average_1min", load, "runnable processes (the machine's other work while timing)"),
        fig("stereo_1280x1024_s_per_pair", med["refined"], unit),
        fig("stereo_1280x1024_bare_sgbm_s_per_pair", med["bare"], unit),
        fig("stereo_1280x1024_overhead_over_bare_sgbm", med["refined"] / med["bare"], "x (ratio of the medians)"),
        fig("stereo_1280x1024_searched_disparities", searched[1], f"disparities from {searched[0]} (scene range)"),
        fig("stereo_1280x1024_given_range_s_per_pair", med["refined_given_range"], unit + ", all 128 given disparities"),
        fig("stereo_1280x1024_bare_sgbm_searched_range_s_per_pair", med["bare_searched_range"],
            unit + ", the bare call over the range the refined matcher searched"),
        fig("stereo_1280x1024_overhead_at_the_same_range", med["refined"] / med["bare_searched_range"],
            "x (refined over the bare call searching the same disparities)"),
        fig("stereo_1280x1024_cpu_s_per_pair", float(np.median(cpu["refined"])), "CPU s, all threads (median of 5 runs)"),
        fig("stereo_1280x1024_bare_sgbm_cpu_s_per_pair", float(np.median(cpu["bare"])), "CPU s, all threads (median of 5 runs)"),
        fig("stereo_1280x1024_sgbm_call_s", sgbm, unit + ", the SGBM call inside the refined matcher"),
        fig("stereo_1280x1024_post_processing_s", post, unit + ": range pass, speckle, fill, filter"),
        fig("stereo_1280x1024_full_lr_check_s_per_pair", med["full_lr_check"], unit),
        fig("stereo_1280x1024_full_lr_check_overhead_over_bare_sgbm", med["full_lr_check"] / med["bare"],
            "x (ratio of the medians)"),
        fig("stereo_1280x1024_binned_s_per_pair", med["binned"], unit),
        fig("stereo_1280x1024_wmf_s_per_pair", t_wmf, "s (median of 3 runs)"),
    ]


if __name__ == "__main__":
    for f in run():
        print(f"{f['name']:<48} {f['value']:10.4g} {f['unit']}")
