"""Regenerate the shipped canopy segmentation models from simulator renders (deterministic seeds).

    .venv/bin/python -m tests.train_canopy_segmenter [--cache DIR] [--out-dir DIR]   (~10-15 min on 2 idle cores)

Writes analysis/models/segment_svm.json (soil / plant SVM as a colour table) and
analysis/models/segment_3class.json (soil / leaf / spike ECOC); --out-dir writes them elsewhere,
--cache keeps the renders (and reuses them) so that a retraining need not render again. Training
seeds 9000..9023 are never used by the tests or the benchmark (which use seeds < 1000), so accuracies
reported there are on unseen plots.

The renders are what the canopy pipeline sees: stereo pairs at the benchmark's 1280x1024 under
hil_sim.canopy.training_renders' conditions (sun 25..70 deg, any azimuth, a quarter overcast, white
level 150..900 DN), a quarter of them with the strobe adding 20..100 % of the white level. The
2-class SVM learns from the camera's own pixels (the pipeline classifies before rectifying), drawn
uniformly so that the soil / plant share is the images' own (accuracy counts every pixel): from each
render as rendered and under LOOKS appearances of hil_sim.appearance (cloth instead of soil, pasted
labels, pots and cloth, white balance, exposure, tone curve, blur, noise, JPEG), plus GUARD_PIXELS
colours that are no leaf's (greys from black to white, whites, blues and blue-greys) labelled not plant;
its decision threshold is then set so that the unfiltered mask's plant share is unbiased on
bench_canopy's tuning plots 100..104 as rendered (the canopy's gap fraction counts that mask, and an SVM
fitted to the mix of looks draws its boundary for the mix, not for the rendered look).
The 3-class model learns from the rectified left image with the height map the pipeline computes from
stereo (not the simulator's exact heights: the model must know their noise and holes), on plant pixels
mostly (inside the 2-class mask only leaf and spike remain to separate), as rendered: it runs inside
the 2-class mask, and outside a mask only on leaf colours (analysis.segment.leaf_coloured). Trained
under photometric looks and with no-leaf colours as soil it lost leaf / spike accuracy on the canopy
benchmark's plots (3-class 98.4 -> 97.6 %, spike-top height 3.0 -> 4.0 %), so it learns from renders alone.
Hyperparameters were chosen by 2-fold cross-validation over these seeds (by seed, never on the
benchmark's); `--validate` scores a model on augmented renders of seeds 9200..9207.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from analysis import segment
from protocol import labels as L

TRAIN_SEEDS = range(9000, 9024)
SPIKE_SEEDS = range(9100, 9112)  # more plots at flowering, for the 3-class model only (the same conditions, spikes)
VALIDATION_SEEDS = range(9200, 9208)
THRESHOLD_SEEDS = range(100, 105)  # bench_canopy's tuning plots (never its scored seeds 0..9)
SIZE = (1280, 1024)
LOOKS = 2  # augmented copies of each render for the 2-class SVM, besides the render itself
SVM_PIXELS = 16_000  # drawn over all images, 70 % training / 30 % validation
GUARD_PIXELS = 1_200  # no-leaf colours among them
SVM_C, SVM_GAMMA, LUT_BITS = 10.0, 10.0, 7
PLANT_PER_IMAGE, SPIKE_EXTRA = 3000, 0.5  # 3-class: plant pixels per render, extra spike pixels (share of that)
THREE_GAMMA = 0.1 / 9  # RBF gamma on the 9 standardised features (cross-validated: 1/9 and 3/9 were worse)
STROBE_SHARE, STROBE_LEVEL = 0.25, (0.2, 1.0)  # renders with the strobe on; its light, of the white level


def guard_colours(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) uint8 colours no leaf has: greys from black to white (a few DN of chroma), near-whites, and
    blues and blue-greys (hue 190..260 deg at any saturation)."""
    k = n // 3
    v = rng.uniform(0, 255, k)
    greys = v[:, None] + rng.uniform(-2, 2, (k, 3)) * np.minimum(1, v[:, None] / 20)
    whites = rng.uniform(215, 255, (k, 1)) + rng.uniform(-4, 4, (k, 3))
    m = n - 2 * k
    hsv = np.stack([rng.uniform(95, 130, m), rng.uniform(10, 255, m), rng.uniform(15, 255, m)], axis=1)
    blues = cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0].astype(np.float64)
    return np.clip(np.rint(np.concatenate([greys, whites, blues])), 0, 255).astype(np.uint8)


