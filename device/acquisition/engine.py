"""The acquisition engine: trigger, cameras, pairing, light and the log of one session.

Threads, and why: one reader per camera (a camera's frames must be taken off
its queue as they come, or its buffers overflow at 42 pairs/s), one thread
for the controller's trigger events (they come while the caller is blocked
in a move or a sleep), and one writer that turns the Pairer's outcomes into
log records in the order they were decided, so the readers never wait on the
disk. Each outcome gets the session's next MCAP sequence number (unique even
when the controller restarts its ids after a reconnect).

Captures the caller asks for (turntable views, single shots, distance steps)
queue a ticket before firing; the event thread gives each trigger event the
oldest waiting ticket, whose context (view, angle, projection, distance) goes
into the pair record. Free-run triggers take the stream context instead.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable

from protocol import images, topics

from ..cameras.base import CameraError, FrameTimeout
from ..rig.config import ConfigError
from ..drivers.errors import DeviceError, DeviceTimeout, LinkClosed
from ..drivers.trigger_controller import ControllerFault
from .recorder import RecorderStopped
from .light import DEFAULT_TRIGGER_LATENCY_US, Light
from .exposure import ExposureLoop
from .pairing import Drop, Pair, Pairer

log = logging.getLogger(__name__)

BOTH_LINES = 0b11
POLL_S = 0.05


class _Ticket:
    def __init__(self, context: dict):
        self.context = context
        self.trigger_id: int | None = None
        self.result: Pair | Drop | None = None
        self.done = threading.Event()


class AcquisitionEngine:
    def __init__(self, rig, recorder, pair_timeout_s: float | None = None, mode: str | None = None,
                 config=None):
        self.rig, self.rec, self.cfg = rig, recorder, config or rig.config  # config: a session's own plan
        self.trigger = rig.trigger
        self.cameras = rig.cameras
        self.relay = rig.parts.get("relay")
        self.odometry = rig.parts.get("odometry")
        self.mode = mode or self.cfg["plan"]["mode"]
        self.frame_timeout_s = self.cfg["cameras"]["frame_timeout_s"]
        # "trigger": one edge exposes both cameras; "arrival": a software trigger asks free cameras (webcams)
        # for frames, paired only if they arrived within [cameras] pair_tolerance_s, and the pairs say so
        self.sync = getattr(self.trigger, "sync", "trigger")
        if hasattr(self.trigger, "bind_cameras"):
            self.trigger.bind_cameras(self.cameras)
        gap = self.cfg["cameras"].get("pair_tolerance_s") if self.sync == "arrival" else None
        self.pairer = Pairer(tuple(self.cameras), pair_timeout_s or self.frame_timeout_s, max_gap_s=gap)
        self.light = Light(self.trigger, self.relay, self.cfg["light"]["projector_relays"], recorder,
                           self._trigger_latency_us())
        self.light.exposure_s = self.cfg["cameras"]["exposure_s"]
        self.sequence = 0
        self.stream_context: dict = {}
        self.counters = {"recorded": 0, "record_errors": 0, "events": 0, "controller_faults": 0, "camera_errors": 0,
                         "unrecorded": 0}  # unrecorded: outcomes after the recorder stopped (disk full, signal)
        self._stop_reported = False
        self._callbacks: list[Callable] = []
        self._lock = threading.Lock()
        self._tickets: collections.deque[_Ticket] = collections.deque()
        self._by_trigger: dict[int, _Ticket] = {}
        self._event_budget: int | None = None  # free-run with a pair limit: events still accepted
        self.budget_spent = threading.Event()
        self.last_trigger_id: int | None = None
        self.streaming = False
        self._stop_threads = threading.Event()
        self._pause_readers = threading.Event()
        self._readers_idle = {name: threading.Event() for name in self.cameras}
        self._threads: list[threading.Thread] = []
        self._started_at: float | None = None
        self._rate_window: collections.deque[float] = collections.deque(maxlen=200)
        self.device_states: dict[str, str] = {}
        self.gain = float(self.cfg["cameras"]["gain"])
        self.exposure_loop: ExposureLoop | None = None
        self.fault_listeners: list[Callable] = []  # listener(device, reason, recovered): the logger's health
        # Pause: the operator asks (pause_requested), the mode's runner stops triggering at its next safe
        # point and holds (paused) until resume; the log stays open, both changes go to /rig/session.
        self.pause_requested = threading.Event()
        self._resumed = threading.Event()
        self.paused = threading.Event()
        self.paused_total_s = 0.0
        self._pause_note: str | None = None

    # ---- lifecycle -------------------------------------------------------
    def _trigger_latency_us(self) -> float:
        """The cameras' trigger latency: a driver constant where the camera states one, the sim's from the twin."""
        sim = getattr(self.rig, "sim", None)
        if self.cfg["cameras"]["backend"] == "sim" and sim is not None and sim.world is not None:
            return float(sim.world.exposure_latency_us)
        return float(max(getattr(c, "trigger_latency_us", DEFAULT_TRIGGER_LATENCY_US) for c in self.cameras.values()))

    def start(self) -> None:
        """Configure and check the light, start the cameras, start the threads, then arm."""
        if self.mode not in ("turntable", "single") and self.cfg["plan"]["projection"] == "both":
            raise ConfigError(f"{self.cfg.source}: [plan] projection 'both' needs step-and-shoot "
                              f"(mode 'turntable' or 'single'), not '{self.mode}'")
        self._started_at = time.monotonic()
        self._configure_and_arm(first=True)
        if self.cfg["light"]["auto_exposure"]:
            self.set_auto_exposure(True)
        for name, cam in self.cameras.items():
            self._spawn(self._read_loop, f"acq-reader-{name}", name, cam)
        self._spawn(self._event_loop, "acq-events")
        self._spawn(self._write_loop, "acq-writer")
        self.trigger.arm()

    def _configure_and_arm(self, first: bool) -> None:
        """Everything up to (not including) ARM; cameras restart so frame n answers trigger n again."""
        c, trig = self.cfg, self.trigger
        trig.hello()
        trig.configure_lines(BOTH_LINES, c["trigger"]["pulse_us"])
        delay, width = (c["trigger"]["strobe_delay_us"], c["trigger"]["strobe_width_us"]) if first else \
            (self.light.delay_us, self.light.width_us)
        self.light.set_strobe(delay, width, c["cameras"]["exposure_s"] if first else None)
        self.light.set_dimming(c["light"]["dimming"] if first else self.light.dimming)
        if first and self.relay is not None and self.light.projector_relays:
            self.light.set_projectors(c["plan"]["projection"] == "on")
        for cam in self.cameras.values():
            cam.stop()
            cam.set_exposure(self.light.exposure_s)
            cam.set_gain(c["cameras"]["gain"] if first else self.gain)
            cam.set_trigger("software" if self.sync == "arrival" else "Line0")
            cam.start()
        trig.events()  # events of an earlier epoch must not meet this one's tickets
        self.pairer.rebase(trig.status()["next_trigger_id"])

    def rearm(self) -> None:
        """After the controller came back (reconnect): restart cameras and pairing, arm again."""
        self._pause_readers.set()
        for idle in self._readers_idle.values():
            idle.wait(2.0)
        try:
            with self._lock:
                for t in self._tickets:
                    t.done.set()
                self._tickets.clear()
            self._configure_and_arm(first=False)
        finally:
            self._pause_readers.clear()
        self.trigger.arm()

    def stop(self, drain_s: float | None = None) -> None:
        """Stop triggering, let the frames in flight pair (up to drain_s), stop threads and cameras."""
        if self.recording_stopped:  # nothing more can be recorded: the cameras stop exposing now
            self._stop_cameras()
        if self.streaming:
            self.stop_streaming()
        try:
            self.trigger.disarm()
        except DeviceError:
            pass  # gone already: nothing more will fire
        if self.recording_stopped:  # frames in flight could not be recorded: do not wait for them
            self.pairer.seal(self.last_trigger_id)
            drain_s = 0.0
        self.wait_idle(self.pairer.timeout_s if drain_s is None else drain_s)
        self.pairer.flush("acquisition stopped before its frames came")
        self.wait_idle(2.0)
        self._stop_threads.set()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        self._stop_cameras()
        if self.relay is not None and self.light.projectors_on:
            try:
                self.light.set_projectors(False)
            except DeviceError:
                pass

    def _stop_cameras(self) -> None:
        """AcquisitionStop on every camera, its reader held first (a camera is driven by one thread at a time)."""
        self._pause_readers.set()
        if any(t.is_alive() for t in self._threads):
            for idle in self._readers_idle.values():
                idle.wait(2.0)
        for cam in self.cameras.values():
            try:
                cam.stop()
            except (DeviceError, CameraError):
                pass

    def wait_idle(self, timeout_s: float) -> bool:
        """True once every fired capture has its trigger event, nothing is pending in the pairer and
        every outcome is written."""
        deadline = time.monotonic() + timeout_s
        while (self.pairer.pending or not self.pairer.results.empty() or self._writing
               or self._tickets or self._by_trigger):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    _writing = False

    @property
    def recording_stopped(self) -> str | None:
        """Why the recorder takes no more writes (disk full, a signal, a write error), else None."""
        return self.rec.halt_reason

    def report_recording_stopped(self) -> None:
        """Tell the fault listeners, once, that the recording stopped (the recorder logs it in the file)."""
        with self._lock:
            if self._stop_reported or self.recording_stopped is None:
                return
            self._stop_reported = True
        reason = f"recording stopped: {self.recording_stopped}"
        log.info("acquisition: %s; the session ends", reason)
        self._notify("recorder", reason, False)

    def _spawn(self, fn, name, *args) -> None:
        t = threading.Thread(target=fn, args=args, name=name, daemon=True)
        self._threads.append(t)
        t.start()

    # ---- captures ----------------------------------------------------------
    def capture(self, context: dict | None = None) -> Pair | Drop:
        """Fire one trigger and wait for its outcome (recorded with context in the pair record).
        LinkClosed / DeviceTimeout when the controller is gone or never answered the fire."""
        if self.streaming:
            raise DeviceError("acquisition: a single capture cannot be fired while free-running; stop it first")
        self._check_recording()
        self.pairer.unseal()  # a stream stopped for a pause sealed the pairer; this trigger is a new one
        ticket = self.queue_capture(context or {})
        try:
            self.trigger.fire()
        except BaseException:
            self._forget(ticket)
            raise
        event_deadline = time.monotonic() + self.frame_timeout_s
        result_deadline = event_deadline + 2 * self.pairer.timeout_s + 1.0
        while not ticket.done.wait(0.02):
            now = time.monotonic()
            if self.recording_stopped:
                self._forget(ticket)
                self._check_recording()
            if ticket.trigger_id is None:
                if not self.trigger.connected:
                    self._forget(ticket)
                    raise LinkClosed(f"{self.trigger.name}: link lost before the trigger event came")
                if now > event_deadline:
                    self._forget(ticket)
                    raise DeviceTimeout(f"{self.trigger.name}: no trigger event within {self.frame_timeout_s:g} s")
            elif now > result_deadline:
                raise DeviceTimeout(f"acquisition: trigger {ticket.trigger_id} never resolved")
        if ticket.result is None:
            self._check_recording()
            raise LinkClosed(f"{self.trigger.name}: controller re-armed before trigger {ticket.trigger_id} resolved")
        return ticket.result

    def _check_recording(self) -> None:
        """RecorderStopped once the recorder takes no more writes: a capture then cannot be recorded."""
        if self.recording_stopped:
            self.report_recording_stopped()
            raise RecorderStopped(f"{self.rec.path}: recording stopped: {self.recording_stopped}")

    def shoot_once(self, context: dict | None = None) -> Pair | Drop:
        """One pair now (the console's button)."""
        return self.capture({"mode": "single", **(context or {})})

    def queue_capture(self, context: dict) -> _Ticket:
        """A ticket for the next trigger event (call before firing)."""
        ticket = _Ticket(context)
        with self._lock:
            self._tickets.append(ticket)
        return ticket

    def _forget(self, ticket: _Ticket) -> None:
        with self._lock:
            if ticket in self._tickets:
                self._tickets.remove(ticket)

    def start_streaming(self, rate_hz: float, max_pairs: int = 0, context: dict | None = None) -> None:
        """Free-run at rate_hz; with max_pairs, exactly that many triggers belong to the session."""
        self.stream_context = {"mode": "free_run", **(context or {})}
        self.budget_spent.clear()
        self._event_budget = max_pairs or None
        self.pairer.unseal()  # a stream stopped for a pause sealed the pairer at its last trigger
        self.streaming = True
        self.trigger.start_rate(rate_hz)

    def stop_streaming(self) -> None:
        try:
            self.trigger.stop()
        except DeviceError:
            pass
        self.streaming = False
        with self._lock:
            if self._event_budget is None:
                self.pairer.seal(self.last_trigger_id)
            self._event_budget = None

    # ---- settings ---------------------------------------------------------
    def set_exposure(self, seconds: float) -> None:
        """Refused (StrobeTimingError) if the strobe would no longer enclose the new exposure."""
        self.light.check_exposure(seconds)
        for cam in self.cameras.values():
            cam.set_exposure(seconds)
        self.light.exposure_s = seconds
        self.light.log()

    @property
    def gain(self) -> float | None:
        return self.light.gain

    @gain.setter
    def gain(self, value: float) -> None:
        self.light.gain = float(value)

    def set_gain(self, gain: float) -> None:
        for cam in self.cameras.values():
            cam.set_gain(gain)
        self.gain = gain
        self.light.log()

    def set_auto_exposure(self, on: bool) -> None:
        """Hand exposure, gain and dimming to the loop (on), or keep them where the loop left them (off)."""
        if on and self.exposure_loop is None:
            self.exposure_loop = ExposureLoop(self)
            self._callbacks.insert(0, self.exposure_loop)
        elif not on and self.exposure_loop is not None:
            self._callbacks.remove(self.exposure_loop)
            self.exposure_loop = None

    def set_strobe(self, delay_us: int, width_us: int) -> None:
        self.light.set_strobe(delay_us, width_us)

    def set_dimming(self, levels) -> None:
        self.light.set_dimming(levels)

    def set_projectors(self, on: bool) -> None:
        if self.relay is None:
            raise ConfigError(f"{self.cfg.source}: no relay board configured ([relay] backend is 'none')")
        self.light.set_projectors(on)

    # ---- pause and resume -------------------------------------------------
    def pause(self, note: str | None = None, timeout_s: float = 15.0) -> bool:
        """Ask the runner to stop triggering at its next safe point (between views, shots or steps);
        True once it holds (the log stays open), False if it did not within timeout_s (it will)."""
        if self.pause_requested.is_set():
            raise ValueError("the session is paused already")
        self._pause_note = note
        self._resumed.clear()
        self.pause_requested.set()
        return self.paused.wait(timeout_s)

    def resume(self) -> None:
        if not self.pause_requested.is_set():
            raise ValueError("the session is not paused")
        self.pause_requested.clear()
        self._resumed.set()

    def hold_if_paused(self, stop_event: threading.Event | None, pairs_done: int) -> float:
        """The runners' safe point: while a pause is asked, hold (logging paused / resumed on
        /rig/session) until resume or stop; returns the seconds held (0 when not paused)."""
        if not self.pause_requested.is_set():
            return 0.0
        t0 = time.monotonic()
        self._session_state("paused", pairs_done=pairs_done,
                            **({"note": self._pause_note} if self._pause_note else {}))
        self.paused.set()
        try:
            while not self._resumed.wait(0.05):
                if (stop_event is not None and stop_event.is_set()) or self.recording_stopped:
                    break
        finally:
            self.paused.clear()
        held = time.monotonic() - t0
        self.paused_total_s += held
        stopped = stop_event is not None and stop_event.is_set() and self.pause_requested.is_set()
        self._session_state("stopped while paused" if stopped else "resumed", pairs_done=pairs_done,
                            paused_s=round(held, 3))
        return held

    def _session_state(self, state: str, **fields) -> None:
        try:
            self.rec.write_json(topics.SESSION, {"state": state, "time_unix_s": time.time(), **fields})
        except RecorderStopped:
            self.report_recording_stopped()
        except Exception:
            log.exception("acquisition: cannot log session state %s", state)

    def on_pair(self, callback: Callable) -> None:
        """callback(pair, record) after each complete pair is recorded (writer thread: keep it quick)."""
        self._callbacks.append(callback)

    def status(self) -> dict:
        now = time.monotonic()
        with self._lock:
            recent = [t for t in self._rate_window if now - t <= 5.0]
        rate = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 and recent[-1] > recent[0] else 0.0
        states = {"trigger": "connected" if self.trigger.connected else "disconnected"}
        states.update({f"camera_{n}": self.device_states.get(n, "ok") for n in self.cameras})
        return {
            "mode": self.mode, "streaming": self.streaming, "paused": self.paused.is_set(),
            "pause_requested": self.pause_requested.is_set(), "paused_total_s": round(self.paused_total_s, 2),
            "uptime_s": now - self._started_at if self._started_at else 0.0,
            "pair_rate_hz": rate, **self.pairer.counters,
            "pending": self.pairer.pending, "queue_depth": self.pairer.results.qsize(),
            "sequence": self.sequence, **{f"engine_{k}": v for k, v in self.counters.items()},
            "devices": states, "trigger_counters": dict(self.trigger.counters),
            "camera_counters": {n: dict(getattr(c, "counters", {})) for n, c in self.cameras.items()},
            "light": {"strobe_delay_us": self.light.delay_us, "strobe_width_us": self.light.width_us,
                      "dimming": self.light.dimming, "projectors_on": self.light.projectors_on,
                      "exposure_s": self.light.exposure_s, "gain": self.gain,
                      "auto_exposure": self.exposure_loop is not None},
        }

    # ---- threads ----------------------------------------------------------
    def _read_loop(self, name: str, cam) -> None:
        idle = self._readers_idle[name]
        while not self._stop_threads.is_set():
            if self._pause_readers.is_set():
                idle.set()
                time.sleep(0.01)
                continue
            idle.clear()
            try:
                frame = cam.get_frame(POLL_S)
            except FrameTimeout:
                continue
            except (CameraError, DeviceError) as e:  # unplugged camera: say so once, keep trying
                if self.device_states.get(name) != "lost":
                    self.device_states[name] = "lost"
                    self.counters["camera_errors"] += 1
                    self._fault(f"camera {name}", str(e), False)
                time.sleep(0.2)
                continue
            self.device_states[name] = "ok"
            if not self._pause_readers.is_set():
                self.pairer.add_frame(name, frame)
        idle.set()

    def _event_loop(self) -> None:
        while not self._stop_threads.is_set():
            try:
                ev = self.trigger.wait_event(POLL_S)
            except DeviceTimeout:
                ev = None
            except LinkClosed:
                ev = None
                time.sleep(POLL_S)
            except ControllerFault as e:
                ev = None
                self.counters["controller_faults"] += 1
                self._fault("trigger controller", str(e), False)
            if ev is not None:
                self._take_event(ev)
            self.pairer.expire()

    def _take_event(self, ev) -> None:
        with self._lock:
            self.counters["events"] += 1
            if self._event_budget is not None:
                if self._event_budget <= 0:
                    return  # fired between the last wanted trigger and STOP: not part of the session
                self._event_budget -= 1
                if self._event_budget == 0:
                    self.pairer.seal(ev.trigger_id)
                    self.budget_spent.set()
            self.last_trigger_id = ev.trigger_id
            if self._tickets and not self.streaming:
                ticket = self._tickets.popleft()
                ticket.trigger_id = ev.trigger_id
                self._by_trigger[ev.trigger_id] = ticket
        self.pairer.add_event(ev.trigger_id, ev.controller_us, ev.host_ns)

    def _write_loop(self) -> None:
        import queue

        while True:
            try:
                result = self.pairer.results.get(timeout=POLL_S)
            except queue.Empty:
                if self._stop_threads.is_set():
                    return
                continue
            self._writing = True
            try:
                self._record(result)
            except RecorderStopped:  # disk full, a signal: the session ends; the outcome is counted, not logged
                self.counters["unrecorded"] += 1
                self.report_recording_stopped()
            except Exception as e:  # a record that cannot be written must not stop the session
                self.counters["record_errors"] += 1
                log.exception("acquisition: recording trigger %s failed: %s", result.trigger_id, e)
            finally:
                self._writing = self.pairer.results.qsize() > 0

    def _record(self, result: Pair | Drop) -> None:
        with self._lock:
            ticket = self._by_trigger.pop(result.trigger_id, None)
        try:
            self._write_outcome(result, ticket)
        except RecorderStopped:
            if ticket is not None:  # its capture() gets no outcome and says why
                ticket.done.set()
            raise

    def _write_outcome(self, result: Pair | Drop, ticket: _Ticket | None) -> None:
        context = ticket.context if ticket is not None else self.stream_context
        self.sequence += 1
        seq = self.sequence
        rec, light = self.rec, self.light
        if result.controller_us is not None:
            rec.write_json(topics.TRIGGER, {
                "trigger_id": result.trigger_id, "controller_us": result.controller_us,
                "strobe_delay_us": light.delay_us, "strobe_width_us": light.width_us, "lines_mask": BOTH_LINES,
            }, result.host_ns, seq)
        record = {"trigger_id": result.trigger_id, "dropped": isinstance(result, Drop), "mode": self.mode}
        if self.sync != "trigger":
            record["sync"] = self.sync
        if light.projectors_on is not None:
            record["projection"] = light.projectors_on
        record.update(context)
        if result.controller_us is not None:
            record["controller_us"] = result.controller_us
        for name, f in result.frames.items():
            t = time.monotonic_ns()
            rec.write_image(name, f.image, f.timestamp_ns, t, seq, encoding=f.encoding)
            record[f"{name}_log_time_ns"] = t
            record[f"{name}_frame_id"] = f.frame_id
            if "depth" in f.extras:
                frame_name = topics.CAMERA_FRAMES[name]
                rec.write_protobuf(topics.sim_depth_topic(name),
                                   images.raw_image(f.extras["depth"], frame_name, f.timestamp_ns), t, seq)
                rec.write_protobuf(topics.sim_labels_topic(name),
                                   images.png_image(f.extras["labels"], frame_name, f.timestamp_ns), t, seq)
            if "pair_truth" in f.extras and name == "left":  # the simulator's truth at this pair's instant
                rec.write_json(topics.SIM_PAIR_TRUTH, f.extras["pair_truth"], t, seq)
        if isinstance(result, Pair):
            record["skew_ns"] = result.skew_ns
            record.update({f"{n}_residual_ns": v for n, v in result.residual_ns.items()})
        else:
            record["missing"], record["reason"] = result.missing, result.reason
            for name in result.missing:
                rec.write_json(topics.FAULT, {"device": "trigger controller" if name == "trigger" else f"camera {name}",
                                              "reason": f"no frame for trigger {result.trigger_id}: {result.reason}"
                                              if name != "trigger" else f"no event for trigger {result.trigger_id}",
                                              "recovered": True})
        rec.write_json(topics.PAIR, record, sequence=seq, tally="pairs" if isinstance(result, Pair) else "drops")
        self.counters["recorded"] += 1
        if isinstance(result, Pair):
            with self._lock:
                self._rate_window.append(time.monotonic())
            for cb in list(self._callbacks):
                try:
                    cb(result, record)
                except RecorderStopped:
                    self.report_recording_stopped()
                except Exception:
                    log.exception("acquisition: on_pair callback %r failed", cb)
        if ticket is not None:
            ticket.result = result
            ticket.done.set()

    def _notify(self, device: str, reason: str, recovered: bool) -> None:
        for listener in list(self.fault_listeners):
            try:
                listener(device, reason, recovered)
            except Exception:
                log.exception("acquisition: fault listener failed")

    def _fault(self, device: str, reason: str, recovered: bool) -> None:
        self._notify(device, reason, recovered)
        try:
            self.rec.write_json(topics.FAULT, {"device": device, "reason": reason, "recovered": recovered})
        except RecorderStopped:
            self.report_recording_stopped()
        except Exception:
            log.exception("acquisition: cannot log fault %s: %s", device, reason)
