"""The physical model that couples the twins: turntable angle, trigger, strobe, cameras.

When the trigger controller twin fires, each camera head on a fired line is
exposed: the frame shows the scene at the turntable's angle at that instant,
lit by the strobe for as long as its pulse overlaps the camera's exposure
window, scaled by the LED dimming level the controller's PWM outputs are at
(``strobe_level_source``). Rendering runs on a worker thread so the
controller's clock never waits on it. ``CameraHead.drop_next(n)`` withholds
the next n exposures (the frame counter still advances, as a GigE camera's
block id does when the transport loses a frame), for drop-handling tests.
A head that stops acquiring (AcquisitionStop) drops its exposures still
waiting for their render at once, as a camera discards frames it has not sent,
so a session that ends early never spends the machine on frames nobody takes.
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time

from .render import AMBIENT_DN_PER_S

# Time from the trigger edge to the start of exposure in the simulated cameras
# (industrial cameras have a fixed trigger latency of tens to hundreds of us).
EXPOSURE_LATENCY_US = 100

# The ambient light at which the renderer's ambient term is AMBIENT_DN_PER_S (a lit lab room).
REFERENCE_AMBIENT_LUX = 500.0


class CameraHead:
    """The simulated camera device: settings, acquisition state, a frame buffer queue."""

    def __init__(self, world: "SimWorld", side: str, line: int, clock_offset_ns: int):
        self.world = world
        self.side = side  # "left" or "right" of the stereo renderer
        self.line = line  # trigger line bit
        self.exposure_s = 0.0003
        self.gain = 1.0
        self.trigger_source = "Line0"
        self.frames: queue.Queue = queue.Queue(maxsize=64)
        self.connected = False
        self.acquiring = False
        self.frame_counter = 0
        self.epoch = 0  # acquisition runs since connect: a render queued in one run is never delivered in another
        self._clock_offset_ns = clock_offset_ns
        self.dropped = 0  # frames lost to a full buffer queue
        self.withheld = 0  # frames lost on purpose (drop_next)
        self._withhold_next = 0
        self._withhold_ids: set[int] = set()
        self._fault_lock = threading.Lock()

    def drop_next(self, n: int = 1) -> None:
        """Fault injection: expose the next n triggers but never deliver their frames."""
        with self._fault_lock:
            self._withhold_next += n

    def _count_exposure(self) -> int:
        """Advance the frame counter for one exposure; remember it if it is to be withheld."""
        with self._fault_lock:
            self.frame_counter += 1
            if self._withhold_next > 0:
                self._withhold_next -= 1
                self._withhold_ids.add(self.frame_counter)
            return self.frame_counter

    def connect(self) -> None:
        if not self.world.camera_present(self.side):
            raise ConnectionError(f"simulated camera {self.side}: unplugged")
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    def start(self) -> None:
        with self._fault_lock:
            self.frame_counter = 0
            self._withhold_ids.clear()
            self.epoch += 1
        while not self.frames.empty():
            self.frames.get_nowait()
        self.acquiring = True

    def stop(self) -> None:
        """AcquisitionStop: exposures of this head still waiting for their render are dropped now."""
        self.acquiring = False
        with self._fault_lock:
            self.epoch += 1
        self.world.discard_exposures(self)

    def software_trigger(self) -> None:
        self.world.expose([self], time.monotonic_ns(), strobe_window_us=None)

    def device_time_ns(self, host_ns: int) -> int:
        return host_ns + self._clock_offset_ns

    def deliver(self, frame: dict, epoch: int) -> None:
        with self._fault_lock:
            if epoch != self.epoch or not self.acquiring:  # rendered for an acquisition that has ended
                return
            if frame["frame_id"] in self._withhold_ids:
                self._withhold_ids.discard(frame["frame_id"])
                self.withheld += 1
                return
        try:
            self.frames.put_nowait(frame)
        except queue.Full:
            self.dropped += 1


class SimWorld:
    """Scene + renderer + the state the twins share (angle source, unplugged cameras)."""

    def __init__(self, renderer, angle_deg_source, record_truth: bool = True, noise_seed: int = 0,
                 ambient_lux: float = REFERENCE_AMBIENT_LUX, strobe_level_source=None,
                 travel_m_source=None, field_scene=None):
        """strobe_level_source: callable -> 0..1, the LED dimming level now (None: always full).

        A field pass: travel_m_source is the vehicle's travelled distance (the rig moves along
        the row by it) and field_scene the row, swayed by the wind at each trigger's instant.
        """
        self.travel_m_source = travel_m_source
        self.field_scene = field_scene
        self._t0 = time.monotonic()
        self.renderer = renderer
        self.strobe_level_source = strobe_level_source
        self.exposure_latency_us = EXPOSURE_LATENCY_US  # what the cameras' datasheet would say
        self.angle_deg_source = angle_deg_source  # callable: the turntable's physical angle now
        self.record_truth = record_truth
        self.noise_seed = noise_seed  # sensor noise is reproducible: seeded by (seed, frame number)
        # Sun or room light on the scene: the light sensor twin reads it, and it adds to every exposure.
        self.ambient_lux = ambient_lux
        self.heads = {
            "left": CameraHead(self, "left", 0b01, clock_offset_ns=1_000_000_000),
            "right": CameraHead(self, "right", 0b10, clock_offset_ns=2_000_000_000),
        }
        self._unplugged: set[str] = set()
        # The controller clock's offset from the host's monotonic clock (us), when the trigger twin
        # says it: an edge then exposes the cameras at its own instant, not when its callback ran.
        self.controller_offset_us: int | None = None
        self._jobs: collections.deque = collections.deque()  # exposures waiting for their render
        self._jobs_cv = threading.Condition()
        self.discarded = 0  # exposures dropped unrendered (their heads stopped acquiring)
        self._worker = threading.Thread(target=self._render_loop, name="sim-render", daemon=True)
        self._worker.start()
        self.renders = 0

    def ambient_dn_per_s(self) -> float:
        """The renderer's ambient term for the light on the scene now."""
        return AMBIENT_DN_PER_S * self.ambient_lux / REFERENCE_AMBIENT_LUX

    def camera_present(self, side: str) -> bool:
        return side not in self._unplugged

    def unplug_camera(self, side: str) -> None:
        """Pull a camera's cable: it stops answering and loses its acquisition state."""
        self._unplugged.add(side)
        head = self.heads[side]
        head.connected = head.acquiring = False

    def replug_camera(self, side: str) -> None:
        self._unplugged.discard(side)

    def on_fire(self, trigger_id: int, t_us: int, lines_mask: int, strobe_delay_us: int, strobe_width_us: int) -> None:
        """Callback of the trigger controller twin: a trigger edge on the lines in lines_mask."""
        heads = [h for h in self.heads.values()
                 if h.connected and h.acquiring and h.trigger_source == "Line0" and lines_mask & h.line]
        if heads:
            host_ns = time.monotonic_ns() if self.controller_offset_us is None else \
                (t_us - self.controller_offset_us) * 1000
            self.expose(heads, host_ns, (strobe_delay_us, strobe_width_us))

    def expose(self, heads, host_ns: int, strobe_window_us) -> None:
        """Freeze the instant (angle now), then render off-thread."""
        angle_deg = float(self.angle_deg_source())
        level = 1.0 if self.strobe_level_source is None else min(1.0, max(0.0, float(self.strobe_level_source())))
        travel_m = float(self.travel_m_source()) if self.travel_m_source is not None else 0.0
        t_s = time.monotonic() - self._t0
        counters = [h._count_exposure() for h in heads]
        with self._jobs_cv:
            self._jobs.append(([(h, n, h.epoch) for h, n in zip(heads, counters)], host_ns, angle_deg,
                               strobe_window_us, level, travel_m, t_s))
            self._jobs_cv.notify()

    @property
    def pending_renders(self) -> int:
        """Exposures waiting for their render (the one under way not included)."""
        with self._jobs_cv:
            return len(self._jobs)

    def discard_exposures(self, head: CameraHead) -> None:
        """Forget head's exposures still waiting for their render; a job left with no head is dropped."""
        with self._jobs_cv:
            kept = collections.deque()
            for job in self._jobs:
                if job is None:  # closing
                    kept.append(job)
                    continue
                shots = [s for s in job[0] if s[0] is not head]
                if shots:
                    kept.append((shots, *job[1:]))
                else:
                    self.discarded += 1
            self._jobs = kept

    @staticmethod
    def strobe_overlap_s(exposure_s: float, strobe_window_us) -> float:
        """Seconds of the exposure window [latency, latency + exposure] lit by the strobe."""
        if strobe_window_us is None:
            return 0.0
        delay, width = strobe_window_us
        start = EXPOSURE_LATENCY_US * 1e-6
        end = start + exposure_s
        return max(0.0, min(end, (delay + width) * 1e-6) - max(start, delay * 1e-6))

    def close(self) -> None:
        """Stop rendering: exposures still queued are discarded (nobody takes their frames any more)."""
        with self._jobs_cv:
            self.discarded += len(self._jobs)
            self._jobs.clear()
            self._jobs.append(None)
            self._jobs_cv.notify()
        self._worker.join(timeout=5)

    def _next_job(self):
        """The oldest exposure whose heads still acquire in the run it was taken in (None: closing)."""
        with self._jobs_cv:
            while True:
                while not self._jobs:
                    self._jobs_cv.wait()
                job = self._jobs.popleft()
                if job is None:
                    return None
                shots = [s for s in job[0] if s[0].acquiring and s[0].epoch == s[2]]
                if shots:
                    return (shots, *job[1:])
                self.discarded += 1

    def _render_loop(self) -> None:
        while (job := self._next_job()) is not None:
            shots, host_ns, angle_deg, strobe, level, travel_m, t_s = job
            field = {} if self.field_scene is None else {
                "rig_offset_m": (travel_m, 0.0, 0.0), "surfaces": self.field_scene.at_time(t_s)}
            # The scene's truth at this trigger's instant (leaves sway), recorded with the pair (/sim/pair_truth).
            pair_truth = (self.field_scene.pair_truth(t_s, travel_m) if self.record_truth
                          and hasattr(self.field_scene, "pair_truth") else None)
            # One render per distinct camera setting (normally one for the pair).
            by_setting: dict[tuple, list] = {}
            for h, n, epoch in shots:
                by_setting.setdefault((h.exposure_s, h.gain), []).append((h, n, epoch))
            for (exposure_s, gain), group in by_setting.items():
                out = self.renderer.render(
                    math.radians(angle_deg), exposure_s=exposure_s, gain=gain,
                    strobe_overlap_s=self.strobe_overlap_s(exposure_s, strobe) * level,
                    ambient=self.ambient_dn_per_s(),
                    noise_seed=(self.noise_seed * 100_003 + group[0][1]) & 0xFFFFFFFF, **field)
                self.renders += 1
                for h, n, epoch in group:
                    view = out.left if h.side == "left" else out.right
                    truth = {"depth": view.depth, "labels": view.labels, "angle_deg": angle_deg,
                             "travel_m": travel_m, "time_s": t_s} if self.record_truth else {}
                    if pair_truth is not None:
                        truth["pair_truth"] = pair_truth
                    h.deliver({"image": view.image, "frame_id": n, "timestamp_ns": h.device_time_ns(host_ns),
                               "exposure_s": exposure_s, "gain": gain, "truth": truth}, epoch)