def _render(seed: int, size, spikes: bool | None):
    from analysis.stereo import Rectifier
    from hil_sim import canopy as C
    from hil_sim.render import (
        AMBIENT_DN_PER_S,
        STROBE_DN_PER_S,
        STROBE_REFERENCE_M,
        StereoRenderer,
    )

    rng = np.random.default_rng([seed, 7100])  # the same draws as training_renders
    overcast = rng.random() < 0.25
    drawn = bool(rng.random() < 0.5)
    sp = drawn if spikes is None else spikes
    scene = C.CanopyScene.generate(seed, spikes=sp, sun_elevation_deg=float(rng.uniform(25, 70)),
                                   sun_azimuth_deg=float(rng.uniform(0, 360)),
                                   sun_lux=0.0 if overcast else float(rng.uniform(40_000, 100_000)))
    rig = C.nadir_rig(size[0], size[1], scene.params["camera_height_m"])
    sky = float(rng.uniform(20_000, 60_000)) if overcast else C.SKY_LUX
    white = float(np.exp(rng.uniform(np.log(150), np.log(900))))
    exposure = C.exposure_for_white_level(white, scene, sky)
    srng = np.random.default_rng([seed, 7200])
    strobe = float(srng.uniform(*STROBE_LEVEL)) if srng.random() < STROBE_SHARE else 0.0
    at_canopy = STROBE_DN_PER_S * (STROBE_REFERENCE_M / scene.params["camera_height_m"]) ** 2
    overlap = min(exposure, strobe * white / at_canopy)
    out = StereoRenderer(scene, rig).render(0.0, exposure, strobe_overlap_s=overlap,
                                            ambient=AMBIENT_DN_PER_S * sky / C.REFERENCE_LUX, noise_seed=seed)
    cond = {"seed": int(seed), "spikes": sp, "overcast": bool(overcast), "white_dn": white, "strobe": strobe,
            "camera_height_m": float(scene.params["camera_height_m"]),
            "saturated_share": float((out.left.image.max(axis=2) >= 255).mean())}
    return cond, out, Rectifier.from_calibration(rig.calibration)


class _Pair:
    """The parts of a stereo render the training uses (so that they can be cached)."""

    def __init__(self, left, right, labels):
        self.left, self.right, self.labels = left, right, labels


def training_pairs(seeds=TRAIN_SEEDS, size=SIZE, spikes: bool | None = None, cache: Path | None = None):
    """Yield (conditions, pair with left / right / labels, rectifier); renders kept in ``cache`` if given."""
    import json

    from analysis.stereo import Rectifier
    from hil_sim import canopy as C

    for seed in seeds:
        f = None if cache is None else Path(cache) / f"canopy-{seed}-{size[0]}x{size[1]}-{spikes}.npz"
        if f is not None and f.exists():
            d = np.load(f)
            cond = json.loads(str(d["cond"]))
            rig = C.nadir_rig(size[0], size[1], cond["camera_height_m"])
            yield cond, _Pair(d["left"], d["right"], d["labels"]), Rectifier.from_calibration(rig.calibration)
            continue
        cond, out, rect = _render(seed, size, spikes)
        pair = _Pair(out.left.image, out.right.image, out.left.labels)
        if f is not None:
            f.parent.mkdir(parents=True, exist_ok=True)
            np.savez(f, left=pair.left, right=pair.right, labels=pair.labels, cond=json.dumps(cond))
        yield cond, pair, rect


