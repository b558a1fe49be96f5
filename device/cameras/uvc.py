"""UVC webcams through OpenCV's VideoCapture, behind `base.Camera`: a cheap pair for a lab without GenICam.

A webcam has no trigger input, so it takes software triggers only: each
`software_trigger()` grabs the next frame the camera delivers and stamps it
with the host's monotonic clock as it arrives. Two webcams never expose on the
same edge: they go with the software trigger (`drivers/software_trigger.py`),
a stereo pair is two frames that arrived within `[cameras] pair_tolerance_s`
of each other (the engine's pairer checks it), and the log marks such pairs
unsynchronised (`sync = "arrival"` in `/rig/pair`): moving plants or a moving
rig give them a disparity error a shared trigger does not.

Whatever VideoCapture opens is a source: a V4L2 device (`/dev/video0`), a
camera index (`0`), a video file or an image sequence (`img_%03d.png`), which
is how it is tested without a webcam. Exposure and gain are asked of the
driver (V4L2 takes exposure in 100 us units, with auto exposure off); many
webcams ignore them, so the values reported are those asked for.

This module is the whole part: the camera, and the `uvc` backend of
`[cameras]` it registers (`BACKEND`). Not thread-safe: one thread per camera.
"""

from __future__ import annotations

import glob
import queue
import time

import cv2
import numpy as np

from ..rig.fields import NUM, Field
from ..rig.parts import Backend
from ..rig.parts.cameras import SIDES, describe, opened, side_of
from .base import TRIGGER_SOURCES, Camera, CameraError, CameraLinkLost, Frame, FrameTimeout

UVC_PIXEL_FORMATS = ("RGB8", "Mono8")
SYNC = "arrival"  # how a pair of these cameras is matched, as the pair record says
DEFAULT_TOLERANCE_S = 0.015  # half the frame period of a 30 fps webcam


def source_of(device: str) -> str | int:
    """A camera index for a string of digits (VideoCapture opens it as /dev/videoN), else the path as given."""
    return int(device) if device.strip().isdigit() else device


def present_devices() -> list[str]:
    """The V4L2 video devices on this machine now (a webcam often has two: frames and metadata)."""
    return sorted(glob.glob("/dev/video*"), key=lambda p: (len(p), p))


