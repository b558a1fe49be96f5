"""`phenorig import`: existing image pairs (a lab's archive) into a phenorig log, so all downstream works on old data.

Two forms: ``--left``/``--right`` image lists, or ``--pairs pairs.csv`` (analysis/pairs_csv.py: one row
per pair with its files and what was recorded with it: turntable angle, travelled distance, camera
poses, exposure, ...), which is also what `phenorig export` writes.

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
import math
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

from . import pairs_csv as parse
from .pairs_csv import PairRow

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pnm", ".webp")
KINDS = ("turntable", "canopy", "row", "seedling", "multiview")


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


def read_raw_image(path: Path) -> np.ndarray:
    """HxW uint8 Bayer mosaic of a single-channel image file, or ImportInputError naming it."""
    try:
        data = np.fromfile(path, np.uint8)
    except OSError as e:
        raise ImportInputError(f"{path}: cannot read ({e.strerror})") from None
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION) if data.size else None
    if img is None:
        raise ImportInputError(f"{path}: not a readable image (empty, truncated or not an image format)")
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ImportInputError(f"{path}: a Bayer image (bayer column set) must be single-channel 8-bit")
    return img


def import_pairs(pairs: list[tuple[Path, Path]], calib: StereoCalibration, out: str | Path,
                 kind: str | None = None, calib_source: str = "calibration", *, force: bool = False,
                 inputs=()) -> Path:
    """Write the pairs (left, right files) as a phenorig log at out; see import_rows."""
    return import_rows([PairRow(left=Path(lp), right=Path(rp)) for lp, rp in pairs], calib, out, kind, calib_source,
                       force=force, inputs=inputs)


def _record(row: PairRow, seq: int, index: int) -> dict:
    """The /rig/pair record of a row, every field it gives."""
    rec = {"trigger_id": seq, "dropped": bool(row.dropped), "view": index if row.view is None else row.view,
           "mode": "import"}
    if row.turntable_angle_deg is not None:
        rec["turntable_angle_rad"] = math.radians(row.turntable_angle_deg)
    for key in ("distance_m", "projection"):
        if getattr(row, key) is not None:
            rec[key] = getattr(row, key)
    for side in ("left", "right"):
        for what in ("exposure_s", "gain"):
            if getattr(row, f"{what}_{side}") is not None:
                rec[f"{side}_{what}"] = getattr(row, f"{what}_{side}")
        pose = getattr(row, f"world_from_{side}")
        if pose is not None:
            rec[f"world_from_{side}"] = [float(x) for x in np.ravel(pose)]
    return rec


def import_rows(rows: list[PairRow], calib: StereoCalibration, out: str | Path, kind: str | None = None,
                calib_source: str = "calibration", source: str | None = None, *, force: bool = False,
                inputs=(), session_extra: dict | None = None) -> Path:
    """Write the rows (analysis/pairs_csv.py) as a phenorig log at out; nothing is written under that name on
    an error. out is never one of the images or ``inputs`` (the calibration file), and replaces an existing
    log only with ``force``.

    A pair's log time is its ``time_ns`` where given; else its left file's modification time, kept
    strictly increasing in the rows' order (1 ms at least between pairs), so `phenorig info` shows
    the archive's real span where the files kept their times. The right image's time is the left's
    plus ``skew_us`` where given, else its own file's time.
    """
    if not rows:
        raise ImportInputError("no image pairs to import")
    out = Path(out)
    inputs = [*inputs, *(p for r in rows for p in (r.left, r.right) if p is not None)]
    given = [r.sequence for r in rows if r.sequence is not None]
    if given and len(given) != len(rows):
        raise ImportInputError("the sequence column is given for some pairs but not all: give it for every pair or none")
    session = {
        "phenorig": _software_version(), "python": platform.python_version(),
        "log_format": topics.LOG_FORMAT_VERSION, "source": "phenorig import",
        "plan": json.dumps({"mode": "import", "pairs": len(rows)}),
        "imported_files": json.dumps([[str(r.left), str(r.right)] for r in rows if not r.dropped]),
    }
    if source:
        session["pairs_csv"] = source
    session.update(session_extra or {})
    if kind is not None:
        if kind not in KINDS:
            raise ImportInputError(f"unknown kind '{kind}' (known: {', '.join(KINDS)})")
        session["kind"] = kind
    with LogWriter(out, force=force, inputs=inputs) as log:
        log.metadata(topics.META_SESSION, session)
        t_prev = None
        for index, row in enumerate(rows):
            seq = row.sequence if row.sequence is not None else index + 1
            rec = _record(row, seq, index)
            if row.time_ns is not None and row.time_ns < 1000:
                raise ImportInputError(f"pair {seq}: time_ns {row.time_ns} is not a time (ns since an epoch)")
            if row.dropped:
                t = row.time_ns if row.time_ns is not None else (t_prev or time.time_ns()) + 1_000_000
            else:
                imgs, stamps = {}, {}
                for side in ("left", "right"):
                    path = getattr(row, side)
                    img = read_raw_image(path) if row.bayer else read_image(path)
                    check_size(path, img, calib, calib_source)
                    imgs[side] = img
                    try:
                        stamps[side] = path.stat().st_mtime_ns
                    except OSError as e:
                        raise ImportInputError(f"{path}: cannot read ({e.strerror})") from None
                if row.time_ns is not None:
                    t = row.time_ns
                else:
                    t = stamps["left"] if t_prev is None else max(stamps["left"], t_prev + 1_000_000)
                if row.time_ns is not None or row.skew_us is not None:
                    stamps = {"left": t, "right": t + int(round((row.skew_us or 0.0) * 1000))}
                rec.update(left_log_time_ns=t, right_log_time_ns=t, skew_ns=stamps["right"] - stamps["left"],
                           left_file=str(row.left), right_file=str(row.right))
            if t_prev is None:
                log.write_calibration(calib, t - 1000)
            if not row.dropped:
                encoding = parse.BAYER_PATTERNS[row.bayer] if row.bayer else None
                for side in ("left", "right"):
                    log.write_image(side, imgs[side], stamps[side], t, seq, encoding=encoding)
            log.write_json(topics.PAIR, rec, t + 1000, seq)
            t_prev = t
    return out


def main(args) -> int:
    """`phenorig import --left L... --right R... --calib CALIB.json --out LOG.mcap [--kind K]`, or
    `phenorig import --pairs pairs.csv --calib CALIB.json --out LOG.mcap [--kind K]`."""
    t0 = time.monotonic()
    pairs_csv, romi_dir = getattr(args, "pairs", None), getattr(args, "romi", None)
    if sum(bool(x) for x in (pairs_csv, romi_dir, args.left or args.right)) > 1:
        raise ImportInputError("give one of --pairs, --romi or --left/--right")
    if romi_dir:
        return _main_romi(args, t0)
    if not args.calib:
        raise ImportInputError("--calib CALIB.json is needed (the cameras' calibration)")
    if not pairs_csv and not (args.left and args.right):
        raise ImportInputError("give the pairs: --pairs pairs.csv, or --left and --right images")
    check_output(args.out, inputs=[args.calib], force=getattr(args, "force", False))  # early; checked again on writing
    calib = StereoCalibration.load(args.calib)
    kind = getattr(args, "kind", None)
    kind = None if kind in (None, "auto") else kind
    if pairs_csv:
        rows = parse.read_pairs_csv(pairs_csv)
        out = import_rows(rows, calib, args.out, kind, str(args.calib), source=str(pairs_csv),
                          force=getattr(args, "force", False), inputs=[args.calib, pairs_csv])
        where = f"the pairs of {pairs_csv}"
        n = sum(1 for r in rows if not r.dropped)
    else:
        pairs = paired_files(args.left, args.right)
        out = import_pairs(pairs, calib, args.out, kind, str(args.calib), force=getattr(args, "force", False),
                           inputs=[args.calib])
        where = f"{pairs[0][0].parent} and {pairs[0][1].parent}"
        n = len(pairs)
    w, h = calib.image_size
    mb = out.stat().st_size / 1e6
    print(f"wrote {out} ({mb:.1f} MB): {n} pairs of {w}x{h} from {where}, {time.monotonic() - t0:.1f} s")
    return 0


def _main_romi(args, t0: float) -> int:
    """`phenorig import --romi DIR [--colmap-metadata DIR2] --out LOG.mcap`: kind multiview."""
    from . import romi

    if args.calib:
        raise ImportInputError("--romi takes the camera from the scan's COLMAP metadata, not --calib")
    kind = getattr(args, "kind", None)
    if kind not in (None, "auto", romi.MULTIVIEW):
        raise ImportInputError(f"a ROMI scan is a {romi.MULTIVIEW} log, not {kind}")
    check_output(args.out, force=getattr(args, "force", False))
    calib, rows = romi.read_scan(args.romi, getattr(args, "colmap_metadata", None))
    box = romi.read_workspace(args.romi)
    out = import_rows(rows, calib, args.out, romi.MULTIVIEW, "the scan's COLMAP camera", source=str(args.romi),
                      force=getattr(args, "force", False),
                      session_extra={"workspace_m": json.dumps(box)} if box else None)
    w, h = calib.image_size
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): {len(rows)} pairs of consecutive views of {w}x{h} from "
          f"{args.romi}, {time.monotonic() - t0:.1f} s")
    return 0
