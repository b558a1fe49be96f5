"""Paper 003's 19 leaf shape traits on shapes with exact answers, and its three classifiers."""

import math

import numpy as np
import pytest

from analysis import leaf_shape as ls


def circle(r, n=2000, centre=(0.0, 0.0)):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([centre[0] + r * np.cos(t), centre[1] + r * np.sin(t)])


def rect(w, h):
    return np.array([[0, 0], [w, 0], [w, h], [0, h]], float)


def test_disc():
    r = 0.02
    t = ls.polygon_traits(ls.Outline(circle(r)))
    for k in ("aa", "ac", "pc", "s", "e", "ff"):
        assert t[k] == pytest.approx(1.0, abs=2e-5), k
    assert t["r"] == pytest.approx(math.pi / 4, rel=1e-4)
    assert t["par"] == pytest.approx(2 / r, rel=1e-4)
    assert t["c"] == pytest.approx(1.0, abs=0.01)
    assert t["sfd"] == pytest.approx(1.0, abs=0.12)  # a smooth curve
    for k in ("nic", "apic", "aaic", "tni", "eni", "adi", "adei", "ave"):
        assert t[k] == 0.0, k


def test_square_and_rectangle():
    a = 0.03
    t = ls.polygon_traits(ls.Outline(rect(a, a)))
    assert t["aa"] == pytest.approx(1.0) and t["r"] == pytest.approx(1.0) and t["e"] == pytest.approx(1.0)
    assert t["s"] == pytest.approx(math.pi / 4) and t["ff"] == pytest.approx(math.pi / 4)
    assert t["par"] == pytest.approx(4 / a)
    assert t["c"] == pytest.approx(1 / math.sqrt(2), rel=0.005)
    assert t["sfd"] == pytest.approx(1.0, abs=1e-9) and t["ifd"] == pytest.approx(2.0, abs=1e-9)
    t = ls.polygon_traits(ls.Outline(rect(0.06, 0.02)))
    assert t["aa"] == pytest.approx(3.0) and t["e"] == pytest.approx(3.0)  # rectangle: axis ratio = side ratio
    assert t["c"] == pytest.approx(0.01 / math.hypot(0.03, 0.01), rel=0.005)


def test_rotated_ellipse():
    th = np.linspace(0, 2 * np.pi, 3000, endpoint=False)
    pts = np.column_stack([0.03 * np.cos(th), 0.01 * np.sin(th)])
    a = math.radians(33)
    pts = pts @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]).T
    t = ls.polygon_traits(ls.Outline(pts))
    assert t["aa"] == pytest.approx(3.0, rel=1e-3)
    assert t["e"] == pytest.approx(3.0, rel=1e-4)
    assert t["r"] == pytest.approx(math.pi / 4, rel=2e-3)
    assert t["c"] == pytest.approx(1 / 3, rel=0.01)
    # Ramanujan's perimeter of an ellipse
    A, B = 0.03, 0.01
    P = math.pi * (3 * (A + B) - math.sqrt((3 * A + B) * (A + 3 * B)))
    assert t["ff"] == pytest.approx(4 * math.pi * math.pi * A * B / P**2, rel=1e-4)


def test_holes():
    a, r = 0.04, 0.003
    holes = [circle(r, 400, (0.01, 0.02)), circle(r, 400, (0.03, 0.02))]  # symmetric: the box stays the square's
    t = ls.polygon_traits(ls.Outline(rect(a, a), holes))
    assert t["nic"] == 2
    assert t["apic"] == pytest.approx(2 * math.pi * r, rel=1e-4)
    assert t["aaic"] == pytest.approx(math.pi * r * r, rel=1e-4)
    assert t["r"] == pytest.approx(1 - 2 * math.pi * r * r / a**2, rel=1e-4)
    # a speck below the noise threshold is not a cavity
    t = ls.polygon_traits(ls.Outline(rect(a, a), [circle(0.0003, 50, (0.02, 0.02))]))
    assert t["nic"] == 0


def notched_square(a, depths_by_side):
    """Square with one triangular notch (base a/4) at the middle of some sides, depth given."""
    corners = rect(a, a)
    pts = []
    for i in range(4):
        p, q = corners[i], corners[(i + 1) % 4]
        pts.append(p)
        d = depths_by_side.get(i)
        if d:
            u = (q - p) / a
            n = np.array([-u[1], u[0]])  # inward normal of a counter-clockwise square
            m = (p + q) / 2
            pts += [m - u * a / 8, m + n * d, m + u * a / 8]
    return np.array(pts)