class UvcCamera(Camera):
    sync = SYNC

    def __init__(self, name: str, device: str, size: tuple[int, int] | None = None,
                 tolerance_s: float = DEFAULT_TOLERANCE_S, capture_factory=cv2.VideoCapture,
                 clock_ns=time.monotonic_ns):
        """device: a V4L2 path, a camera index, a video file or an image sequence; size: (width, height) to ask
        of the camera (None: its default); tolerance_s: how far apart in arrival its pair's frames may be."""
        if not str(device).strip():
            raise CameraError(f"camera {name}: give a device (/dev/videoN, an index, a video file or an image sequence)")
        self.name = name
        self.device = str(device)
        self.tolerance_s = tolerance_s
        self.asked_size = tuple(size) if size else None
        self._factory = capture_factory
        self._clock_ns = clock_ns
        self._cap = None
        self._acquiring = False
        self._trigger = "software"
        self._pixel_format = "RGB8"
        self._exposure_s, self._gain = 0.0, 1.0
        self._frame_size = (0, 0)
        self._region = (0, 0, 0, 0)
        self._frames: queue.Queue[Frame] = queue.Queue()
        self._count = 0
        self.counters = {"frames": 0, "incomplete": 0, "timeouts": 0}
        self.reconnects = 0

    def _who(self) -> str:
        return f"camera {self.name} ({self.device})"

    # ---- open / close ------------------------------------------------------------------
    def open(self) -> None:
        cap = self._factory(source_of(self.device))
        if not cap.isOpened():
            cap.release()
            found = present_devices()
            raise CameraError(f"{self._who()}: VideoCapture cannot open it (no such device, busy, or not a video); "
                              f"video devices present: {', '.join(found) or 'none'}")
        if self.asked_size:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.asked_size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.asked_size[1])
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if w <= 0 or h <= 0:
            cap.release()
            raise CameraError(f"{self._who()}: opened but reports no frame size")
        self._cap = cap
        self._frame_size = (w, h)
        if self._region[2] == 0 or self._region[0] + self._region[2] > w or self._region[1] + self._region[3] > h:
            self._region = (0, 0, w, h)

    def close(self) -> None:
        self._acquiring = False
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def reconnect(self, timeout_s: float = 10.0, backoff: tuple[float, float] = (0.1, 2.0)) -> None:
        """Reopen the source when it is back (a webcam replugged); frame ids restart at 1."""
        from ..drivers.errors import DeviceTimeout
        from ..drivers.reconnect import retry_with_backoff

        acquiring = self._acquiring
        self.close()
        try:
            retry_with_backoff(self.open, self._who(), timeout_s, backoff, retry_on=(CameraError,))
        except DeviceTimeout as e:
            raise CameraLinkLost(str(e)) from e
        if acquiring:
            self.start()
        self.reconnects += 1

    def _need_open(self):
        if self._cap is None:
            raise CameraError(f"{self._who()}: not open")
        return self._cap

    def _need_stopped(self, what: str) -> None:
        self._need_open()
        if self._acquiring:
            raise CameraError(f"{self._who()}: cannot change {what} while acquiring; stop() first")

    # ---- properties --------------------------------------------------------------------
    @property
    def sensor_size(self) -> tuple[int, int]:
        return self._frame_size

    @property
    def pixel_formats(self) -> tuple[str, ...]:
        return UVC_PIXEL_FORMATS

    @property
    def pixel_format(self) -> str:
        return self._pixel_format

    @property
    def region(self) -> tuple[int, int, int, int]:
        return self._region

    @property
    def binning(self) -> tuple[int, int]:
        return (1, 1)

    @property
    def exposure_s(self) -> float:
        return self._exposure_s

    @property
    def gain(self) -> float:
        return self._gain

    # ---- settings ----------------------------------------------------------------------
    def set_pixel_format(self, name: str) -> None:
        self._need_stopped("the pixel format")
        if name not in UVC_PIXEL_FORMATS:
            raise CameraError(f"{self._who()}: pixel format {name!r} not offered; it has {', '.join(UVC_PIXEL_FORMATS)}")
        self._pixel_format = name

    def set_region(self, x: int, y: int, width: int, height: int) -> None:
        """Cut out of each delivered frame (the webcam itself sends the whole frame)."""
        self._need_stopped("the region")
        w, h = self._frame_size
        if min(x, y) < 0 or width < 1 or height < 1 or x + width > w or y + height > h:
            raise CameraError(f"{self._who()}: region x={x} y={y} {width}x{height} outside the {w}x{h} frame")
        self._region = (int(x), int(y), int(width), int(height))

    def set_binning(self, bx: int, by: int) -> None:
        self._need_stopped("the binning")
        if (bx, by) != (1, 1):
            raise CameraError(f"{self._who()}: a webcam does not bin; binning must be 1x1, got {bx}x{by}")

    def set_exposure(self, seconds: float) -> None:
        cap = self._need_open()
        if not 1e-6 <= seconds <= 1.0:
            raise CameraError(f"{self._who()}: exposure {seconds} s outside 1 us .. 1 s")
        cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2 manual exposure
        cap.set(cv2.CAP_PROP_EXPOSURE, seconds * 1e4)
        self._exposure_s = float(seconds)

    def set_gain(self, gain: float) -> None:
        cap = self._need_open()
        if not 1.0 <= gain <= 16.0:
            raise CameraError(f"{self._who()}: gain {gain} outside 1 .. 16")
        cap.set(cv2.CAP_PROP_GAIN, gain)
        self._gain = float(gain)

    def set_trigger(self, source: str) -> None:
        self._need_open()
        if source not in TRIGGER_SOURCES:
            raise CameraError(f"{self._who()}: trigger source must be one of {TRIGGER_SOURCES}, got {source!r}")
        if source != "software":
            raise CameraError(f"{self._who()}: a webcam has no trigger input ({source}); it takes software "
                              "triggers only, and its pairs are matched by arrival time")
        self._trigger = source

    # ---- acquisition -------------------------------------------------------------------
    def start(self) -> None:
        self._need_open()
        self._count = 0
        self._frames = queue.Queue()
        self._acquiring = True

    def stop(self) -> None:
        self._acquiring = False

    def software_trigger(self) -> None:
        """Take the next frame the camera delivers, stamped with the host clock as it arrives."""
        cap = self._need_open()
        if not self._acquiring:
            raise CameraError(f"{self._who()}: software trigger before start()")
        self._count += 1  # a trigger that gets no frame still counts: the next frame answers the next trigger
        ok = cap.grab()
        arrival_ns = self._clock_ns()
        ok, bgr = cap.retrieve() if ok else (False, None)
        if not ok or bgr is None:
            raise CameraLinkLost(f"{self._who()}: no frame (unplugged, or the end of a file); reconnect() to go on")
        self.counters["frames"] += 1
        self._frames.put(Frame(self._shape(bgr), self._count, arrival_ns, self._exposure_s, self._gain,
                               {"arrival_ns": arrival_ns}))

    def get_frame(self, timeout_s: float) -> Frame:
        self._need_open()
        try:
            return self._frames.get(timeout=timeout_s)
        except queue.Empty:
            self.counters["timeouts"] += 1
            raise FrameTimeout(f"{self._who()}: no frame within {timeout_s:.2f} s") from None

    def _shape(self, bgr: np.ndarray) -> np.ndarray:
        x, y, w, h = self._region
        image = bgr if bgr.ndim == 3 else cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
        image = image[y:y + h, x:x + w]
        code = cv2.COLOR_BGR2GRAY if self._pixel_format == "Mono8" else cv2.COLOR_BGR2RGB
        return np.ascontiguousarray(cv2.cvtColor(image, code))


