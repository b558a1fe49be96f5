"""`phenorig view LOG.mcap [--save OUT.rrd]`: a recorded log in rerun, laid out as the console's live view.

The same recording as the live one (host/live.py): each pair's images, SGBM disparity and
cloud at the live size, the exposure, gain, saturation and strobe plots, and the marks, pauses
and faults as text, on the `pair` and `session_time` timelines. With --save it writes an .rrd
(for CI, or to send); otherwise it spawns the viewer. The log is streamed pair by pair.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from protocol import images, topics
from protocol.errors import UserError
from protocol.outpath import check_output, commit, temp_beside

from .live import LIVE_WIDTH, LiveRecording

SATURATED_DN = 254


class ViewError(UserError):
    """A log that cannot be viewed; the message names the file."""


def _calibration(path: Path):
    from analysis.logread import LogError, LogReader

    try:
        return LogReader(path).info().calibration
    except LogError as e:
        if "no calibration.json" in str(e) or "attachment" in str(e):
            return None  # the images and plots still show; no disparity
        raise


def _small(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    if w <= LIVE_WIDTH:
        return img
    return cv2.resize(img, (LIVE_WIDTH, max(1, h * LIVE_WIDTH // w)), interpolation=cv2.INTER_AREA)


def _saturated_share(img: np.ndarray) -> float:
    sub = img[::4, ::4]
    return float(np.mean((sub.max(axis=2) if sub.ndim == 3 else sub) >= SATURATED_DN))


def _rgb(img: np.ndarray) -> np.ndarray:
    return np.repeat(img[:, :, None], 3, axis=2) if img.ndim == 2 else img


def log_to_recording(path: str | Path, live: LiveRecording) -> dict:
    """Stream the log into the recording; counts of what was logged."""
    path = Path(path)
    live.set_calibration(_calibration(path))
    wanted = [topics.image_topic("left"), topics.image_topic("right"), topics.PAIR, topics.LIGHT,
              topics.exposure_topic("left"), topics.exposure_topic("right"), topics.MARK, topics.SESSION,
              topics.FAULT]
    counts = {"pairs": 0, "events": 0, "scalars": 0}
    pending: dict[int, dict] = {}
    t0 = None
    try:
        with open(path, "rb") as f:
            for schema, channel, msg in make_reader(f).iter_messages(topics=wanted, log_time_order=True):
                t0 = msg.log_time if t0 is None else t0
                t = (msg.log_time - t0) / 1e9
                topic = channel.topic
                if topic.startswith("/cam/"):
                    raw = images.RawImage()
                    raw.ParseFromString(msg.data)
                    pending.setdefault(msg.sequence, {})[topic.split("/")[2]] = _rgb(images.decode_raw_image(raw))
                    continue
                rec = json.loads(msg.data)
                if topic == topics.PAIR:
                    parts = pending.pop(msg.sequence, {})
                    if rec.get("dropped") or set(parts) < {"left", "right"}:
                        continue
                    left, right = parts["left"], parts["right"]
                    live.log_pair(msg.sequence, _small(left), _small(right), t)
                    live.log_scalars(t, {f"saturated_pct/{c}": _saturated_share(img) * 100
                                         for c, img in (("left", left), ("right", right))})
                    counts["pairs"] += 1
                elif topic == topics.LIGHT:
                    live.log_scalars(t, {"strobe_us/delay": rec.get("strobe_delay_us"),
                                         "strobe_us/width": rec.get("strobe_width_us"),
                                         **{f"exposure_us/{c}": rec["exposure_s"] * 1e6 if rec.get("exposure_s")
                                            else None for c in ("left", "right")},
                                         **{f"gain/{c}": rec.get("gain") for c in ("left", "right")}})
                    counts["scalars"] += 1
                elif topic.startswith("/rig/exposure/"):
                    cam = topic.rsplit("/", 1)[1]
                    live.log_scalars(t, {f"exposure_us/{cam}": rec["exposure_s"] * 1e6, f"gain/{cam}": rec["gain"]})
                    counts["scalars"] += 1
                else:
                    text, level = _event_text(topic, rec)
                    live.log_event(t, text, level)
                    counts["events"] += 1
    except (OSError, ValueError, KeyError) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ViewError(f"{path}: not a readable phenorig log ({why})") from None
    except Exception as e:  # the mcap reader raises many kinds for one cause: a damaged file
        if isinstance(e, UserError):
            raise
        raise ViewError(f"{path}: not a readable MCAP log, it may be truncated ({type(e).__name__}: {e}); "
                        "try `phenorig recover`") from None
    return counts


def _event_text(topic: str, rec: dict) -> tuple[str, str]:
    if topic == topics.MARK:
        return f"mark: {rec.get('note', '')}", "INFO"
    if topic == topics.SESSION:
        extra = f" ({rec['note']})" if rec.get("note") else ""
        return f"session {rec.get('state')} after {rec.get('pairs_done', '?')} pairs{extra}", "INFO"
    return (f"fault: {rec.get('device')}: {rec.get('reason')}" + (" (recovered)" if rec.get("recovered") else ""),
            "WARN" if rec.get("recovered") else "ERROR")


def main(args) -> int:
    path = Path(args.log)
    if not path.is_file():
        raise ViewError(f"{path}: no such log file")
    url = tmp = None
    if args.save:
        save, force = Path(args.save), getattr(args, "force", False)
        if not save.parent.is_dir():
            raise UserError(f"{save}: cannot write the recording there (no such folder)")
        save = check_output(args.save, inputs=[path], force=force)
        tmp = temp_beside(save)
        live = LiveRecording.to_file(tmp)
    elif os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        live = LiveRecording.spawn_viewer()
    else:  # no display (a rig computer, a container): rerun's web viewer on loopback, until Ctrl-C
        live, url = LiveRecording.web_viewer(9090, 9876)
    try:
        counts = log_to_recording(path, live)
        print(f"{path}: {counts['pairs']} pairs, {counts['events']} events" +
              (f" -> {args.save}" if args.save else f" in the rerun viewer{' at ' + url if url else ''}"), flush=True)
        if url:
            print("(rerun's web viewer, on this machine only; Ctrl-C to stop)", flush=True)
            while True:
                time.sleep(3600)
    except BaseException:
        live.close()
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        raise
    live.close()
    if tmp is not None:
        commit(tmp, save, inputs=[path], force=force)
    return 0
