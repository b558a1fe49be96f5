"""Training examples for the row's learned C-M-S detector (``heatmap.HeatmapKeypoints``), from simulated row logs.

Each example is one pair's rectified left image, shrunk to the detector's working width, with the annotated
triplets of its front-row leaves in those pixels: the visible ones (``AnnotationKeypoints``, what the detector
must find) and the hidden ones (in the image but with the midrib or stem mostly covered, which the 3D stage
would measure on what covers them). This reads the simulator's truth: it is for training only, on logs of tuning seeds, never on a log
being measured.

    python -m analysis.row.heatmap_data LOG.mcap... --out examples.npz [--width 640]
    python -m analysis.row.heatmap_data --seeds 100-122 --logs DIR --out examples.npz

``--seeds`` first records a simulated pass per seed (``device/configs/sim-field.toml`` at 1280x1024, as the
row benchmark does) into DIR/seed_<n>.mcap, keeping a log already there.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from .keypoints import AnnotationKeypoints, PairContext, Triplet
from .truth import read_pair_truths


def _rows(trips: list[Triplet], scale: float, visible: bool) -> list[list[float]]:
    return [[*(np.asarray(t.c) * scale), *(np.asarray(t.m) * scale), *(np.asarray(t.s) * scale), float(visible)]
            for t in trips]


def log_examples(log: Path, width: int):
    """(image HxWx3 uint8 at ``width``, triplets Kx7: C, M, S (u, v) at that width and a visible flag) per pair."""
    from ..logread import LogReader
    from ..stereo import Rectifier

    reader = LogReader(log)
    rect = Rectifier.from_calibration(reader.info().calibration)
    truths = read_pair_truths(log)
    visible, every = AnnotationKeypoints(), AnnotationKeypoints(min_visible=0.0)
    for pair in reader.pairs():
        pt = truths.get(pair.sequence)
        if pt is None:
            continue
        left, _ = rect.rectify(pair.left, pair.right)
        ctx = PairContext(pair, rect, left, pair_truth=pt)
        seen = visible.triplets(ctx)
        keys = {(round(float(t.c[0]), 2), round(float(t.c[1]), 2)) for t in seen}
        hidden = [t for t in every.triplets(ctx) if (round(float(t.c[0]), 2), round(float(t.c[1]), 2)) not in keys]
        scale = width / left.shape[1]
        small = cv2.resize(left, (width, round(left.shape[0] * scale)), interpolation=cv2.INTER_AREA)
        if small.ndim == 2:
            small = cv2.cvtColor(small, cv2.COLOR_GRAY2RGB)
        rows = _rows(seen, scale, True) + _rows(hidden, scale, False)
        yield small, np.array(rows, np.float32).reshape(-1, 7)


def scan_seeds(seeds: range, folder: Path) -> list[Path]:
    """DIR/seed_<n>.mcap of each seed, recorded by the simulated field rig where missing."""
    import shutil
    import tempfile

    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    folder.mkdir(parents=True, exist_ok=True)
    logs = []
    for seed in seeds:
        log = folder / f"seed_{seed}.mcap"
        if not log.exists():
            with tempfile.TemporaryDirectory(dir=folder) as d:
                cfg = config.load(config.builtin("sim-field")).with_values(
                    sim={"seed": seed, "width": 1280, "height": 1024})
                with Rig(cfg) as rig:
                    run_scan(rig, Path(d) / "pass.mcap")
                shutil.move(Path(d) / "pass.mcap", log)
        logs.append(log)
    return logs


def _seed_range(text: str) -> range:
    try:
        a, _, b = text.partition("-")
        return range(int(a), int(b or a) + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a seed range like 100-122: {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.row.heatmap_data", description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--seeds", type=_seed_range, help="record simulated passes of these seeds first (A-B)")
    ap.add_argument("--logs", dest="folder", type=Path, help="where --seeds keeps its logs")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--width", type=int, default=640)
    a = ap.parse_args(argv)
    if a.out.exists():
        print(f"heatmap_data: {a.out} exists; not overwritten", file=sys.stderr)
        return 2
    if a.seeds is not None:
        if a.folder is None:
            print("heatmap_data: --seeds needs --logs DIR", file=sys.stderr)
            return 2
        a.logs = [*a.logs, *scan_seeds(a.seeds, a.folder)]
    if not a.logs:
        print("heatmap_data: no logs (give LOG.mcap... or --seeds A-B --logs DIR)", file=sys.stderr)
        return 2
    images, trips, source = [], [], []
    for i, log in enumerate(a.logs):
        if not log.is_file():
            print(f"heatmap_data: no such log: {log}", file=sys.stderr)
            return 2
        for img, t in log_examples(log, a.width):
            images.append(img)
            trips.append(t)
            source.append(i)
        print(f"{log}: {sum(1 for s in source if s == i)} pairs", flush=True)
    offsets = np.cumsum([0] + [len(t) for t in trips])
    np.savez_compressed(a.out, images=np.stack(images), triplets=np.concatenate(trips), offsets=offsets,
                        source=np.array(source), logs=np.array([str(p) for p in a.logs]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
