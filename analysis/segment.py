"""Plant / background segmentation by colour.

The simplest method: a hue-saturation window around green in HSV, cleaned by a
5x5 median filter as paper 000 does after its pixel classifier. Paper 000's SVM
and 3-class classifiers (below) are the canopy analysis's; the window is the
default and the baseline they are compared against.
"""

from __future__ import annotations

import cv2
import numpy as np

# OpenCV hue runs 0..179 (degrees / 2). Green foliage sits near 60-150 degrees.
HUE_RANGE = (25, 80)
MIN_SATURATION = 60
MIN_VALUE = 25


def plant_mask(rgb: np.ndarray, keep_thin: bool = False) -> np.ndarray:
    """Boolean mask of plant (green) pixels of an RGB uint8 image: the HSV window, then a 5x5 median.

    keep_thin: give back every window pixel connected to what the median kept (restore_connected). The
    median removes speckle, but also a blade seen edge-on (1-2 px wide) and the corners of a stem's edge."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    raw = (h >= HUE_RANGE[0]) & (h <= HUE_RANGE[1]) & (s >= MIN_SATURATION) & (v >= MIN_VALUE)
    m = cv2.medianBlur(raw.astype(np.uint8) * 255, 5) > 0
    return restore_connected(raw, m) if keep_thin else m


def restore_connected(raw: np.ndarray, filtered: np.ndarray) -> np.ndarray:
    """The pixels of ``raw`` whose 8-connected component in ``raw`` keeps at least one pixel in ``filtered``
    (a median-filtered ``raw``): isolated speckle stays out, thin parts of kept shapes come back, and the
    holes the median filled stay holes (they are not plant-coloured)."""
    n, comp = cv2.connectedComponents(raw.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[comp[filtered & raw]] = True
    keep[0] = False
    return keep[comp]


def accuracy(mask: np.ndarray, truth: np.ndarray) -> float:
    """Share of pixels where the mask agrees with a boolean truth, nothing excluded."""
    return float(np.mean(mask == truth))


# ---------------------------------------------------------------- paper 000's classifiers
#
# Soil / plant by a support vector machine on the six RGB + HSV components of a pixel (paper 000:
# 98.5 %), then the 5x5 median filter. The kernel is not given in the paper: an RBF SVM is trained on
# simulator-labelled pixels, then evaluated once on every colour of a 128-level-per-channel RGB grid,
# so that at run time the classifier is a table look-up (HSV is a function of RGB, so the table is
# the SVM up to the 2 DN quantisation): ~10 ms for a 1280x1024 image instead of minutes of kernel
# sums. It classifies the camera's own pixels; the mask is then warped into the rectified frame
# (plant_mask_rectified), since bilinear rectification mixes leaf and soil colours at every edge.
# The excess-green index with Otsu's threshold is the baseline. The 3-class soil / leaf /
# spike variant (paper 000 at flowering: 99.8 %) adds the height below the canopy's 95th
# percentile and two 7x7 texture features, and combines three binary classifiers by
# Error-Correcting Output Codes (one-vs-one code, as paper 000): RBF kernels approximated by a
# Nystroem map so that every pixel of an image can be classified in about a second.

import base64
import json
import zlib
from dataclasses import dataclass
from pathlib import Path

MODEL_DIR = Path(__file__).with_name("models")
SVM_MODEL = MODEL_DIR / "segment_svm.json"
THREE_CLASS_MODEL = MODEL_DIR / "segment_3class.json"
LUT_BITS = 7  # levels per channel = 2**LUT_BITS: 2 DN cells (at 4 DN the best colour table loses ~0.4 %)
SOIL, LEAF, SPIKE_CLASS = 0, 1, 2  # 3-class output values
MEDIAN_KSIZE = 5


def rgb_hsv_features(rgb: np.ndarray) -> np.ndarray:
    """(N, 6) float32 features of (..., 3) uint8 RGB pixels: R, G, B, H, S, V all scaled to [0, 1]."""
    px = np.ascontiguousarray(np.asarray(rgb, np.uint8).reshape(-1, 1, 3))
    hsv = cv2.cvtColor(px, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(np.float32)
    hsv[:, 0] /= 180.0
    hsv[:, 1:] /= 255.0
    return np.concatenate([px.reshape(-1, 3).astype(np.float32) / 255.0, hsv], axis=1)


def excess_green_mask(rgb: np.ndarray, median_ksize: int = MEDIAN_KSIZE) -> np.ndarray:
    """Baseline: ExG = 2g - r - b on chromatic coordinates (r = R / (R + G + B), ...), Otsu threshold,
    the same median filter."""
    f = rgb.astype(np.float32)
    total = f.sum(axis=2) + 1e-6
    exg = (2 * f[..., 1] - f[..., 0] - f[..., 2]) / total  # in [-1, 2]
    scaled = np.clip((exg + 1.0) * 85.0, 0, 255).astype(np.uint8)
    _, m = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return cv2.medianBlur(m, median_ksize) > 0


def _lut_colours(bits: int = LUT_BITS) -> np.ndarray:
    """(levels^3, 3) uint8 centre colour of every table cell, index r * L^2 + g * L + b."""
    levels = 1 << bits
    step = 256 // levels
    c = (np.arange(levels) * step + step // 2).astype(np.uint8)
    r, g, b = np.meshgrid(c, c, c, indexing="ij")
    return np.stack([r.ravel(), g.ravel(), b.ravel()], axis=1)


def remap_mask(mask: np.ndarray, maps) -> np.ndarray:
    """A mask of the raw image in the rectified frame: nearest neighbour (as the simulator's labels are
    warped), outside the source image False."""
    m1, m2 = maps
    return cv2.remap(np.asarray(mask, np.uint8), m1, m2, cv2.INTER_NEAREST) > 0


def median_mask(mask: np.ndarray, ksize: int) -> np.ndarray:
    """A boolean mask through a ksize x ksize median filter (1: as it is)."""
    return cv2.medianBlur(mask.astype(np.uint8) * 255, ksize) > 0 if ksize > 1 else mask


# Leaf colours: what a classifier trained on rendered plots may call plant. The models learn from renders
# under drawn appearances with white, grey and blue objects and cloth pasted in (hil_sim/appearance.py) and
# from such colours as explicit negatives, but an RBF model still extrapolates where it saw nothing; a
# photograph has labels, pots, cloth and sky. A leaf's colour has a hue between yellow and cyan and some
# saturation, so both models are limited to those colours. No minimum chroma in DN: a leaf in a dim exposure
# (8-bit values under 20) has no more chroma than a grey's noise, so a dark olive grey stays the model's call.
LEAF_HUE = (20, 95)  # OpenCV hue (degrees / 2): 40 (yellow) .. 190 (cyan) degrees
LEAF_MIN_SATURATION = 40  # of 255


def leaf_coloured(rgb: np.ndarray) -> np.ndarray:
    """Boolean mask of the (..., 3) uint8 RGB pixels whose colour can be a leaf's (LEAF_HUE, LEAF_MIN_SATURATION)."""
    px = np.ascontiguousarray(np.asarray(rgb, np.uint8).reshape(-1, 1, 3))
    hsv = cv2.cvtColor(px, cv2.COLOR_RGB2HSV).reshape(-1, 3)
    ok = (hsv[:, 0] >= LEAF_HUE[0]) & (hsv[:, 0] <= LEAF_HUE[1]) & (hsv[:, 1] >= LEAF_MIN_SATURATION)
    return ok.reshape(np.shape(rgb)[:-1])


