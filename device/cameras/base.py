"""The camera interface every backend implements (simulated now; Aravis/GenICam next).

It mirrors what an industrial camera offers: exposure, gain, a trigger source
(software or a hardware line), acquisition start/stop, and frames that carry the
camera's own frame counter and timestamp. Frames are paired by trigger id by the
caller, never by arrival order.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from protocol.errors import UserError

TRIGGER_SOURCES = ("software", "Line0")


class CameraError(UserError, RuntimeError):
    """A camera that cannot do what was asked; the message names the camera."""


class FrameTimeout(CameraError):
    """No frame arrived within the wait."""


@dataclass
class Frame:
    image: np.ndarray  # HxWx3 uint8 RGB (or HxW mono)
    frame_id: int  # the camera's frame counter since acquisition start, from 1
    timestamp_ns: int  # the camera's own clock at exposure start
    exposure_s: float
    gain: float
    extras: dict = field(default_factory=dict)  # backend-specific (the simulator's per-pixel truth)


class Camera(ABC):
    name: str

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def set_exposure(self, seconds: float) -> None: ...

    @abstractmethod
    def set_gain(self, gain: float) -> None: ...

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
