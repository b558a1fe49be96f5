"""Paper 003's 19 leaf shape traits measured on a leaf outline, and its three leaf shape classifiers.

Traits (defined in protocol.shape_traits) come from a leaf outline (an outer
polygon and its holes, in metres, the leaf lying flat) or from a binary leaf
mask with its pixel size, which is turned into that outline first. The filled
leaf of ``ifd`` comes from a raster of the outline, ``RASTER_CELLS`` across its
short side; the inscribed circle is found on that raster and refined against
the outline itself.

Classifiers (``make_classifier``): SVM (LIBSVM's polynomial kernel, gamma 1.5,
C 2, features scaled to [0, 1], as the paper's GA chose), random forest (1000
trees, defaults otherwise) and stepwise discriminant analysis (``StepwiseLDA``:
SPSS's forward stepwise Wilks' lambda selection with F to enter 3.84 and F to
remove 2.71, then linear discriminant analysis on the chosen traits).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import ConvexHull, cKDTree
from sklearn.base import BaseEstimator, ClassifierMixin

from protocol.shape_traits import (  # noqa: F401 - the definitions, re-exported for the measurement's callers
    BOX_FRACTIONS,
    CLASSES,
    EFFECTIVE_INDENT,
    FEATURES,
    ISOTROPIC,
    MIN_HOLE_AREA_M2,
    MIN_INDENT,
    UNITS,
    ShapeQuantities,
    box_count_dimension,
    unit,
)
from protocol.shape_traits import traits as traits_of_quantities

RASTER_CELLS = 250  # the polygon path rasterises the shorter bbox side into this many cells


# ---------------------------------------------------------------- polygon helpers

def _shoelace(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _length(p: np.ndarray) -> float:
    return float(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1).sum())


def _moments(p: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Signed area moments m00, m10, m01, m20, m11, m02 of a polygon (Green's theorem)."""
    x0, y0 = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cr = x0 * y1 - x1 * y0
    m00 = cr.sum() / 2
    m10 = ((x0 + x1) * cr).sum() / 6
    m01 = ((y0 + y1) * cr).sum() / 6
    m20 = ((x0 * x0 + x0 * x1 + x1 * x1) * cr).sum() / 12
    m02 = ((y0 * y0 + y0 * y1 + y1 * y1) * cr).sum() / 12
    m11 = ((x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0) * cr).sum() / 24
    return m00, m10, m01, m20, m11, m02


def _ccw(p: np.ndarray) -> np.ndarray:
    return p if _shoelace(p) >= 0 else p[::-1]


def _clean(p) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    keep = np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1) > 0
    return p[keep]


