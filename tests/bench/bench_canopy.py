"""Paper 000's nadir wheat canopy: per-pair traits against the simulator's exact truth, over 10 plots.

Each seed is a different plot (LAI 1..3, canopy top 0.30..0.55 m, camera ~1 m above it, spikes on
the odd seeds) under a different sun (elevation 30..65 deg, any azimuth; seed 8 overcast) and
exposure (white level 250..700 DN: from none to several % of saturated pixels), rendered at
1280x1024 with paper 000's optics and analysed as an imported log would be (calibration only:
ground by RANSAC). Seeds 0..9 are not among the segmentation models' training seeds (9000..).

Errors are against the truth over the left camera's footprint (hil_sim/canopy.py): all leaves for
leaf area, LAI and tilt (hidden ones included); `*_visible_*` figures compare the Delaunay method
with the leaf surface the camera can see. Segmentation accuracy counts every pixel of the
rectified left image against the simulator's labels warped into it (nearest); the pipeline
classifies the camera's own pixels and warps its mask the same way (`svm_after_rectification`:
the same SVM on the bilinearly rectified image, for comparison; the ExG baseline is run like the
pipeline's SVM; the 3-class output separates leaf from spike inside the same SVM's mask with a 3x3
median, the 2-class figure keeps paper 000's 5x5). Parameters of the methods were chosen on seeds
100..104 (checked on 105..109), never on the scored seeds 0..9 (PHENORIG_BENCH_CANOPY_TUNING=1 scores
100..109 instead). PHENORIG_BENCH_CANOPY_NO_WIND=1 skips the wind run. A last run sways one plot in a 5 m/s wind and
measures it 5 times 15 s apart (paper 000's repeatability protocol): the CV of LAI and MTA.

The same accuracy figures on the second look (hil_sim/looks.py: lanceolate blades in yellow-green, blue-green
or purple-veined colours, sand / peat / gravel / mulch soil, a low sun 12..22 deg with glossier leaves, a warm
white balance, another gamma, blur, noise and a brighter right camera), on plots 20..24 that nothing was chosen
on, carry the suffix ``_second_look``. ``canopy_hidden_share_*`` compares the share of the leaf area the gap
profile adds to the visible (Delaunay) surface with the truth's hidden share; the leaf area with that
correction (``canopy_leaf_area_*``) and without it (``canopy_leaf_area_delaunay_*``, the visible surface) stand
side by side on both looks.

Paper 000's figures for comparison: MTA by local plane fits 3.5-4 deg MAE (lab, 1280x1024),
Delaunay MTA 6.2-7.4 deg; lab leaf area +51..58 % systematic error (1280x1024); field LAI RMSE 0.37
after an exponential calibration; spike-top height RMSE 0.016 m; segmentation 98.5 % (2-class) and
99.8 % (3-class) on validation pixels; LAI CV in wind < 3 %; 0.8 s per disparity map.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_canopy"
# PHENORIG_BENCH_CANOPY_TUNING=1 scores the tuning seeds 100..109 instead (to see how much the choices overfit)
SEEDS = range(100, 110) if os.environ.get("PHENORIG_BENCH_CANOPY_TUNING") else range(10)
SIZE = (1280, 1024)
SECOND_LOOK_SEEDS = range(20, 25)  # the second look (hil_sim/looks.py): never looked at to choose anything
PAPER = {
    "mean_tilt_angle": "3.5-4 deg (local plane fits, lab)", "mean_tilt_angle_delaunay": "6.2-7.4 deg (lab)",
    "leaf_area_delaunay": "+51..58 % systematic (lab leaves)", "lai": "RMSE 0.37 (field, after calibration)",
    "spike_top_height": "RMSE 0.016 m", "segmentation_svm": "98.5 % (validation pixels)",
    "segmentation_3class": "99.8 %", "lai_wind_cv": "< 3 %",
}


def conditions(seed: int, look: str = "main") -> dict:
    rng = np.random.default_rng([seed, 555])
    c = {"spikes": bool(seed % 2), "sun_elevation_deg": float(rng.uniform(30, 65)),
         "sun_azimuth_deg": float(rng.uniform(0, 360)), "sun_lux": 0.0 if seed == 8 else 85_000.0,
         "white_dn": float(rng.uniform(250, 700))}
    if look == "second":  # the second look's own low sun
        from hil_sim import looks

        c.update(looks.canopy_light(seed))
    return c


def plot(seed: int, size=SIZE, look: str = "main"):
    """(scene, rig, conditions) of one benchmark plot: the seed's wheat plot under its sun, the head above it."""
    from hil_sim import canopy as C

    c = conditions(seed, look)
    scene = C.CanopyScene.generate(seed, spikes=c["spikes"], sun_elevation_deg=c["sun_elevation_deg"],
                                   sun_azimuth_deg=c["sun_azimuth_deg"], sun_lux=c["sun_lux"], look=look)
    rig = C.nadir_rig(*size, scene.params["camera_height_m"])
    scene.footprint_rig = rig
    return scene, rig, c