# ---- the `uvc` backend of [cameras] ---------------------------------------------------------

def _size(section: dict) -> tuple[int, int] | None:
    return tuple(section["capture_size"]) if section["capture_size"] else None


def _open(device: str, section: dict, sim):
    return opened(UvcCamera(side_of(device), section[side_of(device)]["device"], _size(section),
                            section["pair_tolerance_s"]), section)


def _check(section: dict) -> str | None:
    for side in SIDES:
        if not section[side]["device"]:
            return f"[cameras.{side}] backend 'uvc' needs device"
    if section["left"]["device"] == section["right"]["device"]:
        return f"[cameras] backend 'uvc': left and right are the same device {section['left']['device']!r}"
    return None


def _describe(device: str, cam: UvcCamera) -> str:
    grabbed = describe(device, cam)  # one frame on a software trigger, as every camera backend is checked
    w, h = cam.sensor_size
    asked = f" (asked {cam.asked_size[0]}x{cam.asked_size[1]})" if cam.asked_size not in (None, (w, h)) else ""
    return (f"opened {cam.device}, {w}x{h}{asked}, {grabbed}; "
            f"software trigger, paired by arrival within {cam.tolerance_s * 1000:g} ms (not synchronised)")


def _size_ok(v: list) -> bool:
    return v == [] or (len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and 16 <= x <= 8192
                                           for x in v))


_HEAD = {"device": Field(str, "", None, "a video device such as '/dev/video0', a camera index such as '0', "
                                        "a video file or an image sequence such as 'img_%03d.png' (uvc)")}

BACKEND = Backend(
    "cameras", "uvc", _open, lambda device, section: section[side_of(device)]["device"],
    fields={
        "pair_tolerance_s": Field(NUM, DEFAULT_TOLERANCE_S, lambda v: 0 < v <= 1.0,
                                  "seconds in (0, 1]: frames further apart are not a pair (uvc)"),
        "capture_size": Field(list, [], _size_ok, "[width, height] in pixels 16 .. 8192, or [] for the "
                                                  "camera's default (uvc)"),
        **{side: dict(_HEAD) for side in SIDES},
    },
    check=_check,
    describe=_describe,
    requires={"trigger": "software"},
)