def test_indents():
    a = 0.04
    t = ls.polygon_traits(ls.Outline(notched_square(a, {0: 0.1 * a, 2: 0.4 * a})))
    assert t["tni"] == 2
    assert t["eni"] == 1  # effectiveness 0.2 and 0.8: only the deep one counts
    assert t["adi"] == pytest.approx(0.25 * a)
    assert t["adei"] == pytest.approx(0.4 * a)
    assert t["ave"] == pytest.approx(0.5)
    assert t["ac"] == pytest.approx(1 - (a / 4 * 0.5 * a / 2) / a**2)  # two notches of area base*depth/2
    assert t["aa"] == pytest.approx(1.0)


def test_mask_path_matches_polygon():
    """A rasterised leaf-like outline gives the polygon's traits within a pixel's worth."""
    t = np.linspace(0, 2 * np.pi, 1500, endpoint=False)
    r = 0.025 * (1 + 0.25 * np.cos(3 * t))  # three lobes, sinuses 0.5 r deep
    outline = ls.Outline(np.column_stack([r * np.cos(t), 0.8 * r * np.sin(t)]), [circle(0.002, 200, (0.01, 0.0))])
    exact = ls.polygon_traits(outline)
    px = 0.2e-3
    mask, _ = outline.rasterise(px)
    meas = ls.mask_traits(mask, px)
    for k in ("aa", "r", "ac", "pc", "s", "e", "ff", "c", "sfd", "ifd"):
        assert meas[k] == pytest.approx(exact[k], rel=0.015), k
    assert meas["par"] == pytest.approx(exact["par"], rel=0.015)
    assert meas["nic"] == exact["nic"] == 1
    assert meas["aaic"] == pytest.approx(exact["aaic"], rel=0.1)
    assert meas["tni"] == exact["tni"] == 3 and meas["eni"] == exact["eni"]
    assert meas["adi"] == pytest.approx(exact["adi"], rel=0.03)


def test_empty_mask_is_an_error():
    with pytest.raises(ValueError):
        ls.mask_traits(np.zeros((10, 10), bool), 1e-4)


def test_wilks_lambda_single_variable():
    """For one variable Wilks' lambda is SS_within / SS_total, and F to enter is the one-way ANOVA F."""
    rng = np.random.default_rng(0)
    y = np.repeat([0, 1, 2], 40)
    x = rng.normal(size=120) + 0.8 * y
    W, T = ls.StepwiseLDA._sscp(x[:, None], y)
    ssw = sum(((x[y == c] - x[y == c].mean()) ** 2).sum() for c in range(3))
    sst = ((x - x.mean()) ** 2).sum()
    assert ls.StepwiseLDA.wilks(W, T, [0]) == pytest.approx(ssw / sst)
    from scipy.stats import f_oneway

    noise = rng.normal(size=(120, 3))
    sda = ls.StepwiseLDA().fit(np.column_stack([noise[:, 0], x, noise[:, 1:]]), y)
    assert sda.history[0][:2] == ("enter", 1)
    assert sda.history[0][2] == pytest.approx(f_oneway(*(x[y == c] for c in range(3))).statistic)


def test_stepwise_selects_the_informative_variables():
    rng = np.random.default_rng(2)
    n = 300
    y = rng.integers(0, 3, n)
    X = rng.normal(size=(n, 8))
    X[:, 2] += 1.5 * (y == 1)
    X[:, 5] += 1.5 * (y == 2)
    X[:, 6] = X[:, 2] + 0.01 * rng.normal(size=n)  # a near-copy adds nothing once x2 is in
    sda = ls.StepwiseLDA().fit(X, y)
    chosen = set(sda.selected_.tolist())
    assert {5} <= chosen and len(chosen & {2, 6}) == 1
    assert len(chosen) <= 4
    assert sda.score(X, y) > 0.6  # the classes overlap (1.5 sd apart): chance is 1/3


def leaf_dataset(per_class, seed=0):
    from hil_sim.seedlings import blade_outline

    X, y = [], []
    for ci, cls in enumerate(ls.CLASSES):
        for i in range(per_class):
            rng = np.random.default_rng([seed, ci, i])
            b = blade_outline(rng, cls, rng.uniform(0.035, 0.08))
            X.append(ls.trait_vector(ls.polygon_traits(ls.Outline(b["outer"], b["holes"]))))
            y.append(cls)
    return np.array(X), np.array(y)


def test_classifiers_on_simulated_leaves():
    X, y = leaf_dataset(24)
    res = ls.evaluate_classifiers(X, y, n_trees=60, cv_folds=4)
    for name in ("svm", "rf", "sda"):
        assert res[name]["test_accuracy"] > 0.75, (name, res[name])
        assert res[name]["cv_accuracy"] > 0.75, (name, res[name])
    assert res["n_train"] == 36 and res["n_test"] == 36
    assert set(res["sda"]["selected"]) <= set(ls.FEATURES)


def test_unknown_classifier():
    with pytest.raises(ValueError):
        ls.make_classifier("knn")
