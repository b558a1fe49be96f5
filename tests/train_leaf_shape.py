"""Regenerate the shipped leaf shape model from the generator's flat blades (deterministic seeds).

    .venv/bin/python -m tests.train_leaf_shape        (~30 s on 2 cores)

Writes analysis/models/leaf_shape_svm.json: paper 003's SVM on the 19 traits of
200 flat blades per class (hil_sim.seedlings.blade_outline, seeds [TRAIN_SEED, class, i]),
each turned to a random angle and rasterised at paper 003's 0.2188 mm/px. The
benchmark scores the model on the leaves the stereo pipeline measures in
seedling scenes it never trained on (tests/bench/bench_seedling.py).
"""

from __future__ import annotations

import math

import numpy as np

TRAIN_SEED = 9300  # never a benchmark's or a test's seed
PER_CLASS = 200
PIXEL_M = 0.2188e-3


def flat_leaves(per_class: int, seed: int, pixel_m: float = PIXEL_M):
    """Trait vectors and classes of flat simulated blades of the three classes, rasterised at pixel_m, any
    orientation."""
    from analysis import leaf_shape as ls
    from hil_sim.seedlings import blade_outline

    X, y = [], []
    for ci, cls in enumerate(ls.CLASSES):
        for i in range(per_class):
            rng = np.random.default_rng([seed, ci, i])
            b = blade_outline(rng, cls, rng.uniform(0.035, 0.085))
            a = rng.uniform(0, 2 * np.pi)
            R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            mask, _ = ls.Outline(b["outer"] @ R.T, [h @ R.T for h in b["holes"]]).rasterise(pixel_m)
            X.append(ls.trait_vector(ls.mask_traits(mask, pixel_m)))
            y.append(cls)
    return np.array(X), np.array(y)


def main() -> None:
    from analysis.leaf_shape import CLASSES
    from analysis.shape_classifier import MODEL, ShapeClassifier

    X, y = flat_leaves(PER_CLASS, TRAIN_SEED)
    model = ShapeClassifier.train(X, y, CLASSES, info={
        "kind": "paper 003 SVM, LIBSVM polynomial kernel", "train_seed": TRAIN_SEED, "leaves_per_class": PER_CLASS,
        "pixel_m": PIXEL_M, "trained_on": "flat generator blades (hil_sim.seedlings.blade_outline)"})
    model.info["train_accuracy"] = float(np.mean(np.array(CLASSES)[model.predict(X)] == y))
    model.save(MODEL)
    print(f"wrote {MODEL}: {len(model.support)} support vectors, training accuracy {model.info['train_accuracy']:.3f}")


if __name__ == "__main__":
    main()
