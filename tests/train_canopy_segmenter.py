"""Regenerate the shipped canopy segmentation models from simulator renders (deterministic seeds).

    .venv/bin/python -m tests.train_canopy_segmenter        (~10 min on 2 cores)

Writes analysis/models/segment_svm.json (soil / plant SVM as a colour table) and
analysis/models/segment_3class.json (soil / leaf / spike ECOC). Training seeds 9000..9023 are never
used by the tests or the benchmark (which use seeds < 1000), so accuracies reported there are on
unseen plots.

The renders are what the canopy pipeline sees: stereo pairs at the benchmark's 1280x1024 under
hil_sim.canopy.training_renders' conditions (sun 25..70 deg, any azimuth, a quarter overcast, white
level 150..900 DN). The 2-class SVM learns from the camera's own pixels (the pipeline classifies
before rectifying), drawn uniformly so that the soil / plant share is the images' own (accuracy
counts every pixel). The 3-class model learns from the rectified left image with the height map the
pipeline computes from stereo (not the simulator's exact heights: the model must know their noise
and holes), on plant pixels mostly (inside the 2-class mask only leaf and spike remain to separate).
Hyperparameters were chosen by 2-fold cross-validation over these seeds (by seed, never on the
benchmark's).
"""

from __future__ import annotations

import cv2
import numpy as np

from analysis import segment
from protocol import labels as L

TRAIN_SEEDS = range(9000, 9024)
SPIKE_SEEDS = range(9100, 9112)  # more plots at flowering, for the 3-class model only (the same conditions, spikes)
SIZE = (1280, 1024)
SVM_PIXELS = 10_000  # drawn over all renders, 70 % training / 30 % validation
SVM_C, SVM_GAMMA, LUT_BITS = 10.0, 10.0, 7
PLANT_PER_IMAGE, SPIKE_EXTRA = 3000, 0.5  # 3-class: plant pixels per render, extra spike pixels (share of that)
THREE_GAMMA = 0.1 / 9  # RBF gamma on the 9 standardised features (cross-validated: 1/9 and 3/9 were worse)


def training_pairs(seeds=TRAIN_SEEDS, size=SIZE, spikes: bool | None = None):
    """Yield (conditions, render, rectifier) under the conditions of hil_sim.canopy.training_renders."""
    from analysis.stereo import Rectifier
    from hil_sim import canopy as C
    from hil_sim.render import AMBIENT_DN_PER_S, StereoRenderer

    for seed in seeds:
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
        out = StereoRenderer(scene, rig).render(0.0, C.exposure_for_white_level(white, scene, sky),
                                                strobe_overlap_s=0.0, ambient=AMBIENT_DN_PER_S * sky / C.REFERENCE_LUX,
                                                noise_seed=seed)
        cond = {"seed": int(seed), "spikes": sp, "overcast": bool(overcast), "white_dn": white,
                "saturated_share": float((out.left.image.max(axis=2) >= 255).mean())}
        yield cond, out, Rectifier.from_calibration(rig.calibration)


class _HeightTap:
    """Stands in for the 3-class model in CanopyPairAnalyzer to catch the height map it is given."""

    height_map = None

    def labels(self, rgb, height_map, where=None, stride=1):
        self.height_map = np.array(height_map)
        return np.where(where, segment.LEAF, segment.SOIL).astype(np.uint8)


def main() -> int:
    from analysis.canopy.pair import CanopyPairAnalyzer

    rng = np.random.default_rng(0)
    pairs = list(training_pairs())
    conds = [c for c, _, _ in pairs]
    info = {"training": "tests/train_canopy_segmenter.py", "train_seeds": [TRAIN_SEEDS.start, TRAIN_SEEDS.stop - 1],
            "spike_seeds_3class": [SPIKE_SEEDS.start, SPIKE_SEEDS.stop - 1],
            "renders": len(conds), "size": list(SIZE),
            "saturated_share_range": [min(c["saturated_share"] for c in conds), max(c["saturated_share"] for c in conds)]}
    per_image = SVM_PIXELS // len(pairs) + 1
    rgb, plant = [], []
    for _, out, _ in pairs:
        pick = rng.choice(out.left.labels.size, per_image, replace=False)
        rgb.append(out.left.image.reshape(-1, 3)[pick])
        plant.append(L.is_plant(out.left.labels.ravel()[pick]))
    svm = segment.SvmSegmenter.train(np.concatenate(rgb), np.concatenate(plant), n_pixels=SVM_PIXELS, C=SVM_C,
                                     gamma=SVM_GAMMA, lut_bits=LUT_BITS, info=info)
    svm.save()
    print(f"2-class SVM: validation {svm.info['validation_accuracy']:.4f}, {svm.info['support_vectors']} support "
          f"vectors -> {segment.SVM_MODEL}", flush=True)

    feats, classes = [], []
    for cond, out, rect in pairs + list(training_pairs(SPIKE_SEEDS, spikes=True)):
        if not cond["spikes"]:
            continue
        tap = _HeightTap()
        res = CanopyPairAnalyzer(rect, svm=svm, three=tap).analyze(out.left.image, out.right.image)
        (m1, m2), _ = rect.maps
        truth = segment.three_class_truth(cv2.remap(out.left.labels, m1, m2, cv2.INTER_NEAREST)).ravel()
        f = segment.three_class_features(res["left"], tap.height_map)
        plants, soil = np.flatnonzero(truth != segment.SOIL), np.flatnonzero(truth == segment.SOIL)
        spike = np.flatnonzero(truth == segment.SPIKE_CLASS)
        sel = np.concatenate([rng.choice(plants, PLANT_PER_IMAGE, replace=False),
                              rng.choice(soil, min(len(soil), PLANT_PER_IMAGE // 4), replace=False),
                              rng.choice(spike, min(len(spike), int(PLANT_PER_IMAGE * SPIKE_EXTRA)), replace=False)])
        feats.append(f[sel])
        classes.append(truth[sel])
    y = np.concatenate(classes)
    three = segment.ThreeClassSegmenter.train(np.concatenate(feats), y, n_pixels=len(y), n_components=100, C=10.0,
                                              gamma=THREE_GAMMA, info={**info, "renders": len(feats)})
    three.save()
    print(f"3-class ECOC: validation {three.info['validation_accuracy']:.4f} -> {segment.THREE_CLASS_MODEL}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