def _rbf_decision(svm, X: np.ndarray, chunk: int = 32_768) -> np.ndarray:
    """A fitted RBF SVC's decision function by matrix products (libsvm's own loop over support vectors is
    several times slower on the 2 M colours of a table)."""
    sv = svm.support_vectors_.astype(np.float64)
    coef = svm.dual_coef_.ravel().astype(np.float64)
    g = float(svm._gamma)
    svn = (sv * sv).sum(axis=1)
    out = np.empty(len(X), np.float64)
    for s in range(0, len(X), chunk):
        x = X[s:s + chunk].astype(np.float64)
        d2 = (x * x).sum(axis=1)[:, None] + svn[None, :] - 2 * x @ sv.T
        out[s:s + chunk] = np.exp(-g * np.maximum(d2, 0)) @ coef + float(svm.intercept_[0])
    return out


@dataclass
class SvmSegmenter:
    """Soil / plant: the RBF SVM on RGB + HSV as a colour table, limited to leaf colours (leaf_coloured, of each
    pixel's own colour: the table's 2 DN cells would blur the hue of dark pixels), then a 5x5 median."""

    table: np.ndarray  # (L, L, L) bool: plant
    info: dict
    median_ksize: int = MEDIAN_KSIZE
    decision: np.ndarray | None = None  # (L, L, L) float32 SVM decision of each cell, after training only

    def with_threshold(self, threshold: float) -> SvmSegmenter:
        """The same SVM with plant where its decision exceeds ``threshold`` (0: the SVM's own boundary)."""
        if self.decision is None:
            raise ValueError("only a freshly trained model keeps its decision values")
        return SvmSegmenter(self.decision > threshold, {**self.info, "threshold": float(threshold)},
                            self.median_ksize, self.decision)

    def plant_mask(self, rgb: np.ndarray, median_ksize: int | None = None) -> np.ndarray:
        """median_ksize: the median filter's size instead of the model's (1: none)."""
        k = self.median_ksize if median_ksize is None else int(median_ksize)
        return median_mask(self.table_plant(rgb) & leaf_coloured(rgb), k)

    def table_plant(self, rgb: np.ndarray) -> np.ndarray:
        """The colour table's own call for each pixel: no leaf-colour limit, no median."""
        bits = int(np.log2(self.table.shape[0]))
        q = np.asarray(rgb, np.uint8) >> (8 - bits)
        idx = (q[..., 0].astype(np.int32) << (2 * bits)) | (q[..., 1].astype(np.int32) << bits) | q[..., 2]
        return self.table.ravel()[idx]

    def plant_mask_rectified(self, raw_rgb: np.ndarray, maps, median_ksize: int | None = None) -> np.ndarray:
        """Classify the camera's own pixels, then warp the mask (nearest) into the rectified frame: bilinear
        rectification blends leaf and soil colours at every edge into colours neither has (at 1280x1024
        ~13 % of the pixels lie on an edge), which costs ~1.3 % accuracy when classified after it."""
        return remap_mask(self.plant_mask(raw_rgb, median_ksize), maps)

    @classmethod
    def train(cls, rgb_pixels: np.ndarray, is_plant: np.ndarray, n_pixels: int = 10_000, seed: int = 0,
              C: float = 10.0, gamma: float | str = "scale", lut_bits: int = LUT_BITS,
              info: dict | None = None) -> SvmSegmenter:
        """Fit on n_pixels drawn from the labelled pixels (70 % training, 30 % validation, as paper 000)."""
        from sklearn.svm import SVC

        rng = np.random.default_rng(seed)
        rgb_pixels = np.asarray(rgb_pixels, np.uint8).reshape(-1, 3)
        y = np.asarray(is_plant, bool).ravel()
        pick = rng.choice(len(y), min(n_pixels, len(y)), replace=False)
        X, y = rgb_hsv_features(rgb_pixels[pick]), y[pick]
        n_train = int(0.7 * len(y))
        svm = SVC(kernel="rbf", C=C, gamma=gamma).fit(X[:n_train], y[:n_train])
        validation = float((svm.predict(X[n_train:]) == y[n_train:]).mean())
        levels = 1 << lut_bits
        colours = rgb_hsv_features(_lut_colours(lut_bits))
        decision = _rbf_decision(svm, colours).astype(np.float32).reshape(levels, levels, levels)
        meta = {"kind": "svm_rgb_hsv_lut", "lut_bits": lut_bits, "kernel": "rbf", "C": C, "gamma": gamma,
                "features": ["R", "G", "B", "H", "S", "V"], "train_pixels": n_train,
                "validation_pixels": len(y) - n_train, "validation_accuracy": validation,
                "support_vectors": int(svm.support_vectors_.shape[0]), **(info or {})}
        return cls(decision > 0, meta, decision=decision)

    def save(self, path: str | Path = SVM_MODEL) -> None:
        packed = base64.b64encode(zlib.compress(np.packbits(self.table.ravel()).tobytes(), 9)).decode()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps({**self.info, "table": packed}, indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path = SVM_MODEL) -> SvmSegmenter:
        from protocol.errors import UserError

        try:
            data = json.loads(Path(path).read_text())
            levels = 1 << int(data["lut_bits"])
            bits = np.unpackbits(np.frombuffer(zlib.decompress(base64.b64decode(data.pop("table"))), np.uint8))
            table = bits[: levels**3].astype(bool).reshape(levels, levels, levels)
        except (OSError, ValueError, KeyError, zlib.error) as e:
            raise UserError(f"{path}: not a segmentation model ({e})") from None
        return cls(table, data)


