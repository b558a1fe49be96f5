"""Paper 003's seedling rig: accuracy of the seedling analysis over 10 scene seeds, and the leaf shape classifiers.

Accuracy: for each seed a potted seedling (3-6 leaves, shape class and pose drawn
from the seed) is rendered through paper 003's rig at its resolution (2452 x 2056,
0.2188 mm/px at the pot rim) and analysed by analysis.seedling (the same
SeedlingAnalyzer that `phenorig analyze` runs on a log; rendering directly skips
only the log's encoding). Errors are against the simulator's exact truth:
per-plant leaf area and plant height (MAPE over the seeds, paper 003: 3.68 % and
6.18 % against destructive measurements of 66 plants), the 2D projective area
baseline (paper 003: 11.44 %), per-leaf area, and the shape traits of the leaves no
other leaf touches in the top view (a leaf partly hidden under another has a
different visible outline from its true one).

Shape classes, scored on the leaves the stereo path measured (their flattened
masks): the analysis' own ``leaf_shape_class`` rows (the shipped SVM,
analysis/models/leaf_shape_svm.json, trained on flat generator blades of seed
9300 by tests/train_leaf_shape.py) against the class of the true leaf each
measured leaf was matched to, per leaf and per plant
(``seedling_shape_class_accuracy``, ``seedling_plant_shape_class_accuracy``;
paper 003's test accuracy of its SVM: 94.7 %). The three classifiers trained
on 600 flat blades (seed 7) are scored on the same measured leaves no other leaf
touches (``seedling_shape_measured_*``). The paper's own protocol on flat
blades (class-balanced random half to train, the rest to test, 10-fold
cross-validation instead of leave-one-out) is kept as a check of the traits
and classifiers on exact outlines (``seedling_shape_*_flat_*``; paper 003:
SVM 94.7 %, RF 91.7 %, SDA 92.7 %, LOO-CV 95.6, 94.8, 94.4 %). How well the
three simulated classes separate is set by the scene's class parameters
(hil_sim/seedlings.py CLASS_PARAMS), so none of these reproduces the paper's
agronomists.

The same accuracy figures on the second look (hil_sim/looks.py: coarsely toothed blades in yellow-green,
blue-green or purple-veined colours, sand / peat / gravel / mulch in the pot, a warm white balance, another
gamma, blur, noise and a brighter right camera), on seedlings 20..24 that nothing was chosen on, carry the suffix
``_second_look`` (the shape classes there are of blades whose teeth the classifier never saw).
"""

from __future__ import annotations

import time

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_seedling"
SEEDS = tuple(range(10))
SECOND_LOOK_SEEDS = tuple(range(20, 25))  # the second look (hil_sim/looks.py): never looked at to choose anything
LEAVES_PER_CLASS = 200
N_TREES = 1000
EXPOSURE_S = 7e-5  # device/configs/sim-seedling.toml
CONTINUOUS = ("aa", "r", "ac", "pc", "s", "e", "ff", "par", "sfd", "ifd", "c", "adi", "ave")
COUNTS = ("nic", "tni", "eni")


def fig(name, value, unit, paper=None, note=None):
    out = {"name": name, "value": float(value), "unit": unit, "command": CMD}
    if paper is not None:
        out["paper"] = paper
    if note is not None:
        out["note"] = note
    return out


