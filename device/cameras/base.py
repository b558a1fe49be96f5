"""The camera interface every backend implements (simulated, Aravis/GenICam).

It mirrors what an industrial camera offers: exposure, gain, a trigger source
(software or a hardware line), a pixel format, a region of interest and binning,
acquisition start/stop, and frames that carry the camera's own frame counter and
timestamp. Frames are paired by trigger id by the caller, never by arrival order.

Region and binning follow GenICam: the region is in binned pixels, so set the
binning first (changing the binning may move or shrink the region).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from protocol.errors import UserError

from ..drivers.errors import LinkClosed

TRIGGER_SOURCES = ("software", "Line0")


class CameraError(UserError, RuntimeError):
    """A camera that cannot do what was asked; the message names the camera."""


class FrameTimeout(CameraError):
    """No frame arrived within the wait."""


class CameraLinkLost(CameraError, LinkClosed):
    """The camera stopped answering (unplugged, powered off, process gone); reconnect to go on.

    Also a LinkClosed, so code that handles any driver's lost link handles a camera's.
    """


@dataclass
class Frame:
    image: np.ndarray  # HxWx3 uint8 RGB (or HxW mono: uint8, uint16 for formats deeper than 8 bit)
    frame_id: int  # the camera's frame counter since acquisition start, from 1
    timestamp_ns: int  # the camera's own clock at exposure start
    exposure_s: float
    gain: float
    extras: dict = field(default_factory=dict)  # backend-specific (the simulator's per-pixel truth)
    encoding: str | None = None  # the log encoding of a raw sensor image, e.g. "bayer_rggb8" (None: RGB or mono)


class Camera(ABC):
    name: str

    # How a pair of these cameras is matched, as the pair record says: "trigger" (one edge exposes both,
    # paired by trigger id) or "arrival" (free cameras, paired by host arrival time: not synchronised).
    sync = "trigger"

    # Acquisition health since construction: frames delivered, frames the transport lost part of
    # (dropped, never returned), and waits that ended without a frame.
    counters: dict

    @property
    @abstractmethod
    def sensor_size(self) -> tuple[int, int]:
        """(width, height) of the full sensor in unbinned pixels."""

    @property
    @abstractmethod
    def pixel_formats(self) -> tuple[str, ...]:
        """GenICam names of the pixel formats this camera offers and this backend decodes."""

    @property
    @abstractmethod
    def pixel_format(self) -> str: ...

    @property
    @abstractmethod
    def region(self) -> tuple[int, int, int, int]:
        """(x, y, width, height) of the region of interest, in binned pixels."""

    @property
    @abstractmethod
    def binning(self) -> tuple[int, int]: ...

    @property
    @abstractmethod
    def exposure_s(self) -> float:
        """The exposure the camera reports (it may round what was set)."""

    @property
    @abstractmethod
    def gain(self) -> float:
        """The gain the camera reports (it may round what was set)."""

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def set_exposure(self, seconds: float) -> None: ...

    @abstractmethod
    def set_gain(self, gain: float) -> None: ...

    @abstractmethod
    def set_pixel_format(self, name: str) -> None:
        """A GenICam pixel format name (Mono8, BayerRG8, RGB8, ...) from pixel_formats.

        Frames are RGB HxWx3 for colour formats (Bayer is demosaiced) and HxW for mono.
        """

    @abstractmethod
    def set_region(self, x: int, y: int, width: int, height: int) -> None:
        """Region of interest in binned pixels; refused (CameraError) outside the sensor."""

    @abstractmethod
    def set_binning(self, bx: int, by: int) -> None:
        """Horizontal and vertical binning factors; refused outside the camera's range."""

    @abstractmethod
    def set_trigger(self, source: str) -> None:
        """'software' or 'Line0' (hardware trigger input)."""

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    @abstractmethod
    def software_trigger(self) -> None: ...

    @abstractmethod
    def get_frame(self, timeout_s: float) -> Frame:
        """The next frame, or FrameTimeout after timeout_s."""

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()
