"""Reference plant masks of ROMI real_plant views: hand-placed strokes refined by OpenCV GrabCut.

The strokes (tests/data/romi_strokes.json, full-resolution pixel coordinates, placed by looking at
each view) say per view: ``region``, a loose polygon around the plant (outside it: background for
certain); ``plant``, polylines on leaves and stems (plant for certain); ``background``, polylines
on background inside the region (the blue pot, cloth between organs); ``ignore``, polygons over the
white petals and anything else not scored. GrabCut (colour mixtures of both classes learned from
the strokes, a graph cut along the image's edges) decides every other pixel inside the region. No
segmenter of the analysis is involved, so the masks can score them. The images stay in the data
folder; this rebuilds the masks from it:

    python -m tests.romi_reference [--data ../shared/data] [--out romi-reference]

writes <view>_plant.png, <view>_ignore.png and <view>_overlay.png (plant green, ignore blue, strokes
drawn) to look at.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

STROKES = Path(__file__).parent / "data" / "romi_strokes.json"
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
IMAGES = Path("romi") / "real_plant" / "images"
GRABCUT_ITERATIONS = 8
MARGIN_PX = 40  # around the region's bounding box, the background GrabCut learns from


def images_dir(data: str | Path | None = None) -> Path | None:
    """The ROMI views' folder under ``data`` (default ../shared/data beside the repository), None if absent."""
    d = Path(data) if data is not None else DEFAULT_DATA
    d = d / IMAGES
    return d if d.is_dir() else None


def strokes() -> dict:
    return json.loads(STROKES.read_text())["views"]


def _pts(p) -> np.ndarray:
    return np.round(np.asarray(p, np.float64)).astype(np.int32).reshape(-1, 1, 2)


def reference(bgr: np.ndarray, view: dict) -> tuple[np.ndarray, np.ndarray]:
    """(plant, ignore) boolean masks of one view from its strokes."""
    h, w = bgr.shape[:2]
    width = int(view.get("width", 5))
    gc = np.full((h, w), cv2.GC_BGD, np.uint8)
    cv2.fillPoly(gc, [_pts(view["region"])], cv2.GC_PR_BGD)
    for line in view.get("plant", []):
        cv2.polylines(gc, [_pts(line)], False, cv2.GC_FGD, width)
    for line in view.get("background", []):
        cv2.polylines(gc, [_pts(line)], False, cv2.GC_BGD, width)
    xs, ys = _pts(view["region"])[:, 0, 0], _pts(view["region"])[:, 0, 1]
    x0, y0 = max(0, xs.min() - MARGIN_PX), max(0, ys.min() - MARGIN_PX)
    x1, y1 = min(w, xs.max() + MARGIN_PX + 1), min(h, ys.max() + MARGIN_PX + 1)
    sub = np.ascontiguousarray(gc[y0:y1, x0:x1])
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(np.ascontiguousarray(bgr[y0:y1, x0:x1]), sub, None, bgd, fgd, GRABCUT_ITERATIONS,
                cv2.GC_INIT_WITH_MASK)
    gc[y0:y1, x0:x1] = sub
    plant = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    ignore = np.zeros((h, w), np.uint8)
    for poly in view.get("ignore", []):
        cv2.fillPoly(ignore, [_pts(poly)], 1)
    return plant, ignore > 0


def load_references(data: str | Path | None = None):
    """[(view name, RGB image, plant, ignore)] for every view with strokes; [] when the data is absent."""
    folder = images_dir(data)
    if folder is None:
        return []
    out = []
    for name, view in strokes().items():
        bgr = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileNotFoundError(f"{folder / name}: missing or unreadable")
        plant, ignore = reference(bgr, view)
        out.append((name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), plant, ignore))
    return out


def overlay(bgr: np.ndarray, plant: np.ndarray, ignore: np.ndarray, view: dict) -> np.ndarray:
    img = bgr.copy()
    img[plant] = (0.4 * img[plant] + 0.6 * np.array([0, 255, 0])).astype(np.uint8)
    img[ignore] = (0.5 * img[ignore] + 0.5 * np.array([255, 0, 0])).astype(np.uint8)
    cv2.polylines(img, [_pts(view["region"])], True, (0, 255, 255), 1)
    for line in view.get("plant", []):
        cv2.polylines(img, [_pts(line)], False, (255, 0, 255), 1)
    for line in view.get("background", []):
        cv2.polylines(img, [_pts(line)], False, (0, 0, 255), 1)
    return img


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.romi_reference", description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="data folder holding romi/ (default ../shared/data)")
    ap.add_argument("--out", default="romi-reference", help="folder for the masks and overlays")
    ap.add_argument("--view", action="append", help="only these views (file names)")
    args = ap.parse_args(argv)
    folder = images_dir(args.data)
    if folder is None:
        print(f"no ROMI views under {args.data or DEFAULT_DATA}; nothing to do", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, view in strokes().items():
        if args.view and name not in args.view:
            continue
        bgr = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)
        plant, ignore = reference(bgr, view)
        stem = Path(name).stem
        cv2.imwrite(str(out / f"{stem}_plant.png"), plant.astype(np.uint8) * 255)
        cv2.imwrite(str(out / f"{stem}_ignore.png"), ignore.astype(np.uint8) * 255)
        cv2.imwrite(str(out / f"{stem}_overlay.png"), overlay(bgr, plant, ignore, view))
        print(f"{name}: {100 * plant.mean():.2f} % plant, {100 * ignore.mean():.2f} % ignored")
    return 0


if __name__ == "__main__":
    sys.exit(main())