def _touching(labels: np.ndarray) -> set[int]:
    """Leaf labels that touch another leaf in the top view."""
    import cv2

    leaves = [int(v) for v in np.unique(labels) if v >= 10]
    out = set()
    for a in leaves:
        grown = cv2.dilate((labels == a).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        others = (labels >= 10) & (labels != a)
        if (grown & others).any():
            out.add(a)
    return out


def seedling_accuracy(seeds=SEEDS, look: str = "main") -> tuple[list[dict], list]:
    from analysis import evaluation as ev
    from analysis import leaf_shape as ls
    from analysis.seedling import analyze as sa, pair as sp
    from analysis.logread import StereoPair
    from analysis.results import truth_rows
    from analysis.shape_classifier import ShapeClassifier
    from analysis.stereo import Rectifier
    from hil_sim.render import StereoRenderer
    from hil_sim.seedlings import RESOLUTION_AT_RIM_M, SENSOR_SIZE, SeedlingScene, seedling_rig

    rig = seedling_rig(*SENSOR_SIZE)
    rect = Rectifier.from_calibration(rig.calibration)
    analyzer = sp.SeedlingAnalyzer(rect)
    classifier = ShapeClassifier.load()
    class_ok: dict[str, list] = {"leaf": [], "plant": [], "free": []}
    plant_err: dict[str, list] = {"leaf_area": [], "plant_height": []}
    count_ok, baseline, leaf_area_all, leaf_area_free = [], [], [], []
    shape_err: dict[str, list] = {k: [] for k in CONTINUOUS + COUNTS}
    measured_leaves = []  # (trait vector, plant class) for the classifier check
    render_s, analysis_s, timings = [], [], {}
    for seed in seeds:
        scene = SeedlingScene.generate(seed, look=look)
        truth = scene.truth()
        t0 = time.perf_counter()
        out = StereoRenderer(scene, rig).render(0.0, EXPOSURE_S, noise_seed=seed)
        render_s.append(time.perf_counter() - t0)
        pair = StereoPair(seed, 0, 0.0, out.left.image, out.right.image)
        t0 = time.perf_counter()
        view = analyzer.process(pair, timings)
        names = sa.leaf_names(view)
        rows, _ = sa.pair_traits(view, analyzer, "p", names, classifier)
        analysis_s.append(time.perf_counter() - t0)
        matches = ev.match_seedling_leaves([(n, lf["rows"], lf["cols"]) for n, lf in zip(names, view["leaves"])],
                                           rect.rectify_left_labels(out.left.labels))
        tr = truth_rows(rows, ev.seedling_truth({"traits": truth}, "p", matches))
        untouched = {lab - 10 for lab in {int(v) for v in np.unique(out.left.labels) if v >= 10}
                     - _touching(out.left.labels)}
        free = {f"p/{name}" for name, k in matches.items() if k in untouched}
        for r in tr:
            err = r["measured"] - r["truth"]
            if r["trait"] == "leaf_shape_class":
                class_ok["plant" if r["sample"] == "p/plant" else "leaf"].append(err == 0)
                if r["sample"] in free:
                    class_ok["free"].append(err == 0)
            elif r["sample"] == "p/plant":
                if r["trait"] in plant_err:
                    plant_err[r["trait"]].append(100 * err / r["truth"])
                elif r["trait"] == "leaf_count":
                    count_ok.append(err == 0)
            elif r["trait"] == "leaf_area":
                leaf_area_all.append(100 * err / r["truth"])
                if r["sample"] in free:
                    leaf_area_free.append(100 * err / r["truth"])
            elif r["sample"] in free and r["trait"] in shape_err:
                shape_err[r["trait"]].append(err if r["trait"] in COUNTS else
                                             100 * err / r["truth"] if r["truth"] else float("nan"))
        px = RESOLUTION_AT_RIM_M * SENSOR_SIZE[0] / rig.image_size[0]
        blade_px = sum(len(lf["rows"]) for lf in view["leaves"])
        baseline.append(100 * (blade_px * px * px / truth["leaf_area"] - 1))
        for lf, name in zip(view["leaves"], names):
            if lf.get("shape") and f"p/{name}" in free:
                measured_leaves.append((ls.trait_vector(lf["shape"]), truth["shape_class"]))
        print(f"   seed {seed}: {truth['shape_class']}, {truth['leaf_count']} leaves, area "
              f"{plant_err['leaf_area'][-1]:+.2f} %, height {plant_err['plant_height'][-1]:+.2f} %", flush=True)
    mape = lambda v: float(np.mean(np.abs(v)))
    figs = [
        fig("seedling_leaf_area_mape", mape(plant_err["leaf_area"]), "%", 3.68),
        fig("seedling_leaf_area_max_abs_error", float(np.max(np.abs(plant_err["leaf_area"]))), "%"),
        fig("seedling_leaf_area_mean_error", float(np.mean(plant_err["leaf_area"])), "%"),
        fig("seedling_plant_height_mape", mape(plant_err["plant_height"]), "%", 6.18),
        fig("seedling_plant_height_max_abs_error", float(np.max(np.abs(plant_err["plant_height"]))), "%"),
        fig("seedling_projected_leaf_area_mape", mape(baseline), "%", 11.44),
        fig("seedling_leaf_count_exact_share", 100 * float(np.mean(count_ok)), "%"),
        fig("seedling_per_leaf_area_mape", mape(leaf_area_all), "%"),
        fig("seedling_free_leaf_area_mape", mape(leaf_area_free), "%"),
        fig("seedling_free_leaves", len(leaf_area_free), "1"),
        fig("seedling_shape_class_accuracy", 100 * float(np.mean(class_ok["leaf"])), "%", 94.7,
            note=f"measured leaves matched to a true leaf, scene seeds {seeds[0]}-{seeds[-1]}; model trained on "
                 "flat blades of seed 9300"),
        fig("seedling_shape_class_leaves", len(class_ok["leaf"]), "1"),
        fig("seedling_shape_class_free_accuracy", 100 * float(np.mean(class_ok["free"])), "%",
            note="the measured leaves no other leaf touches in the top view (their outline is the whole blade)"),
        fig("seedling_plant_shape_class_accuracy", 100 * float(np.mean(class_ok["plant"])), "%",
            note=f"scene seeds {seeds[0]}-{seeds[-1]}"),
        fig("seedling_render_s_per_pair", float(np.median(render_s)), "s"),
        fig("seedling_analysis_s_per_pair", float(np.median(analysis_s)), "s", 43.46),
    ]
    for k in CONTINUOUS:
        v = [e for e in shape_err[k] if np.isfinite(e)]
        if v:
            figs.append(fig(f"seedling_shape_{k}_mape", mape(v), "%"))
    for k in COUNTS:
        if shape_err[k]:
            figs.append(fig(f"seedling_shape_{k}_mae", mape(shape_err[k]), "1"))
    for step, v in timings.items():
        figs.append(fig(f"seedling_{step}_s_per_pair", float(np.median(v)), "s"))
    return figs, measured_leaves


def simulated_leaves(per_class: int, seed: int = 7, pixel_m: float = 0.2188e-3):
    """Trait vectors of flat simulated leaves of the three classes, rasterised at pixel_m, any orientation."""
    from tests.train_leaf_shape import flat_leaves

    return flat_leaves(per_class, seed, pixel_m)


def classifier_study(measured) -> list[dict]:
    from analysis import leaf_shape as ls

    t0 = time.perf_counter()
    X, y = simulated_leaves(LEAVES_PER_CLASS)
    traits_s = (time.perf_counter() - t0) / len(y)
    res = ls.evaluate_classifiers(X, y, n_trees=N_TREES, cv_folds=10)
    paper = {"svm": (99.8, 94.7, 95.6), "rf": (100.0, 91.7, 94.8), "sda": (96.0, 92.7, 94.4)}
    figs = [fig("seedling_shape_traits_s_per_leaf", traits_s, "s")]
    for name in ("svm", "rf", "sda"):
        r = res[name]
        figs += [fig(f"seedling_shape_{name}_flat_accuracy", 100 * r["test_accuracy"], "%", paper[name][1]),
                 fig(f"seedling_shape_{name}_flat_train_accuracy", 100 * r["train_accuracy"], "%", paper[name][0]),
                 fig(f"seedling_shape_{name}_flat_cv_accuracy", 100 * r["cv_accuracy"], "%", paper[name][2])]
    figs.append(fig("seedling_shape_sda_selected_traits", len(res["sda"]["selected"]), "1", 11))
    print(f"   SDA selected: {', '.join(res['sda']['selected'])}", flush=True)
    if measured:
        Xm = np.array([m[0] for m in measured])
        ym = np.array([m[1] for m in measured])
        for name in ("svm", "rf", "sda"):
            clf = ls.make_classifier(name, n_trees=N_TREES).fit(X, y)
            figs.append(fig(f"seedling_shape_measured_{name}_accuracy", 100 * float(np.mean(clf.predict(Xm) == ym)), "%"))
        figs.append(fig("seedling_shape_measured_leaves", len(ym), "1"))
    return figs


def second_look() -> list[dict]:
    """The accuracy figures on the second look's seedlings (hil_sim/looks.py), named ``*_second_look``."""
    figs, _ = seedling_accuracy(SECOND_LOOK_SEEDS, "second")
    note = f"second look (hil_sim/looks.py), seeds {SECOND_LOOK_SEEDS[0]}-{SECOND_LOOK_SEEDS[-1]}"
    return [{**{k: v for k, v in f.items() if k != "paper"}, "name": f["name"] + "_second_look", "note": note}
            for f in figs if not f["name"].endswith("_s_per_pair")]


def run() -> list[dict]:
    figs, measured = seedling_accuracy()
    return figs + classifier_study(measured) + second_look()
