"""Regenerate the shipped canopy segmentation models from simulator renders (deterministic seeds).

    .venv/bin/python -m tests.train_canopy_segmenter

Writes analysis/models/segment_svm.json (soil / plant SVM as a colour table) and
analysis/models/segment_3class.json (soil / leaf / spike ECOC). Training seeds 9000..9023 are never
used by the tests or the benchmark (which use seeds < 1000), so accuracies reported there are on
unseen plots.
"""

from __future__ import annotations

import numpy as np

from analysis import segment
from hil_sim.canopy import training_renders
from protocol import labels as L

TRAIN_SEEDS = range(9000, 9024)


def collect(seeds=TRAIN_SEEDS, size=(640, 512), per_image: int = 4000, seed: int = 0):
    """Pixels (RGB, plant truth) and 3-class features and truth, sampled evenly from every render."""
    rng = np.random.default_rng(seed)
    rgb, plant, feats, classes, conds = [], [], [], [], []
    for r in training_renders(seeds, size):
        flat_rgb = r["rgb"].reshape(-1, 3)
        lab = r["labels"].ravel()
        pick = rng.choice(len(lab), per_image, replace=False)
        rgb.append(flat_rgb[pick])
        plant.append(L.is_plant(lab[pick]))
        f = segment.three_class_features(r["rgb"], r["heights"])
        truth3 = segment.three_class_truth(r["labels"]).ravel()
        spike = np.flatnonzero(truth3 == segment.SPIKE_CLASS)
        other = rng.choice(len(lab), per_image, replace=False)
        extra = rng.choice(spike, min(len(spike), per_image // 4), replace=False) if len(spike) else np.zeros(0, int)
        sel = np.concatenate([other, extra])  # spikes are rare: some extra spike pixels
        feats.append(f[sel])
        classes.append(truth3[sel])
        conds.append(r["conditions"])
    return (np.concatenate(rgb), np.concatenate(plant), np.concatenate(feats), np.concatenate(classes), conds)


def main() -> int:
    rgb, plant, feats, classes, conds = collect()
    info = {"training": "tests/train_canopy_segmenter.py", "train_seeds": [TRAIN_SEEDS.start, TRAIN_SEEDS.stop - 1],
            "renders": len(conds), "saturated_share_range": [min(c["saturated_share"] for c in conds),
                                                             max(c["saturated_share"] for c in conds)]}
    svm = segment.SvmSegmenter.train(rgb, plant, n_pixels=10_000, info=info)
    svm.save()
    three = segment.ThreeClassSegmenter.train(feats, classes, n_pixels=5000, info=info)
    three.save()
    print(f"2-class SVM: validation {svm.info['validation_accuracy']:.4f}, {svm.info['support_vectors']} support vectors "
          f"-> {segment.SVM_MODEL}")
    print(f"3-class ECOC: validation {three.info['validation_accuracy']:.4f} -> {segment.THREE_CLASS_MODEL}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