def looks_of(cond: dict, pair, n: int = LOOKS):
    """[(rgb, labels)]: the left image as rendered and under n appearances (deterministic in the seed)."""
    from hil_sim import appearance

    rng = np.random.default_rng([cond["seed"], 7300])
    out = [(pair.left, pair.labels)]
    for _ in range(n):
        img, lab, _ = appearance.randomise(pair.left, pair.labels, rng, cond["white_dn"])
        out.append((img, lab))
    return out


class _HeightTap:
    """Stands in for the 3-class model in CanopyPairAnalyzer to catch the height map it is given."""

    height_map = None

    def labels(self, rgb, height_map, where=None, stride=1):
        self.height_map = np.array(height_map)
        return np.where(where, segment.LEAF, segment.SOIL).astype(np.uint8)


def train_svm(pairs, rng, info) -> segment.SvmSegmenter:
    images = [im for cond, pair, _ in pairs for im in looks_of(cond, pair)]
    per_image = (SVM_PIXELS - GUARD_PIXELS) // len(images) + 1
    rgb, plant = [], []
    for img, lab in images:
        pick = rng.choice(lab.size, per_image, replace=False)
        rgb.append(img.reshape(-1, 3)[pick])
        plant.append(L.is_plant(lab.ravel()[pick]))
    rgb.append(guard_colours(GUARD_PIXELS, rng))
    plant.append(np.zeros(GUARD_PIXELS, bool))
    rgb, plant = np.concatenate(rgb), np.concatenate(plant)
    return segment.SvmSegmenter.train(rgb, plant, n_pixels=len(plant), C=SVM_C, gamma=SVM_GAMMA, lut_bits=LUT_BITS,
                                      info={**info, "images": len(images), "looks_per_render": LOOKS,
                                            "guard_pixels": GUARD_PIXELS})


