"""`phenorig import`: existing image pairs (a lab's archive) into a phenorig log, so all downstream works on old data.

The log has the layout of a rig's log (protocol/logwrite.py): the calibration as
``calibration.json`` and per-camera messages, every pair's images on ``/cam/<side>/image`` with a
``/rig/pair`` record sharing their sequence number, and ``phenorig.session`` metadata that says
the log was imported, from which files, and (only when given) what kind of scene it shows.

Pairs are matched by position after a natural sort of each side (``img2`` before ``img10``), so a
shell glob's lexicographic order does not scramble them. Images are decoded as the sensor's pixels
(EXIF orientation ignored: the calibration describes the sensor, not a viewer's rotation); grey
images become RGB, 16-bit ones are scaled to 8 bits. Each image must be the calibration's size.
"""

from __future__ import annotations

import glob
import json
import platform
import re
import time
from pathlib import Path

import cv2
import numpy as np

from protocol import topics
from protocol.calibration import StereoCalibration
from protocol.errors import UserError
from protocol.logwrite import LogWriter
from protocol.outpath import check_output

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pnm", ".webp")
KINDS = ("turntable", "canopy", "row", "seedling")


class ImportInputError(UserError, ValueError):
    """Input images that cannot be imported; the message names the file."""


def natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", str(path))]


def gather_images(specs: list[str], option: str) -> list[Path]:
    """Files, folders (their image files, not recursive, hidden ones skipped) and globs, naturally sorted,
    duplicates dropped."""
    found: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            files = [f for f in p.iterdir()
                     if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES and not f.name.startswith(".")]
            if not files:
                raise ImportInputError(f"{p}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder ({option})")
            found += files
        elif p.is_file():
            found.append(p)
        elif any(c in spec for c in "*?["):
            files = [Path(f) for f in glob.glob(spec) if Path(f).is_file()]
            if not files:
                raise ImportInputError(f"{spec}: no file matches ({option})")
            found += files
        else:
            raise ImportInputError(f"{p}: no such file or folder ({option})")
    unique = {f.resolve(): f for f in found}
    return sorted(unique.values(), key=natural_key)


def paired_files(left_specs: list[str], right_specs: list[str]) -> list[tuple[Path, Path]]:
    left, right = gather_images(left_specs, "--left"), gather_images(right_specs, "--right")
    if len(left) != len(right):
        n = min(len(left), len(right))
        extra = (left if len(left) > n else right)[n]
        raise ImportInputError(f"--left gives {len(left)} images but --right {len(right)}: pairs are matched by "
                           f"position, first unmatched {extra}")
    return list(zip(left, right))


def read_image(path: Path) -> np.ndarray:
    """HxWx3 uint8 RGB of an image file, or ImportInputError naming it."""
    try:
        data = np.fromfile(path, np.uint8)
    except OSError as e:
        raise ImportInputError(f"{path}: cannot read ({e.strerror})") from None
    logging = cv2.utils.logging
    level = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)  # OpenCV would print its own warnings on a broken file
    try:
        img = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION) if data.size else None
    finally:
        logging.setLogLevel(level)
    if img is None:
        raise ImportInputError(f"{path}: not a readable image (empty, truncated or not an image format)")
    return np.ascontiguousarray(img[:, :, ::-1])


def check_size(path: Path, image: np.ndarray, calib: StereoCalibration, calib_source: str) -> None:
    h, w = image.shape[:2]
    cw, ch = calib.image_size
    if (w, h) != (cw, ch):
        raise ImportInputError(f"{path}: image is {w}x{h} but the calibration {calib_source} is for {cw}x{ch}")


def _software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("phenorig")
    except PackageNotFoundError:
        return "unknown"


def import_pairs(pairs: list[tuple[Path, Path]], calib: StereoCalibration, out: str | Path,
                 kind: str | None = None, calib_source: str = "calibration", *, force: bool = False,
                 inputs=()) -> Path:
    """Write the pairs as a phenorig log at out; nothing is written under that name on an error.

    out is never one of the images or `inputs` (the calibration file), and replaces an existing
    log only with `force`.

    Log times follow the files: a pair's log time is its left file's modification time, kept
    strictly increasing in the pairs' order (1 ms at least between pairs), so `phenorig info`
    shows the archive's real span where the files kept their times.
    """
    if not pairs:
        raise ImportInputError("no image pairs to import")
    out = Path(out)
    inputs = [*inputs, *(p for pair in pairs for p in pair)]
    session = {
        "phenorig": _software_version(), "python": platform.python_version(),
        "log_format": topics.LOG_FORMAT_VERSION, "source": "phenorig import",
        "plan": json.dumps({"mode": "import", "pairs": len(pairs)}),
        "imported_files": json.dumps([[str(l), str(r)] for l, r in pairs]),
    }
    if kind is not None:
        if kind not in KINDS:
            raise ImportInputError(f"unknown kind '{kind}' (known: {', '.join(KINDS)})")
        session["kind"] = kind
    with LogWriter(out, force=force, inputs=inputs) as log:
        log.metadata(topics.META_SESSION, session)
        t_prev = None
        for seq, (left_path, right_path) in enumerate(pairs, start=1):
            imgs = {}
            for side, path in (("left", left_path), ("right", right_path)):
                img = read_image(path)
                check_size(path, img, calib, calib_source)
                imgs[side] = img
            stamps = {side: path.stat().st_mtime_ns for side, path in (("left", left_path), ("right", right_path))}
            t = stamps["left"] if t_prev is None else max(stamps["left"], t_prev + 1_000_000)
            if t_prev is None:
                log.write_calibration(calib, t - 1000)
            for side in ("left", "right"):
                log.write_image(side, imgs[side], stamps[side], t, seq)
            log.write_json(topics.PAIR, {
                "trigger_id": seq, "dropped": False, "view": seq - 1, "mode": "import",
                "left_log_time_ns": t, "right_log_time_ns": t, "skew_ns": stamps["right"] - stamps["left"],
                "left_file": str(left_path), "right_file": str(right_path)}, t + 1000, seq)
            t_prev = t
    return out


def main(args) -> int:
    """`phenorig import --left L... --right R... --calib CALIB.json --out LOG.mcap [--kind K]`."""
    t0 = time.monotonic()
    check_output(args.out, inputs=[args.calib], force=getattr(args, "force", False))  # early; checked again on writing
    calib = StereoCalibration.load(args.calib)
    pairs = paired_files(args.left, args.right)
    kind = getattr(args, "kind", None)
    out = import_pairs(pairs, calib, args.out, None if kind in (None, "auto") else kind, str(args.calib),
                       force=getattr(args, "force", False), inputs=[args.calib])
    w, h = calib.image_size
    mb = out.stat().st_size / 1e6
    print(f"wrote {out} ({mb:.1f} MB): {len(pairs)} pairs of {w}x{h} from {pairs[0][0].parent} and "
          f"{pairs[0][1].parent}, {time.monotonic() - t0:.1f} s")
    return 0