def render_pair(scene, rig, white_dn, seed, sky_lux=None, t_s=None):
    from hil_sim import canopy as C
    from hil_sim.render import AMBIENT_DN_PER_S, StereoRenderer

    sky = (C.SKY_LUX if scene.sun is not None else 40_000.0) if sky_lux is None else sky_lux
    renderer = StereoRenderer(scene, rig)
    kw = {} if t_s is None else {"surfaces": scene.at_time(t_s)}
    return renderer.render(0.0, C.exposure_for_white_level(white_dn, scene, sky), strobe_overlap_s=0.0,
                           ambient=AMBIENT_DN_PER_S * sky / C.REFERENCE_LUX, noise_seed=seed, **kw)


def accuracy(seeds, look: str = "main") -> list[dict]:
    """Per-pair trait errors, segmentation accuracy and times over the plots of ``seeds`` in ``look``."""
    import cv2

    from analysis import segment
    from analysis.canopy.pair import CanopyPairAnalyzer, segmentation_accuracy
    from analysis.stereo import Rectifier

    errs: dict[str, list] = {}
    seg = {"svm": [], "svm_after_rectification": [], "exg": [], "3class": []}
    t_render, t_analysis, saturated = [], [], []

    def add(name, measured, truth):
        errs.setdefault(name, []).append((measured, truth))

    for seed in seeds:
        scene, rig, c = plot(seed, SIZE, look)
        truth = scene.truth()
        t0 = time.perf_counter()
        out = render_pair(scene, rig, c["white_dn"], seed)
        t_render.append(time.perf_counter() - t0)
        saturated.append(float((out.left.image.max(axis=2) == 255).mean()))
        rect = Rectifier.from_calibration(rig.calibration)
        analyzer = CanopyPairAnalyzer(rect)
        t0 = time.perf_counter()
        res = analyzer.analyze(out.left.image, out.right.image)
        t_analysis.append(time.perf_counter() - t0)
        tr = res["traits"]
        for name in ("leaf_area", "lai", "mean_tilt_angle", "mean_tilt_angle_delaunay", "leaf_area_delaunay",
                     "lai_delaunay", "canopy_height_p50", "canopy_height_p75", "canopy_height_p95", "plant_height"):
            add(name, tr[name][0], truth[name])
        add("leaf_area_delaunay_visible", tr["leaf_area_delaunay"][0], truth["leaf_area_visible"])
        add("lai_delaunay_visible", tr["lai_delaunay"][0], truth["lai_visible"])
        add("mean_tilt_angle_visible", tr["mean_tilt_angle"][0], truth["mean_tilt_angle_visible"])
        lad = np.array([tr[f"lad_{5 * i}_{5 * i + 5}"][0] for i in range(18)])
        lad_t = np.array([truth[f"lad_{5 * i}_{5 * i + 5}"] for i in range(18)])
        add("lad", float(np.abs(lad - lad_t).sum()), 0.0)
        # the LAI error's parts: the gap fraction the pipeline counts, its G, and Beer-Lambert itself fed
        # with the truth's gap fraction and G (the truth's 5 deg classes at their middles): the model's limit
        gap_t = 1.0 - truth["plant_pixel_share"]
        g_t = float((lad_t * np.cos(np.radians(np.arange(18) * 5 + 2.5))).sum())
        add("gap_fraction", res["diagnostics"]["gap_fraction"], gap_t)
        add("g_function", res["diagnostics"]["g_function"], g_t)
        add("lai_beer_lambert_exact_inputs", -math.log(gap_t) / g_t, truth["lai"])
        # the hidden share of the leaf area the gap profile adds to the visible surface, against the truth's
        add("hidden_share", 1 - tr["leaf_area_delaunay"][0] / tr["leaf_area"][0],
            1 - truth["leaf_area_visible"] / truth["leaf_area"])
        if "spike_top_height" in truth and "spike_top_height" in tr:
            add("spike_top_height", tr["spike_top_height"][0], truth["spike_top_height"])
        labels = out.left.labels
        seg["svm"].append(segmentation_accuracy(res["mask"], labels, rect))  # classified raw, warped nearest
        seg["svm_after_rectification"].append(segmentation_accuracy(analyzer.svm.plant_mask(res["left"]), labels, rect))
        seg["exg"].append(segmentation_accuracy(segment.remap_mask(segment.excess_green_mask(out.left.image),
                                                                   rect.maps[0]), labels, rect))
        if c["spikes"] and res["classes"] is not None:
            (m1, m2), _ = rect.maps
            t3 = segment.three_class_truth(cv2.remap(labels, m1, m2, cv2.INTER_NEAREST))
            seg["3class"].append(float((res["classes"] == t3).mean()))
        print(f"   seed {seed}: " + ", ".join(f"{k} {v[-1][0]:.3g}/{v[-1][1]:.3g}" for k, v in errs.items()
                                               if k in ("lai", "mean_tilt_angle", "canopy_height_p50")),
              f"seg {seg['svm'][-1]:.4f}, sat {saturated[-1]:.3f}, {t_analysis[-1]:.1f} s", flush=True)

    figures = []
    suffix = "" if look == "main" else f"_{look}_look"

    def fig(name, value, unit, paper=None):
        figures.append({"name": name + suffix, "value": float(value), "unit": unit, "command": CMD,
                        **({"paper": paper} if paper and look == "main" else {}),
                        **({"note": f"{look} look (hil_sim/looks.py), seeds {seeds[0]}-{seeds[-1]}"} if suffix else {})})

    # a pair the analysis gave no value of a trait for is left out of that trait's figures
    fig("canopy_pairs_without_lai", sum(1 for m, _ in errs["lai"] if not np.isfinite(m)), "pairs")
    for name, pairs in errs.items():
        m, t = np.array(pairs).T
        m, t = m[np.isfinite(m)], t[np.isfinite(m)]
        if not len(m):
            m, t = np.array([np.nan]), np.array([np.nan])
        if name == "lad":
            fig("canopy_lad_l1_error", m.mean(), "1 (sum over the 18 classes of |share - truth|)")
            continue
        deg = "tilt" in name
        unit = "deg" if deg else ("m" if "height" in name else ("m2" if "area" in name else "m2/m2"))
        unit = "1" if name in ("gap_fraction", "g_function", "hidden_share") else unit
        fig(f"canopy_{name}_mae_{unit.replace('/', '_per_')}", np.abs(m - t).mean(), unit, PAPER.get(name))
        if not deg:
            fig(f"canopy_{name}_mape", 100 * np.mean(np.abs(m - t) / np.abs(t)), "%", PAPER.get(name))
            fig(f"canopy_{name}_bias_pct", 100 * np.mean((m - t) / np.abs(t)), "%")
        if name in ("lai", "spike_top_height", "lai_delaunay"):
            fig(f"canopy_{name}_rmse", math.sqrt(np.mean((m - t) ** 2)), unit, PAPER.get(name))
    for k, v in seg.items():
        if v:
            fig(f"canopy_segmentation_{k}_accuracy", 100 * np.mean(v), "% of all pixels", PAPER.get(f"segmentation_{k}"))
    fig("canopy_saturated_pixels_max", 100 * max(saturated), "% of the left image")
    fig("canopy_render_seconds_per_pair", np.mean(t_render), "s")
    fig("canopy_analysis_seconds_per_pair", np.mean(t_analysis), "s", "0.8 s (disparity alone)")
    return figures