_DEFAULT: dict = {}


def svm_plant_mask(rgb: np.ndarray) -> np.ndarray:
    """Plant mask by the shipped SVM model (loaded once)."""
    if "svm" not in _DEFAULT:
        _DEFAULT["svm"] = SvmSegmenter.load()
    return _DEFAULT["svm"].plant_mask(rgb)


def texture_features(gray: np.ndarray, window: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Paper 000's two texture features: the mean intensity over a window x window square, and the mean of
    the squared differences between the pixels of the square and its centre pixel (gray in [0, 1])."""
    g = gray.astype(np.float32)
    mean = cv2.blur(g, (window, window), borderType=cv2.BORDER_REFLECT)
    mean_sq = cv2.blur(g * g, (window, window), borderType=cv2.BORDER_REFLECT)
    return mean, mean_sq - 2 * g * mean + g * g


def three_class_features(rgb: np.ndarray, height_map: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
    """(H*W, 9): RGB, HSV, P95 of the heights minus the pixel's height (pixels without a height get the
    median), and the two texture features; index: only these flat pixel indices (len(index), 9)."""
    h = np.asarray(height_map, np.float32)
    finite = np.isfinite(h)
    p95 = float(np.percentile(h[finite], 95)) if finite.any() else 0.0
    fill = float(np.median(h[finite])) if finite.any() else 0.0
    offset = p95 - np.where(finite, h, fill)
    gray = cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    t1, t2 = texture_features(gray)
    px = np.asarray(rgb, np.uint8).reshape(-1, 3)
    cols = [offset.ravel(), t1.ravel(), t2.ravel() * 10]
    if index is not None:
        px, cols = px[index], [c[index] for c in cols]
    return np.concatenate([rgb_hsv_features(px), np.stack(cols, axis=1)], axis=1).astype(np.float32)


@dataclass
class ThreeClassSegmenter:
    """Soil / leaf / spike: ECOC (one-vs-one) of three linear SVMs on a Nystroem RBF map of 9 features, limited
    to leaf colours (leaf_coloured) like the 2-class model."""

    mean: np.ndarray  # (9,) feature standardisation
    scale: np.ndarray
    components: np.ndarray  # (m, 9) Nystroem landmarks (standardised)
    gamma: float
    weights: np.ndarray  # (m, 3) decision weights in kernel space (Nystroem normalisation folded in)
    bias: np.ndarray  # (3,)
    pairs: tuple = ((SOIL, LEAF), (SOIL, SPIKE_CLASS), (LEAF, SPIKE_CLASS))
    info: dict | None = None
    median_ksize: int = MEDIAN_KSIZE

    def decision(self, X: np.ndarray, chunk: int = 16_384) -> np.ndarray:
        out = np.empty((len(X), len(self.pairs)), np.float32)
        C = self.components.astype(np.float32)
        cn = (C * C).sum(axis=1)
        m2C = -2 * C.T
        W = self.weights.astype(np.float32)
        g = np.float32(-self.gamma)
        for s in range(0, len(X), chunk):  # chunks that stay in cache; in place
            Z = ((X[s:s + chunk] - self.mean) / self.scale).astype(np.float32)
            d2 = Z @ m2C
            d2 += cn
            d2 += (Z * Z).sum(axis=1)[:, None]
            np.maximum(d2, 0, out=d2)
            d2 *= g
            np.exp(d2, out=d2)
            out[s:s + chunk] = d2 @ W + self.bias
        return out

    def predict_features(self, X: np.ndarray) -> np.ndarray:
        dec = self.decision(X)
        votes = np.zeros((len(X), 3), np.float32)
        for k, (a, b) in enumerate(self.pairs):  # decision > 0: class b
            votes[:, b] += dec[:, k] > 0
            votes[:, a] += dec[:, k] <= 0
            votes[:, b] += 1e-3 * np.tanh(dec[:, k])  # ties: the more confident side
            votes[:, a] -= 1e-3 * np.tanh(dec[:, k])
        return votes.argmax(axis=1).astype(np.uint8)

    def labels(self, rgb: np.ndarray, height_map: np.ndarray, where: np.ndarray | None = None,
               stride: int = 1) -> np.ndarray:
        """HxW uint8 class map (SOIL, LEAF, SPIKE_CLASS), median filtered.

        where: the plant mask (e.g. the 2-class SVM's): the rest is SOIL, these pixels are LEAF or SPIKE (the
        median filter applied to the spike indicator) even where the 3 classes would say soil; without it,
        pixels of no leaf colour (leaf_coloured) are SOIL and the model decides the others; stride: classify
        every stride-th pixel of each row and column, give the others their nearest result (the kernel sums
        cost ~1 us a pixel; spikes span thousands of pixels), then classify every pixel next to a change of
        the coarse classes."""
        h, w = rgb.shape[:2]
        flat = np.arange(h * w).reshape(h, w)

        def classify(sel: np.ndarray) -> np.ndarray:  # features of the selected pixels only
            return self.predict_features(three_class_features(rgb, height_map, flat[sel] if sel.shape == (h, w)
                                                              else sel))

        grid = leaf_coloured(rgb) if where is None else np.asarray(where, bool)  # no leaf colour: soil
        small = np.full(grid[::stride, ::stride].shape, SOIL, np.uint8)
        pick = grid[::stride, ::stride]
        small[pick] = classify(flat[::stride, ::stride][pick])
        lab = small if stride == 1 else np.repeat(np.repeat(small, stride, axis=0), stride, axis=1)[:h, :w]
        if stride > 1:  # where the coarse classes change, every pixel is classified (the errors are there)
            k = np.ones((3, 3), np.uint8)
            coarse = small if where is None else np.where(pick, small, LEAF).astype(np.uint8)  # plant edges: settled
            mixed = cv2.dilate(coarse, k) != cv2.erode(coarse, k)
            near = np.repeat(np.repeat(mixed, stride, axis=0), stride, axis=1)[:h, :w] & grid
            lab = lab.copy()
            lab[near] = classify(near)
        lab = np.ascontiguousarray(np.where(grid, lab, SOIL).astype(np.uint8))
        if where is None:
            return cv2.medianBlur(lab, self.median_ksize) if self.median_ksize > 1 else lab
        # inside a given plant mask the soil / plant question is settled: leaf or spike, median filtered
        spike = lab == SPIKE_CLASS
        if self.median_ksize > 1:
            spike = cv2.medianBlur(spike.astype(np.uint8), self.median_ksize) > 0
        return np.where(grid, np.where(spike, SPIKE_CLASS, LEAF), SOIL).astype(np.uint8)

    @classmethod
    def train(cls, X: np.ndarray, y: np.ndarray, n_pixels: int = 5000, n_components: int = 100, C: float = 10.0,
              seed: int = 0, gamma: float | None = None, info: dict | None = None) -> ThreeClassSegmenter:
        """Fit on n_pixels of features (three_class_features) and classes (70 % / 30 % as paper 000)."""
        from sklearn.kernel_approximation import Nystroem
        from sklearn.svm import LinearSVC

        rng = np.random.default_rng(seed)
        pick = rng.choice(len(y), min(n_pixels, len(y)), replace=False)
        X, y = np.asarray(X, np.float64)[pick], np.asarray(y)[pick]
        n_train = int(0.7 * len(y))
        mean, scale = X[:n_train].mean(axis=0), X[:n_train].std(axis=0) + 1e-9
        Z = (X - mean) / scale
        gamma = 1.0 / Z.shape[1] if gamma is None else float(gamma)  # of the standardised features
        ny = Nystroem(gamma=gamma, n_components=min(n_components, n_train), random_state=seed).fit(Z[:n_train])
        F = ny.transform(Z)
        weights, bias = [], []
        pairs = ((SOIL, LEAF), (SOIL, SPIKE_CLASS), (LEAF, SPIKE_CLASS))
        for a, b in pairs:
            sel = np.flatnonzero(np.isin(y[:n_train], (a, b)))
            svm = LinearSVC(C=C, max_iter=20000).fit(F[sel], (y[sel] == b).astype(int))
            weights.append(ny.normalization_.T @ svm.coef_.ravel())
            bias.append(float(svm.intercept_[0]))
        model = cls(mean.astype(np.float32), scale.astype(np.float32), ny.components_.astype(np.float32), gamma,
                    np.stack(weights, axis=1).astype(np.float32), np.array(bias, np.float32), pairs)
        validation = float((model.predict_features(X[n_train:].astype(np.float32)) == y[n_train:]).mean())
        model.info = {"kind": "ecoc_ovo_nystroem_linear_svm", "features": ["R", "G", "B", "H", "S", "V",
                      "p95_minus_height_m", "mean7x7", "sqdiff7x7_x10"], "n_components": len(model.components),
                      "gamma": gamma, "C": C, "train_pixels": n_train, "validation_pixels": len(y) - n_train,
                      "validation_accuracy": validation, **(info or {})}
        return model

    def save(self, path: str | Path = THREE_CLASS_MODEL) -> None:
        data = {**(self.info or {}), "mean": self.mean.tolist(), "scale": self.scale.tolist(),
                "components": np.round(self.components, 6).tolist(), "rbf_gamma": self.gamma,
                "weights": np.round(self.weights, 7).tolist(), "bias": self.bias.tolist(),
                "pairs": [list(p) for p in self.pairs]}
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(data) + "\n")

    @classmethod
    def load(cls, path: str | Path = THREE_CLASS_MODEL) -> ThreeClassSegmenter:
        from protocol.errors import UserError

        try:
            d = json.loads(Path(path).read_text())
            arrays = {k: np.asarray(d.pop(k), np.float32) for k in ("mean", "scale", "components", "weights", "bias")}
            gamma, pairs = float(d.pop("rbf_gamma")), tuple(tuple(p) for p in d.pop("pairs"))
        except (OSError, ValueError, KeyError) as e:
            raise UserError(f"{path}: not a 3-class segmentation model ({e})") from None
        return cls(arrays["mean"], arrays["scale"], arrays["components"], gamma, arrays["weights"], arrays["bias"],
                   pairs, d)


def three_class_truth(labels: np.ndarray) -> np.ndarray:
    """Simulator labels -> SOIL (soil, background), LEAF (leaves and stems), SPIKE_CLASS."""
    from protocol import labels as L

    out = np.full(labels.shape, SOIL, np.uint8)
    out[L.is_plant(labels)] = LEAF
    out[labels == L.SPIKE] = SPIKE_CLASS
    return out


def tolerant_precision_recall(mask: np.ndarray, truth: np.ndarray, ignore: np.ndarray | None = None,
                              tolerance_px: float = 3.0) -> tuple[float, float]:
    """(precision, recall) of a plant mask against a reference one, forgiving edges: a predicted plant pixel
    within ``tolerance_px`` (Euclidean) of a reference plant pixel counts as right, a reference plant pixel
    within it of a predicted one as found; ``ignore`` pixels count neither way. NaN where nothing is counted."""
    mask, truth = np.asarray(mask, bool), np.asarray(truth, bool)
    keep = np.ones(mask.shape, bool) if ignore is None else ~np.asarray(ignore, bool)

    def near(m: np.ndarray) -> np.ndarray:  # pixels within the tolerance of a pixel of m
        if not m.any():
            return np.zeros(m.shape, bool)
        return cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= tolerance_px

    pred, ref = mask & keep, truth & keep
    n_pred, n_ref = int(pred.sum()), int(ref.sum())
    precision = float((pred & near(truth)).sum() / n_pred) if n_pred else float("nan")
    recall = float((ref & near(mask)).sum() / n_ref) if n_ref else float("nan")
    return precision, recall
