"""Simulated camera backend: drives a camera head of the simulated rig (hil_sim.world).

The head is the far side of this backend, like a GigE Vision device is for
Aravis: it is exposed only when its trigger line fires (or on a software
trigger), and renders the physical scene at that instant.
"""

from __future__ import annotations

import queue

from .base import TRIGGER_SOURCES, Camera, CameraError, Frame, FrameTimeout


class SimCamera(Camera):
    def __init__(self, name: str, head):
        self.name = name
        self._head = head
        self._open = False

    def open(self) -> None:
        self._head.connect()
        self._open = True

    def close(self) -> None:
        if self._open:
            self._head.stop()
            self._head.disconnect()
            self._open = False

    def _need_open(self) -> None:
        if not self._open:
            raise CameraError(f"camera {self.name}: not open")

    def set_exposure(self, seconds: float) -> None:
        self._need_open()
        if not 1e-6 <= seconds <= 1.0:
            raise CameraError(f"camera {self.name}: exposure {seconds} s outside 1 us .. 1 s")
        self._head.exposure_s = float(seconds)

    def set_gain(self, gain: float) -> None:
        self._need_open()
        if not 1.0 <= gain <= 16.0:
            raise CameraError(f"camera {self.name}: gain {gain} outside 1 .. 16")
        self._head.gain = float(gain)

    def set_trigger(self, source: str) -> None:
        self._need_open()
        if source not in TRIGGER_SOURCES:
            raise CameraError(f"camera {self.name}: trigger source must be one of {TRIGGER_SOURCES}, got {source!r}")
        self._head.trigger_source = source

    def start(self) -> None:
        self._need_open()
        self._head.start()

    def stop(self) -> None:
        self._head.stop()

    def software_trigger(self) -> None:
        self._need_open()
        if self._head.trigger_source != "software":
            raise CameraError(f"camera {self.name}: software trigger while triggered by {self._head.trigger_source}")
        self._head.software_trigger()

    def get_frame(self, timeout_s: float) -> Frame:
        self._need_open()
        try:
            f = self._head.frames.get(timeout=timeout_s)
        except queue.Empty:
            raise FrameTimeout(f"camera {self.name}: no frame within {timeout_s:.2f} s") from None
        return Frame(f["image"], f["frame_id"], f["timestamp_ns"], f["exposure_s"], f["gain"], f.get("truth", {}))