def correction_check(seeds, look: str = "main", size=(640, 512)) -> list[dict]:
    """Does the hidden-leaf correction hold on this look's canopy? The leaf area's gap-fraction profile
    (analysis.canopy.geometry.leaf_area_from_gap_profile) fed with exact inputs, the rendered first-hit heights,
    gap and the truth's G, against the truth's leaf area; beside it the visible leaf surface alone (what the
    leaf area would be without the correction, with perfect stereo)."""
    from analysis.canopy.geometry import leaf_area_from_gap_profile
    from hil_sim import canopy as C
    from protocol import labels as L

    profile, visible = [], []
    for seed in seeds:
        scene, rig, c = plot(seed, size, look)
        truth = scene.truth()
        out = render_pair(scene, rig, c["white_dn"], seed)
        w, h = size
        m = C.FOOTPRINT_MARGIN
        u, v = np.meshgrid(np.arange(w), np.arange(h))
        inside = (u >= m * w - 0.5) & (u <= (1 - m) * w - 0.5) & (v >= m * h - 0.5) & (v <= (1 - m) * h - 0.5)
        rays_z = (rig.rays(0) @ rig.world_from_left[:3, :3].T)[:, 2].reshape(h, w)
        depth = out.left.depth
        plant = inside & L.is_plant(out.left.labels) & np.isfinite(depth)
        heights = rig.world_from_left[2, 3] + depth[plant] * rays_z[plant]
        lad_t = np.array([truth[f"lad_{5 * i}_{5 * i + 5}"] for i in range(18)])
        g_t = float((lad_t * np.cos(np.radians(np.arange(18) * 5 + 2.5))).sum())
        fp = C.Footprint(rig)
        area, _ = leaf_area_from_gap_profile(heights, int((inside & ~plant).sum()), g_t, fp.s1, fp.centre[2])
        profile.append(100 * (area / truth["leaf_area"] - 1))
        visible.append(100 * (truth["leaf_area_visible"] / truth["leaf_area"] - 1))
    suffix = "" if look == "main" else f"_{look}_look"
    note = f"{look} look, seeds {seeds[0]}-{seeds[-1]}, exact inputs at {size[0]}x{size[1]}"
    stats = (("mape", lambda e: np.mean(np.abs(e))), ("bias_pct", np.mean))
    return ([{"name": f"canopy_leaf_area_gap_profile_exact_inputs_{k}{suffix}", "value": float(f(profile)),
              "unit": "%", "command": CMD, "note": note} for k, f in stats]
            + [{"name": f"canopy_leaf_area_visible_only_exact_{k}{suffix}", "value": float(f(visible)), "unit": "%",
                "command": CMD, "note": note + "; the visible leaf surface alone (no hidden-leaf correction)"}
               for k, f in stats])


