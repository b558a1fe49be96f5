"""The console's feed of the live rerun view (host/live.py), on its own thread.

Previews of both cameras with the same sequence make a pair; SGBM and the cloud take tens of
milliseconds, so the thread always works on the newest pair and skips the ones it could not
keep up with (the log on the rig has them all). Health and events are logged as they come.
"""

from __future__ import annotations

import base64
import logging
import queue
import threading
import time

log = logging.getLogger(__name__)


class LiveFeed:
    def __init__(self, recording):
        self.live = recording  # host.live.LiveRecording
        self._halves: dict[int, dict] = {}
        self._pairs: queue.Queue = queue.Queue(maxsize=1)
        self._other: queue.Queue = queue.Queue(maxsize=1000)
        self._stop = threading.Event()
        self.skipped = 0
        self.logged = 0
        self._t0 = time.time()
        self._session_start: float | None = None
        self._thread = threading.Thread(target=self._run, name="live-feed", daemon=True)
        self._thread.start()

    def _session_time(self) -> float:
        return time.time() - (self._session_start or self._t0)

    # -- from the console (event loop thread): quick, never blocks ------------------------------
    def set_calibration(self, calibration: dict | None) -> None:
        self._put_other(("calibration", calibration))

    def health(self, health: dict) -> None:
        session = health.get("session") or {}
        if session.get("started"):
            self._session_start = session["started"]
        self._put_other(("health", health))

    def event(self, event: dict) -> None:
        self._put_other(("event", event))

    def preview(self, msg: dict) -> None:
        seq = msg["sequence"]
        half = self._halves.setdefault(seq, {})
        half[msg["camera"]] = msg
        for old in [s for s in self._halves if s < seq - 5]:
            del self._halves[old]
        if {"left", "right"} <= set(half):
            del self._halves[seq]
            try:
                self._pairs.get_nowait()
                self.skipped += 1
            except queue.Empty:
                pass
            self._pairs.put_nowait((seq, half["left"], half["right"], self._session_time()))

    def _put_other(self, item) -> None:
        try:
            self._other.put_nowait(item)
        except queue.Full:
            pass

    # -- the thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        from protocol.calibration import StereoCalibration

        from ..live import decode_jpeg

        while not self._stop.is_set():
            try:
                while True:
                    kind, item = self._other.get_nowait()
                    if kind == "calibration":
                        self.live.set_calibration(StereoCalibration.from_dict(item, "the rig's calibration")
                                                  if item else None)
                    elif kind == "health":
                        self.live.log_health(self._session_time(), item)
                    else:
                        self.live.log_event(self._session_time(), _event_text(item),
                                            "ERROR" if item.get("event") == "fault" and not item.get("recovered")
                                            else "INFO")
            except queue.Empty:
                pass
            except Exception:
                log.exception("live: logging failed")
            try:
                seq, left, right, t = self._pairs.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                jl, jr = base64.b64decode(left["jpeg"]), base64.b64decode(right["jpeg"])
                il, ir = decode_jpeg(jl), decode_jpeg(jr)
                if il is not None and ir is not None:
                    self.live.log_pair(seq, il, ir, t, jl, jr)
                    self.logged += 1
            except Exception:
                log.exception("live: pair %s failed", seq)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.live.close()


def _event_text(e: dict) -> str:
    kind = e.get("event")
    if kind == "fault":
        return f"fault: {e.get('device')}: {e.get('reason')}" + (" (recovered)" if e.get("recovered") else "")
    if kind == "mark":
        return f"mark: {e.get('note')}"
    if kind == "session":
        return f"session {e.get('state')}" + (f": {e['log']}" if e.get("log") else "")
    return f"{kind}: " + ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("seq", "time", "event"))
