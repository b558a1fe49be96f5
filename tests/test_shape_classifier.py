"""The shipped leaf shape classifier (analysis/shape_classifier.py): the same votes as scikit-learn's SVM."""

import numpy as np
import pytest

from analysis.leaf_shape import CLASSES, make_classifier
from analysis.shape_classifier import MODEL, ShapeClassifier
from protocol.errors import UserError
from protocol.shape_traits import FEATURES
from tests.train_leaf_shape import flat_leaves


@pytest.fixture(scope="module")
def leaves():
    return flat_leaves(12, seed=1), flat_leaves(8, seed=2)


def test_numpy_votes_equal_sklearns_predictions(leaves, tmp_path):
    (X, y), (Xt, yt) = leaves
    model = ShapeClassifier.train(X, y, CLASSES)
    reference = make_classifier("svm").fit(X, [CLASSES.index(c) for c in y])
    assert np.array_equal(model.predict(Xt), reference.predict(Xt))
    assert np.array_equal(model.predict(X), reference.predict(X))
    model.save(tmp_path / "m.json")
    again = ShapeClassifier.load(tmp_path / "m.json")
    assert np.array_equal(again.predict(Xt), model.predict(Xt)) and again.classes == CLASSES


def test_shipped_model_loads_and_classifies_unseen_flat_leaves(leaves):
    _, (Xt, yt) = leaves
    model = ShapeClassifier.load(MODEL)
    assert model.classes == CLASSES and model.info["train_seed"] not in (1, 2)
    pred = np.array(CLASSES)[model.predict(Xt)]
    assert np.mean(pred == yt) > 0.8  # flat outlines of seeds it never saw


def test_a_bad_model_file_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"features": ["aa"]}')
    with pytest.raises(UserError, match=r"bad.json: not a leaf shape model \(its traits are not the 19") as e:
        ShapeClassifier.load(bad)
    assert "\n" not in str(e.value)
    assert len(FEATURES) == 19