def second_look() -> list[dict]:
    """The accuracy figures on the second look's plots (hil_sim/looks.py), named ``*_second_look``."""
    return accuracy(SECOND_LOOK_SEEDS, "second") + correction_check(SECOND_LOOK_SEEDS, "second")


def run() -> list[dict]:
    from analysis.canopy.pair import CanopyPairAnalyzer
    from analysis.stereo import Rectifier
    from hil_sim import canopy as C

    figures = accuracy(SEEDS)

    def fig(name, value, unit, paper=None):
        figures.append({"name": name, "value": float(value), "unit": unit, "command": CMD,
                        **({"paper": paper} if paper else {})})

    if not os.environ.get("PHENORIG_BENCH_CANOPY_NO_WIND"):  # e.g. segmentation work: skip the 5 wind pairs
        # wind: one plot measured 5 times 15 s apart in a 5 m/s wind
        scene = C.CanopyScene.generate(3, wind_m_s=5.0, lai=2.0)
        rig = C.nadir_rig(*SIZE, scene.params["camera_height_m"])
        scene.footprint_rig = rig
        analyzer = CanopyPairAnalyzer(Rectifier.from_calibration(rig.calibration))
        lai, mta, lai_t = [], [], []
        for k in range(5):
            t_s = 15.0 * k
            out = render_pair(scene, rig, 350.0, 100 + k, t_s=t_s)
            tr = analyzer.analyze(out.left.image, out.right.image)["traits"]
            lai.append(tr["lai"][0])
            mta.append(tr["mean_tilt_angle"][0])
            lai_t.append(scene.truth(t_s)["lai"])
        fig("canopy_lai_wind_cv", 100 * np.std(lai) / np.mean(lai), "%", PAPER["lai_wind_cv"])
        fig("canopy_lai_wind_truth_cv", 100 * np.std(lai_t) / np.mean(lai_t), "%")
        fig("canopy_mean_tilt_angle_wind_cv", 100 * np.std(mta) / np.mean(mta), "%", "< 1.5 % (Delaunay, field)")

    figures += correction_check(SEEDS) + second_look()
    print("   trait / our error / paper 000")
    for f in figures:
        if "paper" in f:
            print(f"   {f['name']:<44} {f['value']:10.4g} {f['unit']:<18} {f['paper']}")
    return figures