@dataclass
class Outline:
    """A leaf lying flat: outer boundary and holes, (N, 2) metres each."""

    outer: np.ndarray
    holes: list = field(default_factory=list)

    def __post_init__(self):
        self.outer = _ccw(_clean(self.outer))
        self.holes = [_ccw(_clean(h)) for h in self.holes]
        if len(self.outer) < 3 or abs(_shoelace(self.outer)) <= 0:
            raise ValueError("a leaf outline needs at least 3 points enclosing an area")

    @property
    def area(self) -> float:
        return _shoelace(self.outer) - sum(_shoelace(h) for h in self.holes)

    def rasterise(self, cell: float, margin: int = 3, supersample: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Filled mask at ``cell`` metres per pixel (holes cleared) and the metric position of pixel (0, 0)'s
        corner. A pixel is in when at least half of it is (fillPoly at ``supersample`` x the resolution,
        then the coverage of each pixel): fillPoly alone takes every pixel an edge touches."""
        lo = self.outer.min(axis=0) - margin * cell
        size = np.ceil((self.outer.max(axis=0) - lo) / cell).astype(int) + margin + 1
        k = supersample
        fine = np.zeros((size[1] * k, size[0] * k), np.uint8)
        shift = 8  # sub-pixel vertex positions for fillPoly

        def pix(p):  # fine pixel centres at integer coordinates: corner at -0.5
            return np.rint(((p - lo) / cell * k - 0.5) * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)

        cv2.fillPoly(fine, [pix(self.outer)], 1, cv2.LINE_8, shift)
        if self.holes:
            cv2.fillPoly(fine, [pix(h) for h in self.holes], 0, cv2.LINE_8, shift)
        cover = cv2.resize(fine, (size[0], size[1]), interpolation=cv2.INTER_AREA) if k > 1 else fine
        return cover * 2 >= 1 if k > 1 else cover > 0, lo


def outline_from_mask(mask: np.ndarray, pixel_size_m: float, upsample: int = 4) -> Outline:
    """The largest region of a binary mask as an Outline (metres, x = columns, y = rows).

    The edge is traced at sub-pixel precision where a bilinear upsampling of
    the mask crosses 0.5 (half way between an inside and an outside pixel
    centre: on the pixel edge), then smoothed over about three pixels, so that
    the perimeter is not the staircase of the pixels (which reads up to 8 %
    long).
    """
    m = np.asarray(mask).astype(np.uint8)
    if m.ndim != 2 or not m.any():
        raise ValueError("the leaf mask is empty")
    _, comp, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h = stats[biggest, :4]
    crop = np.pad((comp[y:y + h, x:x + w] == biggest).astype(np.float32), 2)
    up = cv2.resize(crop, None, fx=upsample, fy=upsample, interpolation=cv2.INTER_LINEAR)
    binary = (up >= 0.5).astype(np.uint8)
    contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise ValueError("the leaf mask has no outline")
    hierarchy = hierarchy[0]
    outer_idx = max((i for i in range(len(contours)) if hierarchy[i][3] < 0), key=lambda i: len(contours[i]))

    def metric(c):
        pts = c.reshape(-1, 2).astype(np.float64)
        k = 3 * upsample + 1  # circular moving average over ~3 source pixels (perimeter of a disc
        if len(pts) > 2 * k:  # of radius 30-120 px within +0.15..+0.45 %, a tilted square's -0.25 %)
            ext = np.concatenate([pts[-k:], pts, pts[:k]])
            kernel = np.ones(k) / k
            pts = np.column_stack([np.convolve(ext[:, i], kernel, "same")[k:-k] for i in range(2)])
        src = (pts + 0.5) / upsample - 0.5  # upsampled pixel -> source pixel coordinates
        return (src + [x - 2, y - 2]) * pixel_size_m

    holes = [metric(contours[i]) for i in range(len(contours)) if hierarchy[i][3] == outer_idx]
    return Outline(metric(contours[outer_idx]), [h for h in holes if len(h) >= 3])


# ---------------------------------------------------------------- the traits

def _indents(outer: np.ndarray) -> np.ndarray:
    """Depth (m) of every stretch of the outline between consecutive hull vertices: its point farthest from
    the chord."""
    hull = np.sort(ConvexHull(outer).vertices)
    n = len(outer)
    seg = np.searchsorted(hull, np.arange(n), side="right") - 1  # the hull vertex each point follows
    seg[seg < 0] = len(hull) - 1  # points before the first hull vertex belong to the wrap-around stretch
    a = outer[hull[seg]]
    b = outer[hull[(seg + 1) % len(hull)]]
    ab = b - a
    norm = np.linalg.norm(ab, axis=1)
    rel = outer - a
    dist = np.abs(ab[:, 0] * rel[:, 1] - ab[:, 1] * rel[:, 0]) / np.where(norm > 0, norm, 1.0)
    depth = np.zeros(len(hull))
    np.maximum.at(depth, seg, dist)
    return depth


def _inscribed_radius(rings: list, dist: np.ndarray, lo: np.ndarray, cell: float, candidates: int = 5) -> float:
    """Radius of the largest circle inside the outline.

    The raster's distance transform (pixel centre to the nearest outside
    pixel centre, less half a pixel) finds where; its value alone reads low by
    up to a cell (the true centre lies between pixel centres). Around the
    ``candidates`` deepest pixels the centre is then searched on finer and
    finer grids, by the distance to the outline itself (densified to 1/8 cell).
    """
    raster = (float(dist.max()) - 0.5) * cell
    if dist.max() < 4:  # a sliver: no room to search inside it
        return raster
    tree = cKDTree(np.concatenate([_densify(r, cell / 8) for r in rings]))
    best = raster
    for k in np.argsort(dist.ravel())[-candidates:]:
        row, col = divmod(int(k), dist.shape[1])
        centre = (np.array([col, row]) + 0.5) * cell + lo
        step = cell / 2
        for _ in range(4):
            offsets = np.arange(-3, 4) * step
            grid = np.stack(np.meshgrid(centre[0] + offsets, centre[1] + offsets), -1).reshape(-1, 2)
            d, _ = tree.query(grid)
            centre, r = grid[int(np.argmax(d))], float(d.max())
            step /= 3
        best = max(best, r)
    return best


def polygon_traits(outline: Outline, min_indent: float = MIN_INDENT,
                   min_hole_area_m2: float = MIN_HOLE_AREA_M2) -> dict[str, float]:
    """The 19 traits of a flat leaf outline (SI units, protocol.shape_traits)."""
    outer = outline.outer
    holes = [h for h in outline.holes if _shoelace(h) >= min_hole_area_m2]
    area = _shoelace(outer) - sum(_shoelace(h) for h in holes)
    if area <= 0:
        raise ValueError("the leaf outline has no area left once its holes are removed")
    perimeter = _length(outer)
    hull = ConvexHull(outer)
    hull_area, hull_perimeter = float(hull.volume), float(hull.area)  # 2D: volume is area, area is perimeter
    scale = 1e3  # OpenCV's geometry in float32: work in millimetres
    _, enclosing_r = cv2.minEnclosingCircle((outer * scale).astype(np.float32))
    enclosing_r /= scale

    m = np.array(_moments(outer))
    for h in holes:
        m -= np.array(_moments(h))
    m00, m10, m01, m20, m11, m02 = m
    cx, cy = m10 / m00, m01 / m00
    cov = np.array([[m20 / m00 - cx * cx, m11 / m00 - cx * cy], [m11 / m00 - cx * cy, m02 / m00 - cy * cy]])
    lam, axes = np.linalg.eigh(cov)
    if lam[1] > ISOTROPIC * lam[0]:
        extent = np.ptp(outer @ axes, axis=0)  # the box along the principal axes
        long_side, short_side = float(extent.max()), float(extent.min())
    else:  # no principal direction (a disc, a square): the minimum-area box
        (_, _), (bw, bh), _ = cv2.minAreaRect((outer * scale).astype(np.float32))
        long_side, short_side = max(bw, bh) / scale, min(bw, bh) / scale

    # Raster quantities: inscribed circle and the two fractal dimensions.
    cell = short_side / RASTER_CELLS
    mask, lo = Outline(outer, holes).rasterise(cell)
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    inscribed_r = _inscribed_radius([outer, *holes], dist, lo, cell)
    rows, cols = np.nonzero(mask)
    region = (np.column_stack([cols, rows]) + 0.5) * cell + lo
    bbox_lo, bbox_hi = outer.min(axis=0), outer.max(axis=0)
    extent = float((bbox_hi - bbox_lo).max())
    edge_pts = np.concatenate([_densify(outer, cell)] + [_densify(h, cell) for h in holes])
    sfd = box_count_dimension(edge_pts, bbox_lo, extent)
    ifd = box_count_dimension(region, bbox_lo, extent)
    q = ShapeQuantities(area=area, perimeter=perimeter, hull_area=hull_area, hull_perimeter=hull_perimeter,
                        long_side=long_side, short_side=short_side, moment_major=float(lam[1]),
                        moment_minor=float(lam[0]), inscribed_radius=inscribed_r, enclosing_radius=enclosing_r,
                        sfd=sfd, ifd=ifd, indent_depths=list(_indents(outer)),
                        hole_areas=[_shoelace(h) for h in holes], hole_perimeters=[_length(h) for h in holes])
    return traits_of_quantities(q, min_indent)


def _densify(p: np.ndarray, step: float) -> np.ndarray:
    """Points along a closed polygon no farther apart than ``step``."""
    q = np.roll(p, -1, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(q - p, axis=1) / step).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    i = np.repeat(np.arange(len(p)), n)
    return p[i] + t[:, None] * (q[i] - p[i])


def mask_traits(mask: np.ndarray, pixel_size_m: float, **kw) -> dict[str, float]:
    """The 19 traits of the largest region of a leaf mask with square pixels of ``pixel_size_m``."""
    if not pixel_size_m > 0:
        raise ValueError("pixel_size_m must be positive")
    return polygon_traits(outline_from_mask(mask, pixel_size_m), **kw)


def trait_vector(traits: dict) -> np.ndarray:
    return np.array([traits[k] for k in FEATURES], dtype=np.float64)


# ---------------------------------------------------------------- classifiers

class StepwiseLDA(ClassifierMixin, BaseEstimator):
    """Stepwise discriminant analysis as SPSS runs it, then LDA on the chosen variables.

    Forward selection by Wilks' lambda: at each step the variable with the
    largest partial F to enter joins if that F >= ``f_enter``; then any
    variable in the model whose partial F to remove has fallen below
    ``f_remove`` leaves. Wilks' lambda of a set S is det(W_S) / det(T_S)
    (within-group and total SSCP matrices); with p variables in, a candidate's
    partial lambda is L(S + x) / L(S) and its F to enter
    ((n - g - p) / (g - 1)) (1 - partial) / partial, on g - 1 and n - g - p
    degrees of freedom. ``history`` lists (action, variable, F, Wilks' lambda).
    """

    def __init__(self, f_enter: float = 3.84, f_remove: float = 2.71, max_steps: int = 100):
        self.f_enter, self.f_remove, self.max_steps = f_enter, f_remove, max_steps

    @staticmethod
    def _sscp(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Xc = X - X.mean(axis=0)
        T = Xc.T @ Xc
        W = np.zeros_like(T)
        for c in np.unique(y):
            Z = X[y == c] - X[y == c].mean(axis=0)
            W += Z.T @ Z
        return W, T

    @staticmethod
    def wilks(W: np.ndarray, T: np.ndarray, subset) -> float:
        idx = np.asarray(list(subset), int)
        if len(idx) == 0:
            return 1.0
        sw, dw = np.linalg.slogdet(W[np.ix_(idx, idx)])
        st, dt = np.linalg.slogdet(T[np.ix_(idx, idx)])
        if sw <= 0 or st <= 0:
            return float("nan")
        return float(np.exp(dw - dt))

    def fit(self, X, y):
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

        if self.f_remove >= self.f_enter:
            raise ValueError("F to remove must be below F to enter (or the selection can cycle)")
        X = np.asarray(X, np.float64)
        y = np.asarray(y)
        self.classes_ = np.unique(y)
        n = len(X)
        g = len(self.classes_)
        sd = X.std(axis=0)
        usable = np.flatnonzero(sd > 0)
        Xs = (X - X.mean(axis=0)) / np.where(sd > 0, sd, 1.0)  # lambda is scale-free; this conditions it
        W, T = self._sscp(Xs, y)
        selected: list[int] = []
        self.history = []
        for _ in range(self.max_steps):
            lam = self.wilks(W, T, selected)
            p = len(selected)
            best, best_f = None, -np.inf
            for j in usable:
                if j in selected or n - g - p <= 0:
                    continue
                lam_new = self.wilks(W, T, selected + [j])
                if not np.isfinite(lam_new) or lam_new <= 0:
                    continue
                partial = lam_new / lam
                f = (n - g - p) / (g - 1) * (1 - partial) / partial
                if f > best_f:
                    best, best_f = j, f
            if best is None or best_f < self.f_enter:
                break
            selected.append(best)
            self.history.append(("enter", int(best), float(best_f), self.wilks(W, T, selected)))
            while len(selected) > 1:  # removal pass
                lam = self.wilks(W, T, selected)
                p = len(selected)
                fs = []
                for j in selected:
                    rest = [i for i in selected if i != j]
                    partial = lam / self.wilks(W, T, rest)
                    fs.append((n - g - (p - 1)) / (g - 1) * (1 - partial) / partial)
                worst = int(np.argmin(fs))
                if fs[worst] >= self.f_remove:
                    break
                gone = selected.pop(worst)
                self.history.append(("remove", int(gone), float(fs[worst]), self.wilks(W, T, selected)))
        if not selected:  # nothing discriminates: keep the single best variable so LDA can still fit
            selected = [int(usable[0])] if len(usable) else [0]
        self.selected_ = np.array(selected, int)
        self.wilks_lambda_ = self.wilks(W, T, selected)
        self.lda_ = LinearDiscriminantAnalysis().fit(X[:, self.selected_], y)
        return self

    def predict(self, X):
        return self.lda_.predict(np.asarray(X, np.float64)[:, self.selected_])



def make_classifier(name: str, n_trees: int = 1000, seed: int = 0):
    """'svm', 'rf' or 'sda' with paper 003's settings; features are scaled to [0, 1] as the paper does."""
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import MinMaxScaler
    from sklearn.svm import SVC

    if name == "svm":  # LIBSVM: (gamma u.v + coef0)^degree, defaults degree 3, coef0 0
        return make_pipeline(MinMaxScaler(), SVC(kernel="poly", gamma=1.5, C=2.0, degree=3, coef0=0.0))
    if name == "rf":
        return make_pipeline(MinMaxScaler(), RandomForestClassifier(n_estimators=n_trees, random_state=seed, n_jobs=1))
    if name == "sda":
        return make_pipeline(MinMaxScaler(), StepwiseLDA())
    raise ValueError(f"unknown classifier '{name}' (svm, rf, sda)")


def evaluate_classifiers(X, y, seed: int = 0, n_trees: int = 1000, cv_folds: int = 10,
                         names=("svm", "rf", "sda")) -> dict:
    """Paper 003's protocol on labelled trait vectors: a class-balanced random half to train, the rest
    to test, plus k-fold cross-validation over all samples (the paper used leave-one-out; 10 folds
    keep the 1000-tree forest affordable). Returns per classifier train/test/cv accuracy and the
    test confusion matrix (rows true class, columns predicted, in ``classes`` order)."""
    from sklearn.metrics import confusion_matrix
    from sklearn.model_selection import StratifiedKFold, cross_val_predict

    X, y = np.asarray(X, np.float64), np.asarray(y)
    rng = np.random.default_rng(seed)
    classes = np.unique(y)
    per_class = min(int(np.sum(y == c)) for c in classes) // 2
    train = np.zeros(len(y), bool)
    for c in classes:
        train[rng.choice(np.flatnonzero(y == c), per_class, replace=False)] = True
    out = {"classes": [str(c) for c in classes], "n_train": int(train.sum()), "n_test": int((~train).sum())}
    for name in names:
        clf = make_classifier(name, n_trees=n_trees, seed=seed).fit(X[train], y[train])
        pred_test = clf.predict(X[~train])
        cv = StratifiedKFold(cv_folds, shuffle=True, random_state=seed)
        pred_cv = cross_val_predict(make_classifier(name, n_trees=n_trees, seed=seed), X, y, cv=cv)
        res = {
            "train_accuracy": float(np.mean(clf.predict(X[train]) == y[train])),
            "test_accuracy": float(np.mean(pred_test == y[~train])),
            "cv_accuracy": float(np.mean(pred_cv == y)),
            "test_confusion": confusion_matrix(y[~train], pred_test, labels=classes).tolist(),
        }
        if name == "sda":
            sda = clf[-1]
            res["selected"] = [FEATURES[i] if X.shape[1] == len(FEATURES) else int(i) for i in sda.selected_]
            res["wilks_lambda"] = sda.wilks_lambda_
        out[name] = res
    return out
