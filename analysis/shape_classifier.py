"""Paper 003's leaf shape classes (mosaic, semi-mosaic, round) from a leaf's 19 shape traits, as `phenorig analyze` runs it.

The shipped model (``analysis/models/leaf_shape_svm.json``, written by
``tests/train_leaf_shape.py``) is paper 003's best classifier: an SVM with
LIBSVM's polynomial kernel (gamma 1.5, C 2, degree 3, coef0 0) on the traits
scaled to [0, 1] by the training set's ranges (analysis.leaf_shape.make_classifier's
"svm"). It is stored as its support vectors and coefficients and evaluated
here with numpy, one-against-one votes as LIBSVM does, so the analysis needs
no fitting and no pickled objects.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from protocol.errors import UserError
from protocol.shape_traits import CLASSES, FEATURES

from .traits import Trait

MODEL = Path(__file__).with_name("models") / "leaf_shape_svm.json"
METHOD_ID = "svm_poly3_g1.5_c2"


class ShapeClassifier:
    """One-against-one polynomial-kernel SVM over the 19 traits (FEATURES order)."""

    def __init__(self, classes, data_min, data_scale, support, n_support, dual_coef, intercept, gamma, coef0,
                 degree, info=None):
        self.classes = tuple(classes)
        self.data_min, self.data_scale = np.asarray(data_min, float), np.asarray(data_scale, float)
        self.support = np.asarray(support, float)
        self.n_support = np.asarray(n_support, int)
        self.dual_coef = np.asarray(dual_coef, float)
        self.intercept = np.asarray(intercept, float)
        self.gamma, self.coef0, self.degree = float(gamma), float(coef0), int(degree)
        self.info = info or {}

    @classmethod
    def train(cls, X: np.ndarray, y, classes, info: dict | None = None) -> "ShapeClassifier":
        from .leaf_shape import make_classifier

        y = np.asarray(y)
        index = np.array([list(classes).index(c) for c in y])
        pipe = make_classifier("svm").fit(np.asarray(X, float), index)
        scaler, svc = pipe[0], pipe[-1]
        return cls([classes[int(c)] for c in svc.classes_], scaler.min_, scaler.scale_, svc.support_vectors_,
                   svc.n_support_, svc.dual_coef_, svc.intercept_, svc._gamma, svc.coef0, svc.degree, info)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Class index (into ``classes``) of each row of trait vectors."""
        Z = np.atleast_2d(np.asarray(X, float)) * self.data_scale + self.data_min
        K = (self.gamma * Z @ self.support.T + self.coef0) ** self.degree
        starts = np.concatenate([[0], np.cumsum(self.n_support)])
        n = len(self.classes)
        votes = np.zeros((len(Z), n), int)
        k = 0
        for i in range(n):
            for j in range(i + 1, n):
                si, sj = slice(starts[i], starts[i + 1]), slice(starts[j], starts[j + 1])
                d = K[:, si] @ self.dual_coef[j - 1, si] + K[:, sj] @ self.dual_coef[i, sj] + self.intercept[k]
                votes[:, i] += d > 0
                votes[:, j] += d <= 0
                k += 1
        return np.argmax(votes, axis=1)  # ties to the lower index, as LIBSVM

    def trait_rows(self, leaves: list, names: list[str], sample: str) -> list:
        """``leaf_shape_class`` rows (an index into CLASSES) of the seedling analysis' leaves that have shape
        traits (``leaf["shape"]``), and the plant's: the class with the most leaf area."""
        shaped = [(lf, name) for lf, name in zip(leaves, names) if lf.get("shape")]
        X = np.array([[lf["shape"][k] for k in FEATURES] for lf, _ in shaped]).reshape(-1, len(FEATURES))
        ok = np.isfinite(X).all(axis=1)
        if not ok.any():
            return []
        legend = ", ".join(f"{i} {c}" for i, c in enumerate(CLASSES))
        method = f"paper 003 shape class ({METHOD_ID}, {MODEL.name}) of the leaf's 19 traits: {legend}"
        rows, area = [], {}
        for (lf, name), c in zip([s for s, good in zip(shaped, ok) if good], self.predict(X[ok])):
            k = CLASSES.index(self.classes[int(c)])
            rows.append(Trait(f"{sample}/{name}", "leaf_shape_class", float(k), "1", method))
            area[k] = area.get(k, 0.0) + lf["area"]
        rows.append(Trait(f"{sample}/plant", "leaf_shape_class", float(max(area, key=area.get)), "1",
                          f"the leaf shape class with the most leaf area ({METHOD_ID}): {legend}"))
        return rows

    def save(self, path: str | Path = MODEL) -> None:
        data = {**self.info, "features": list(FEATURES), "classes": list(self.classes),
                "data_min": self.data_min.tolist(), "data_scale": self.data_scale.tolist(),
                "support": self.support.tolist(), "n_support": self.n_support.tolist(),
                "dual_coef": self.dual_coef.tolist(), "intercept": self.intercept.tolist(),
                "gamma": self.gamma, "coef0": self.coef0, "degree": self.degree}
        Path(path).write_text(json.dumps(data) + "\n")

    @classmethod
    def load(cls, path: str | Path = MODEL) -> "ShapeClassifier":
        try:
            d = json.loads(Path(path).read_text())
            if tuple(d.pop("features")) != FEATURES:
                raise ValueError("its traits are not the 19 of protocol.shape_traits")
            keys = ("classes", "data_min", "data_scale", "support", "n_support", "dual_coef", "intercept", "gamma",
                    "coef0", "degree")
            args = [d.pop(k) for k in keys]
        except (OSError, ValueError, KeyError) as e:
            raise UserError(f"{path}: not a leaf shape model ({e})") from None
        return cls(*args, info=d)