def train_three(pairs, svm, rng, info) -> segment.ThreeClassSegmenter:
    from analysis.canopy.pair import CanopyPairAnalyzer

    feats, classes = [], []
    for cond, pair, rect in pairs:
        if not cond["spikes"]:
            continue
        tap = _HeightTap()
        res = CanopyPairAnalyzer(rect, svm=svm, three=tap).analyze(pair.left, pair.right)
        if tap.height_map is None:
            continue
        (m1, m2), _ = rect.maps
        truth = segment.three_class_truth(cv2.remap(pair.labels, m1, m2, cv2.INTER_NEAREST)).ravel()
        f = segment.three_class_features(res["left"], tap.height_map)
        plants, soil = np.flatnonzero(truth != segment.SOIL), np.flatnonzero(truth == segment.SOIL)
        spike = np.flatnonzero(truth == segment.SPIKE_CLASS)
        sel = np.concatenate([rng.choice(plants, PLANT_PER_IMAGE, replace=False),
                              rng.choice(soil, min(len(soil), PLANT_PER_IMAGE // 4), replace=False),
                              rng.choice(spike, min(len(spike), int(PLANT_PER_IMAGE * SPIKE_EXTRA)), replace=False)])
        feats.append(f[sel])
        classes.append(truth[sel])
    X, y = np.concatenate(feats), np.concatenate(classes)
    return segment.ThreeClassSegmenter.train(X, y, n_pixels=len(y), n_components=100, C=10.0, gamma=THREE_GAMMA,
                                             info={**info, "renders": len(feats)})


def unbiased_threshold(svm: segment.SvmSegmenter, seeds=THRESHOLD_SEEDS) -> float:
    """The decision threshold at which the unfiltered mask has as many plant pixels as the truth over the
    canopy benchmark's tuning plots as rendered: the gap fraction counts that mask, so its share must be
    unbiased (an SVM fitted to a mix of looks draws its boundary for the mix, not for the rendered look)."""
    from tests.bench.bench_canopy import plot, render_pair

    bits = int(np.log2(svm.decision.shape[0]))
    values, n_plant = [], 0
    for seed in seeds:
        scene, rig, c = plot(seed, SIZE)
        out = render_pair(scene, rig, c["white_dn"], seed)
        q = out.left.image >> (8 - bits)
        dec = svm.decision[q[..., 0], q[..., 1], q[..., 2]]
        values.append(dec[segment.leaf_coloured(out.left.image)])
        n_plant += int(L.is_plant(out.left.labels).sum())
    v = np.sort(np.concatenate(values))[::-1]
    return float(v[min(n_plant, len(v) - 1)])


def validate(svm: segment.SvmSegmenter, cache: Path | None = None, seeds=VALIDATION_SEEDS) -> dict:
    """Pixel accuracy, precision and recall of a 2-class model on renders of seeds it never saw, as rendered
    and under two drawn appearances each."""
    rows = {"rendered": [], "looks": []}
    for cond, pair, _ in training_pairs(seeds, cache=cache):
        for k, (img, lab) in enumerate(looks_of({**cond, "seed": cond["seed"] + 50_000}, pair)):
            truth, m = L.is_plant(lab), svm.plant_mask(img)
            rows["rendered" if k == 0 else "looks"].append(
                ((m == truth).mean(), (m & truth).sum(), m.sum(), truth.sum()))
    out = {}
    for k, r in rows.items():
        a = np.array(r, float)
        out[k] = {"accuracy": float(a[:, 0].mean()), "precision": float(a[:, 1].sum() / max(a[:, 2].sum(), 1)),
                  "recall": float(a[:, 1].sum() / a[:, 3].sum())}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.train_canopy_segmenter", description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, help="keep the renders here (and reuse them)")
    ap.add_argument("--out-dir", type=Path, help="write the models here instead of analysis/models")
    ap.add_argument("--validate", type=Path, nargs="?", const=segment.SVM_MODEL, metavar="MODEL",
                    help="only score a 2-class model (default the shipped one) on the validation seeds")
    ap.add_argument("--svm-only", action="store_true", help="train the 2-class model only")
    ap.add_argument("--three-only", action="store_true",
                    help="train the 3-class model only, on the 2-class model already in the output folder")
    args = ap.parse_args(argv)
    if args.validate:
        for k, v in validate(segment.SvmSegmenter.load(args.validate), args.cache).items():
            print(f"{args.validate} {k}: " + ", ".join(f"{n} {x:.4f}" for n, x in v.items()))
        return 0
    out_dir = args.out_dir or segment.MODEL_DIR
    rng = np.random.default_rng(0)
    pairs = list(training_pairs(cache=args.cache))
    conds = [c for c, _, _ in pairs]
    info = {"training": "tests/train_canopy_segmenter.py", "train_seeds": [TRAIN_SEEDS.start, TRAIN_SEEDS.stop - 1],
            "spike_seeds_3class": [SPIKE_SEEDS.start, SPIKE_SEEDS.stop - 1], "appearance": "hil_sim/appearance.py",
            "renders": len(conds), "size": list(SIZE),
            "saturated_share_range": [min(c["saturated_share"] for c in conds), max(c["saturated_share"] for c in conds)]}
    if args.three_only:
        svm = segment.SvmSegmenter.load(out_dir / segment.SVM_MODEL.name)
    else:
        svm = train_svm(pairs, rng, info)
        svm = svm.with_threshold(unbiased_threshold(svm))
        svm.info["threshold_seeds"] = [THRESHOLD_SEEDS.start, THRESHOLD_SEEDS.stop - 1]
        svm.save(out_dir / segment.SVM_MODEL.name)
        print(f"2-class SVM: validation {svm.info['validation_accuracy']:.4f} (at 0), {svm.info['support_vectors']} "
              f"support vectors, threshold {svm.info['threshold']:.3f} -> {out_dir / segment.SVM_MODEL.name}", flush=True)
    if args.svm_only:
        return 0
    spike_pairs = pairs + list(training_pairs(SPIKE_SEEDS, spikes=True, cache=args.cache))
    three = train_three(spike_pairs, svm, np.random.default_rng(1), info)  # its own draws: --three-only alike
    three.save(out_dir / segment.THREE_CLASS_MODEL.name)
    print(f"3-class ECOC: validation {three.info['validation_accuracy']:.4f} -> {out_dir / segment.THREE_CLASS_MODEL.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
