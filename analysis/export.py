"""`phenorig export LOG.mcap DIR`: a log's pairs as files another tool (or `phenorig import --pairs`) reads.

DIR receives every pair's left and right image as recorded, as lossless PNG (``NNNNNN_left.png``,
``NNNNNN_right.png``; a raw Bayer log's mosaics demosaiced to RGB as the analysis sees them, or kept
as single-channel mosaics with ``raw=True``, their pattern in the ``bayer`` column), the log's
``calibration.json`` as recorded, and ``pairs.csv`` (analysis/pairs_csv.py) with one row per pair,
every field the rig recorded: dropped pairs are rows with ``dropped`` set and no file names. Each
camera's exposure and gain are the ones in force at the pair (the rig's exposure decisions and
light state before it). Simulator truth (``/sim/*``) is not exported: it is not part of what a rig
records.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from protocol import images, topics
from protocol.errors import UserError

from .logread import LogError
from .pairs_csv import BAYER_PATTERNS, format_bool, format_float, format_pose, write_pairs_csv

SIDES = ("left", "right")


class ExportError(UserError, ValueError):
    """An export that cannot be made; the message names the file or folder."""


def _image(schema, message, raw: bool) -> tuple[np.ndarray, str | None]:
    """The image's pixels and its Bayer pattern (None for RGB / mono), demosaiced unless raw."""
    if schema.name == "foxglove.RawImage":
        msg = images.RawImage()
        msg.ParseFromString(message.data)
        if msg.encoding in images.BAYER_ENCODINGS:
            pattern = next(p for p, e in BAYER_PATTERNS.items() if e == msg.encoding)
            return (images.decode_raw_image(msg, demosaic=False), pattern) if raw else (images.decode_raw_image(msg), None)
        return images.decode_raw_image(msg), None
    msg = images.CompressedImage()
    msg.ParseFromString(message.data)
    return images.decode_compressed_image(msg), None


def _write_png(path: Path, image: np.ndarray) -> None:
    src = image[:, :, ::-1] if image.ndim == 3 else image
    if not cv2.imwrite(str(path), src, [cv2.IMWRITE_PNG_COMPRESSION, 3]):
        raise ExportError(f"{path}: cannot write the image")


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise ExportError(f"{out}: the folder is not empty (export into a new or empty folder)")


def export_log(log: str | Path, out: str | Path, raw: bool = False) -> dict:
    """Export the log into the folder out; returns counts (pairs, dropped, images)."""
    log, out = Path(log), Path(out)
    if not log.is_file():
        raise LogError(f"{log}: no such log file")
    _check_out(out)
    image_topics = {topics.image_topic(s): s for s in SIDES}
    exposure_topics = {topics.exposure_topic(s): s for s in SIDES}
    wanted = [*image_topics, *exposure_topics, topics.PAIR, topics.LIGHT]
    rows, pending = [], {}
    light: dict = {}
    decided: dict[str, dict] = {}
    counts = {"pairs": 0, "dropped": 0, "images": 0}
    calib_text = None
    try:
        with open(log, "rb") as f:
            reader = make_reader(f)
            for att in reader.iter_attachments():
                if att.name == topics.ATTACH_CALIBRATION:
                    calib_text = att.data
            if calib_text is None:
                raise LogError(f"{log}: the log has no {topics.ATTACH_CALIBRATION} attachment")
            out.mkdir(parents=True, exist_ok=True)
            (out / topics.ATTACH_CALIBRATION).write_bytes(calib_text)
            for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=True):
                topic = channel.topic
                if topic in image_topics:
                    pending.setdefault(message.sequence, {})[image_topics[topic]] = (
                        *_image(schema, message, raw), message.log_time)
                elif topic in exposure_topics:
                    decided[exposure_topics[topic]] = json.loads(message.data)
                elif topic == topics.LIGHT:
                    light = json.loads(message.data)
                else:
                    record = json.loads(message.data)
                    parts = pending.pop(message.sequence, {})
                    rows.append(_row(message, record, parts, light, decided, out, counts))
    except (LogError, ExportError):
        raise
    except OSError:
        raise
    except Exception as e:  # noqa: BLE001 - the mcap library raises many types for one cause: a bad file
        what = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise LogError(f"{log}: not a readable MCAP log, it may be truncated or corrupt ({what})") from None
    if not rows:
        raise LogError(f"{log}: the log has no pair records to export")
    write_pairs_csv(out / "pairs.csv", rows, raw=raw)
    return counts


def log_kind(log: str | Path) -> str:
    """The analysis kind of the log (what `phenorig import --kind` should be told to get it back)."""
    from .logread import LogReader
    from .pipeline import detect_kind

    return detect_kind(LogReader(log).info())


def _row(message, record: dict, parts: dict, light: dict, decided: dict, out: Path, counts: dict) -> dict:
    seq = message.sequence
    dropped = bool(record.get("dropped")) or any(s not in parts for s in SIDES)
    row = {"sequence": str(seq), "view": "" if record.get("view") is None else str(int(record["view"])),
           "dropped": format_bool(dropped),
           "projection": format_bool(record.get("projection")),
           "distance_m": format_float(record.get("distance_m")),
           "skew_us": "" if record.get("skew_ns") is None else repr(int(record["skew_ns"]) / 1000),
           "turntable_angle_deg": ("" if record.get("turntable_angle_rad") is None
                                   else repr(math.degrees(float(record["turntable_angle_rad"]))))}
    for key in ("world_from_left", "world_from_right"):
        if record.get(key) is not None:
            row[key] = format_pose(record[key])
    for side in SIDES:
        exposure = record.get(f"{side}_exposure_s", decided.get(side, {}).get("exposure_s", light.get("exposure_s")))
        gain = record.get(f"{side}_gain", decided.get(side, {}).get("gain", light.get("gain")))
        row[f"exposure_s_{side}"], row[f"gain_{side}"] = format_float(exposure), format_float(gain)
    if dropped:
        row["time_ns"] = str(message.log_time)
        counts["dropped"] += 1
        return row
    row["time_ns"] = str(parts["left"][2])
    for side in SIDES:
        image, pattern, _ = parts[side]
        name = f"{seq:06d}_{side}.png"
        _write_png(out / name, image)
        row[side] = name
        if pattern:
            row["bayer"] = pattern
        counts["images"] += 1
    counts["pairs"] += 1
    return row


def main(args) -> int:
    """`phenorig export LOG.mcap DIR [--raw]`"""
    t0 = time.monotonic()
    c = export_log(args.log, args.out, raw=getattr(args, "raw", False))
    dropped = f", {c['dropped']} dropped" if c["dropped"] else ""
    kind = log_kind(args.log)
    print(f"exported {c['pairs']} pairs{dropped} of {args.log} -> {args.out}/pairs.csv, calibration.json and "
          f"{c['images']} PNG images, {time.monotonic() - t0:.1f} s; a {kind} log: import it back with "
          f"--kind {kind}")
    return 0
