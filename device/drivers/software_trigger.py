"""A trigger controller in software, for cameras without a trigger input (UVC webcams).

It answers the trigger controller's calls (configure, strobe, dimming, arm,
fire, rate, status, events), so the acquisition engine runs a session on it
unchanged: `fire()` asks every bound camera for a frame (their
`software_trigger`, all at once so the frames arrive close together) and
queues a trigger event stamped with the host's clock. A camera's n-th frame
answers the n-th trigger, as with the hardware controller. There is no
trigger line, strobe or LED output: those settings are kept and reported, not
applied. Its pairs are not synchronised (`sync = "arrival"`): the engine then
pairs them only when the frames arrived within `[cameras] pair_tolerance_s`.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from .base import Driver
from .errors import DeviceError, DeviceTimeout, LinkClosed
from .trigger_controller import TriggerEvent, drain_events

log = logging.getLogger(__name__)


class SoftwareTrigger(Driver):
    sync = "arrival"

    def __init__(self, name: str = "software trigger", timeout_s: float = 5.0):
        super().__init__(name)
        self.timeout_s = timeout_s
        self._cameras: dict = {}
        self._pool: ThreadPoolExecutor | None = None
        self._events: queue.Queue[TriggerEvent] = queue.Queue()
        self._fire_lock = threading.Lock()
        self._next_id = 1
        self._open = False
        self._armed = False
        self._rate_stop: threading.Event | None = None
        self._lines = (0, 0)
        self._strobe = (0, 0)
        self.dimming: dict[int, int] = {}  # kept, not applied: there are no LED outputs
        self.fired = 0
        self.camera_errors = 0

    # ---- life cycle -----------------------------------------------------------------------
    def open(self) -> "SoftwareTrigger":
        self._open = True
        self._link_error = None
        return self

    def close(self) -> None:
        self._stop_rate()
        self._armed = False
        self._open = False
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _link_open(self) -> bool:
        return self._open

    def _link_counters(self) -> dict[str, int]:
        return {"fired": self.fired, "camera_errors": self.camera_errors}

    def bind_cameras(self, cameras: dict) -> None:
        """The cameras each trigger asks for a frame (the engine binds the rig's pair)."""
        self._cameras = dict(cameras)
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        self._pool = ThreadPoolExecutor(max(1, len(self._cameras)), thread_name_prefix="software-trigger")

    # ---- the controller's calls -----------------------------------------------------------
    def _need_open(self) -> None:
        if not self._open:
            raise LinkClosed(f"{self.name}: not open")

    def hello(self) -> dict:
        self._need_open()
        return {"protocol": "host", "firmware": "software", "build": "host"}

    def configure_lines(self, mask: int, pulse_us: int) -> None:
        self._need_open()
        self._lines = (mask, pulse_us)

    def set_strobe(self, delay_us: int, width_us: int) -> None:
        self._need_open()
        self._strobe = (delay_us, width_us)

    def set_dimming(self, channel: int, level: int) -> None:
        self._need_open()
        self.dimming[channel] = level

    def arm(self) -> None:
        self._need_open()
        self._armed = True

    def disarm(self) -> None:
        self._stop_rate()
        self._armed = False

    def fire(self, count: int = 1) -> None:
        """Fire now; each trigger's event is queued once every camera was asked for its frame."""
        self._need_open()
        if not self._armed:
            raise DeviceError(f"{self.name}: fire while disarmed; arm() first")
        for _ in range(count):
            self._fire_one()

    def start_rate(self, hz: float) -> None:
        self._need_open()
        if not self._armed:
            raise DeviceError(f"{self.name}: start_rate while disarmed; arm() first")
        if hz <= 0:
            raise ValueError(f"{self.name}: rate {hz} Hz must be > 0")
        self._stop_rate()
        stop = self._rate_stop = threading.Event()
        threading.Thread(target=self._run_rate, args=(1.0 / hz, stop), name="software-trigger-rate",
                         daemon=True).start()

    def stop(self) -> None:
        self._stop_rate()

    def status(self) -> dict:
        self._need_open()
        return {"armed": self._armed, "running": self._rate_stop is not None, "next_trigger_id": self._next_id,
                "controller_us": time.monotonic_ns() // 1000, "fault": 0, "fault_name": "none"}

    def wait_event(self, timeout_s: float | None = None) -> TriggerEvent:
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        try:
            return self._events.get(timeout=timeout_s)
        except queue.Empty:
            self._need_open()
            raise DeviceTimeout(f"{self.name}: no trigger event within {timeout_s:g} s") from None

    def events(self, timeout_s: float = 0.0) -> list[TriggerEvent]:
        return drain_events(self._events, timeout_s)

    # ---- internals ------------------------------------------------------------------------
    def _fire_one(self) -> None:
        with self._fire_lock:
            tid, self._next_id = self._next_id, self._next_id + 1
            fired_ns = time.monotonic_ns()
            asks = {name: self._pool.submit(cam.software_trigger) for name, cam in self._cameras.items()} \
                if self._pool is not None else {}
            for name, ask in asks.items():
                try:
                    ask.result()
                except Exception as e:  # the camera's frame will be missing: the pair becomes a drop
                    self.camera_errors += 1
                    log.warning("%s: camera %s took no frame for trigger %d: %s", self.name, name, tid, e)
            self.fired += 1
            delay, width = self._strobe
            self._events.put(TriggerEvent(tid, fired_ns // 1000, time.monotonic_ns(), delay, width, self._lines[0]))

    def _run_rate(self, period_s: float, stop: threading.Event) -> None:
        due = time.monotonic()
        while not stop.is_set():
            try:
                self._fire_one()
            except Exception as e:  # never let the rate thread die silently
                log.error("%s: free-run trigger failed: %s", self.name, e)
            due += period_s
            stop.wait(max(0.0, due - time.monotonic()))

    def _stop_rate(self) -> None:
        if self._rate_stop is not None:
            self._rate_stop.set()
            self._rate_stop = None
