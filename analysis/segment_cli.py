"""`phenorig segment IMAGE... --out PATH [--kind K | --method M]`: the plant mask of each image.

Each analysis kind separates plant from background by its own two-class segmenter
(METHODS, KIND_METHOD); this command runs one of them on ordinary image files, so a
segmenter can be looked at and scored on photographs that never went through a log.
A mask is an 8-bit PNG of the image's size, 255 plant and 0 background.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from protocol.errors import UserError
from protocol.outpath import atomic_write, check_output

from . import segment


def _hsv(rgb: np.ndarray) -> np.ndarray:
    return segment.plant_mask(rgb)


def _hsv_thin(rgb: np.ndarray) -> np.ndarray:
    return segment.plant_mask(rgb, keep_thin=True)


def _svm(rgb: np.ndarray) -> np.ndarray:
    return segment.svm_plant_mask(rgb)


def _exg(rgb: np.ndarray) -> np.ndarray:
    return segment.excess_green_mask(rgb)


def _leaf_edge(rgb: np.ndarray) -> np.ndarray:
    from .seedling.masks import leaf_mask

    return leaf_mask(rgb)


# name -> (function of an RGB uint8 image giving a boolean mask, what it is)
METHODS = {
    "hsv": (_hsv, "hue-saturation window around green, 5x5 median"),
    "hsv_thin": (_hsv_thin, "the hsv window and median, with thin parts of kept shapes given back"),
    "svm": (_svm, "RBF SVM on RGB + HSV as a colour table (analysis/models/segment_svm.json), 5x5 median"),
    "exg": (_exg, "excess green 2g - r - b with Otsu's threshold, 5x5 median (baseline)"),
    "leaf_edge": (_leaf_edge, "the hsv window with its edge decided half-way in excess green"),
}
DEFAULT_METHOD = "hsv"
# the segmenter each analysis kind's measuring path runs
KIND_METHOD = {"turntable": "hsv", "canopy": "svm", "row": "hsv_thin", "seedling": "leaf_edge", "multiview": "hsv_thin"}


class SegmentInputError(UserError):
    """An image or option the command cannot use; the message names it."""


def method_for(kind: str | None, method: str | None) -> str:
    """The method name from --kind / --method (neither: the default)."""
    if kind is not None and method is not None:
        raise SegmentInputError(f"--kind {kind} runs {KIND_METHOD.get(kind, '?')}; give --kind or --method, not both")
    if kind is not None:
        if kind not in KIND_METHOD:
            raise SegmentInputError(f"unknown kind '{kind}' (known: {', '.join(KIND_METHOD)})")
        return KIND_METHOD[kind]
    if method is None:
        return DEFAULT_METHOD
    if method not in METHODS:
        raise SegmentInputError(f"unknown method '{method}' (known: {', '.join(METHODS)})")
    return method


def segment_rgb(rgb: np.ndarray, method: str = DEFAULT_METHOD) -> np.ndarray:
    """Boolean plant mask of an RGB uint8 image by a named method."""
    if method not in METHODS:
        raise SegmentInputError(f"unknown method '{method}' (known: {', '.join(METHODS)})")
    return np.asarray(METHODS[method][0](np.ascontiguousarray(rgb, np.uint8)), bool)


def read_rgb(path: str | Path) -> np.ndarray:
    """An 8-bit colour image file as RGB uint8; one-line error if it is not one."""
    p = Path(path)
    if not p.is_file():
        raise SegmentInputError(f"{p}: no such file" if not p.exists() else f"{p}: not a file")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SegmentInputError(f"{p}: not an image OpenCV can read")
    if img.dtype != np.uint8:
        raise SegmentInputError(f"{p}: {img.dtype} pixels; 8-bit images only")
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise SegmentInputError(f"{p}: a single-channel image; plant segmentation needs colour")
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def output_paths(images: list[str], out: str) -> list[Path]:
    """Where each image's mask goes: ``out`` itself for one image (unless it is a folder), else ``out/<stem>.png``."""
    o = Path(out)
    if len(images) == 1 and not o.is_dir():
        if o.suffix.lower() != ".png":
            raise SegmentInputError(f"{out}: a mask is written as PNG; give a name ending in .png")
        return [o]
    if o.exists() and not o.is_dir():
        raise SegmentInputError(f"{out}: {len(images)} images need an output folder, and this is a file")
    paths, seen = [], {}
    for img in images:
        p = o / f"{Path(img).stem}.png"
        if p in seen:
            raise SegmentInputError(f"{img} and {seen[p]} would both write {p}; segment them into different folders")
        seen[p] = img
        paths.append(p)
    return paths


def encode_png(mask: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.where(np.asarray(mask, bool), 255, 0).astype(np.uint8))
    if not ok:
        raise SegmentInputError("could not encode the mask as PNG")
    return buf.tobytes()


def main(args) -> int:
    """``phenorig segment IMAGE... --out PATH [--kind K | --method M] [--force]``."""
    method = method_for(getattr(args, "kind", None), getattr(args, "method", None))
    force = bool(getattr(args, "force", False))
    images = list(args.images)
    outs = output_paths(images, args.out)
    for p in outs:  # every name checked before any image is read or any mask written
        check_output(p, inputs=images, force=force)
    for img in images:
        read_rgb(img)  # every input readable before anything is written
    for img, p in zip(images, outs):
        mask = segment_rgb(read_rgb(img), method)
        with atomic_write(p, inputs=images, force=force) as f:
            f.write(encode_png(mask))
        print(f"wrote {p}: {mask.shape[1]}x{mask.shape[0]}, {100 * mask.mean():.2f} % plant ({method})",
              file=sys.stdout)
    return 0
