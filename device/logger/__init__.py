"""`phenorig logger --config RIG.toml`: the headless logger service of the rig computer.

It opens the rig, serves the control and telemetry endpoint, and runs
acquisition sessions on command, each into its own MCAP log in the log
folder. A device fault during a session is logged in the file, the device
reconnected and the session resumed (the acquisition engine does this); a rig
that cannot be opened at start is retried with backoff instead of exiting, so
a cable plugged in late is picked up. SIGTERM and SIGINT close the session's
file cleanly.
"""

from __future__ import annotations

import base64
import collections
import logging
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from protocol import images

from ..rig.config import RigConfig, load
from .control_server import CommandRefused, ControlServer, EndpointConfigError
from ..rig import Rig

log = logging.getLogger(__name__)

SATURATED_DN = 254  # as device/acquisition/autoexposure.py counts a saturated pixel
PREVIEW_WIDTH = 320  # the live stream is downsampled and JPEG-compressed; the log keeps full frames
LUX_PERIOD_S = 5.0


def read_temperatures() -> dict[str, float]:
    """The rig computer's thermal zones in degC (empty where the kernel exposes none)."""
    temps = {}
    for zone in sorted(Path("/sys/class/thermal").glob("thermal_zone*")):
        try:
            temps[(zone / "type").read_text().strip()] = int((zone / "temp").read_text()) / 1000.0
        except (OSError, ValueError):
            continue
    return temps


class LoggerService:
    """The rig, its sessions, and what the console may ask of them."""

    def __init__(self, config: RigConfig, log_dir: str | Path):
        self.config = config
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.rig: Rig | None = None
        self.rig_error: str | None = None
        self.engine = None
        self.session: dict | None = None
        self.last_session: dict = {}
        self._session_stop: threading.Event | None = None
        self._session_thread: threading.Thread | None = None
        self._lock = threading.RLock()
        self._events: collections.deque = collections.deque(maxlen=200)
        self._event_seq = 0
        self._previews: dict[str, dict] = {}
        self._preview_seq = 0
        self._lux: float | None = None
        self._lux_read_at = -1e9
        self._lux_busy = threading.Event()
        self._stop = threading.Event()
        self.started = time.monotonic()
        self.last_faults: dict[str, dict] = {}  # device -> its last fault (the console shows it by the device)
        self.camera_stats: dict[str, dict] = {}  # per camera: saturated share of the newest pair
        self._rate_sample: tuple[float, int] | None = None  # (monotonic, bytes written): the disk rate
        self._bytes_per_s = 0.0

    # -- rig ----------------------------------------------------------------
    def open_rig(self, retry_s: float = 2.0) -> None:
        """Open the rig; on failure keep retrying in the background until it opens or the service stops."""
        try:
            self.rig = Rig(self.config)
            self.rig_error = None
            self._event("rig", state="open")
        except Exception as e:  # any device missing: report and retry, never exit
            self.rig_error = str(e).splitlines()[0] if str(e) else type(e).__name__
            self._fault("rig", self.rig_error, False)
            if not self._stop.is_set():
                threading.Timer(retry_s, self.open_rig, kwargs={"retry_s": min(retry_s * 2, 30.0)}).start()

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            if self.session is not None:
                self._stop_session()
            if self.rig is not None:
                self.rig.close()
                self.rig = None

    def _need_rig(self) -> Rig:
        if self.rig is None:
            raise CommandRefused(f"the rig is not open ({self.rig_error or 'opening'})")
        return self.rig

    def _need_session(self):
        if self.engine is None:
            raise CommandRefused("no session is running")
        return self.engine

    # -- commands -------------------------------------------------------------
    def command(self, cmd: str, args: dict) -> dict:
        with self._lock:
            handler = getattr(self, f"_cmd_{cmd}", None)
            if handler is None:
                raise CommandRefused("not supported by this logger")
            return handler(**args) or {}

    def _cmd_hello(self):
        from .. import __version__
        from protocol import control

        return {"logger": __version__, "protocol": control.PROTOCOL_VERSION, "rig": self.config["rig"]["name"]}

    def _cmd_status(self):
        return self.health()

    def _cmd_start_session(self, name: str | None = None, **plan):
        rig = self._need_rig()
        if self.session is not None:
            raise CommandRefused(f"a session is already running ({self.session['log']})")
        cfg = self.config.with_values(plan=plan)
        stem = f"{name or cfg['rig']['name']}-{time.strftime('%Y%m%d-%H%M%S')}"
        path = self.log_dir / f"{stem}.mcap"
        n = 1
        while path.exists() or list(self.log_dir.glob(f"{path.stem}-0*.mcap")):  # two sessions in one second
            n += 1
            path = self.log_dir / f"{stem}-{n}.mcap"
        stop = threading.Event()
        ready = threading.Event()
        self.session = {"log": str(path), "mode": cfg["plan"]["mode"], "started": time.time(),
                        "plan": cfg["plan"], "state": "starting"}

        def on_engine(engine):
            engine.fault_listeners.append(self._fault)
            self.engine = engine
            self._rate_sample, self._bytes_per_s = None, 0.0
            ready.set()

        def run():
            from ..acquisition.scan import run_scan

            try:
                summary = run_scan(rig, path, stop_event=stop, on_pair=self._on_pair, on_engine=on_engine,
                                   config=cfg)
                result = {"state": "stopped" if summary.stopped else "finished", "pairs": summary.pairs,
                          "drops": summary.drops, "seconds": round(summary.seconds, 2),
                          **({"reason": f"recording stopped: {summary.stopped}"} if summary.stopped else {})}
            except Exception as e:  # the session ends; the logger and its endpoint live on
                log.exception("session %s failed", path)
                result = {"state": "failed", "reason": str(e).splitlines()[0] if str(e) else type(e).__name__}
            finally:
                ready.set()
            with self._lock:
                self.engine = None
                finished, self.session, self._session_stop = {**(self.session or {}), **result}, None, None
            self.last_session = finished
            self._event("session", **finished)

        self._session_stop = stop
        self._session_thread = threading.Thread(target=run, name="session", daemon=True)
        self._session_thread.start()
        self._lock.release()  # let the session thread reach its engine while we wait
        try:
            ready.wait(30.0)
        finally:
            self._lock.acquire()
        if self.session is None:
            raise CommandRefused(f"the session ended at once: {self.last_session.get('reason', 'see the log')}")
        self.session["state"] = "running"
        self._event("session", state="started", log=str(path), mode=cfg["plan"]["mode"])
        return {"log": str(path)}

    def _stop_session(self, timeout_s: float = 30.0) -> dict:
        stop, thread = self._session_stop, self._session_thread
        stop.set()
        self._lock.release()  # the session thread takes the lock to finish
        try:
            thread.join(timeout_s)
        finally:
            self._lock.acquire()
        return self.last_session

    def _cmd_stop_session(self):
        if self.session is None:
            ended = self.last_session
            why = f" (the last one {ended['state']}: {ended['reason']})" if ended.get("reason") else ""
            raise CommandRefused(f"no session is running{why}")
        return self._stop_session()

    def _cmd_pause_session(self, note: str | None = None):
        engine = self._need_session()
        if engine.pause_requested.is_set():
            raise CommandRefused("the session is paused already")
        self._lock.release()  # the runner reaches its safe point (end of a view, a shot) meanwhile
        try:
            held = engine.pause(note)
        finally:
            self._lock.acquire()
        self._event("session", state="paused" if held else "pausing", log=self.session and self.session["log"])
        return {"paused": held, "pairs": engine.pairer.counters["pairs"]}

    def _cmd_resume_session(self):
        engine = self._need_session()
        if not engine.pause_requested.is_set():
            raise CommandRefused("the session is not paused")
        engine.resume()
        self._event("session", state="resumed", log=self.session and self.session["log"])
        return {"paused": False}

    def _cmd_set_gain(self, gain: float):
        engine = self._need_session()
        if engine.exposure_loop is not None:
            raise CommandRefused("the auto-exposure loop sets the gain: turn it off first")
        engine.set_gain(gain)
        return engine.status()["light"]

    def _cmd_set_auto_exposure(self, on: bool):
        engine = self._need_session()
        engine.set_auto_exposure(on)
        return engine.status()["light"]

    def _cmd_calibration(self):
        calib = self._need_rig().calibration
        return {"calibration": calib.to_dict() if calib is not None else None}

    def _cmd_shoot_once(self):
        from ..acquisition.pairing import Drop

        outcome = self._need_session().shoot_once()
        return {"trigger_id": outcome.trigger_id, "dropped": isinstance(outcome, Drop)}

    def _cmd_set_exposure(self, seconds: float):
        if self._need_session().exposure_loop is not None:
            raise CommandRefused("the auto-exposure loop sets the exposure: turn it off first")
        return self._in_session("set_exposure", seconds)

    def _cmd_set_strobe(self, delay_us: int, width_us: int):
        return self._in_session("set_strobe", delay_us, width_us)

    def _cmd_set_dimming(self, levels: list):
        return self._in_session("set_dimming", levels)

    def _cmd_set_projectors(self, on: bool):
        return self._in_session("set_projectors", on)

    def _cmd_turntable_move(self, angle_deg: float):
        tt = self._need_rig().turntable
        if tt is None:
            raise CommandRefused("this rig has no turntable")
        if self.engine is not None:
            raise CommandRefused("a session is running: the turntable follows its plan")
        tt.move_to(angle_deg)
        pos = tt.wait_settled(angle_deg, self.config["turntable"]["settle_tolerance_deg"],
                              self.config["turntable"]["move_timeout_s"])
        return {"angle_deg": pos}

    def _cmd_turntable_step(self, delta_deg: float):
        """Move by delta_deg from where the turntable is (the console's step buttons)."""
        tt = self._need_rig().turntable
        if tt is None:
            raise CommandRefused("this rig has no turntable")
        return self._cmd_turntable_move(tt.status()[1] + delta_deg)

    def _cmd_turntable_home(self):
        tt = self._need_rig().turntable
        if tt is None:
            raise CommandRefused("this rig has no turntable")
        tt.home()
        return {"angle_deg": tt.status()[1]}

    def _cmd_mark_event(self, note: str):
        engine = self._need_session()
        from protocol import topics

        engine.rec.write_json(topics.MARK, {"note": note, "time_unix_s": time.time()})
        self._event("mark", note=note)
        return {"noted": note}

    def _in_session(self, method: str, *args):
        """A setting changes the running session (checked, applied and logged); between sessions it is refused."""
        engine = self._need_session()
        getattr(engine, method)(*args)
        return engine.status()["light"]

    # -- telemetry ------------------------------------------------------------
    def health(self) -> dict:
        disk = shutil.disk_usage(self.log_dir)
        h = {
            "rig": self.config["rig"]["name"], "rig_open": self.rig is not None, "rig_error": self.rig_error,
            "uptime_s": round(time.monotonic() - self.started, 1),
            "disk_free_bytes": disk.free, "disk_total_bytes": disk.total,
            "temperatures_c": read_temperatures(), "session": self.session,
            "last_session": self.last_session or None,  # how the previous session ended (the console says so)
        }
        engine = self.engine
        if engine is not None:
            st = engine.status()
            h["acquisition"] = st
            h["recorder"] = rec = engine.rec.state()
            rate = self._disk_rate(rec["bytes_written"])
            h["bytes_per_s"] = rate
            h["disk_time_left_s"] = disk.free / rate if rate > 0 else None
            h["cameras"] = {name: {**self.camera_stats.get(name, {}), "exposure_s": st["light"]["exposure_s"],
                                   "gain": st["light"]["gain"]} for name in ("left", "right")}
            if self.session is not None:
                h["session"] = {**self.session, **self._progress(st, rec, engine)}
        if self.rig is not None:
            h["devices"] = self._device_states()
            h["light_lux"] = self._light_lux()
        h["faults"] = sorted(self.last_faults.values(), key=lambda f: f["time"])[-20:]
        return h

    def _disk_rate(self, bytes_written: int) -> float:
        """Bytes per second written, over the last few seconds (for the time left on the disk)."""
        now = time.monotonic()
        if self._rate_sample is None:
            self._rate_sample = (now, bytes_written)
        t0, b0 = self._rate_sample
        if now - t0 >= 2.0:
            self._bytes_per_s = max(0.0, (bytes_written - b0) / (now - t0))
            self._rate_sample = (now, bytes_written)
        return round(self._bytes_per_s, 1)

    def _progress(self, st: dict, rec: dict, engine) -> dict:
        plan = self.session["plan"]
        if plan["mode"] == "turntable":
            per_view = 2 if plan.get("projection") == "both" and engine.light.projector_relays else 1
            planned = plan["views"] * per_view
        else:
            planned = plan.get("pairs") or None
        return {"state": "paused" if st["paused"] else ("pausing" if st["pause_requested"] else "running"),
                "pairs_done": st["pairs"], "drops": st["drops"], "pairs_planned": planned,
                "duration_s": plan.get("duration_s") or None,
                "elapsed_s": round(time.time() - self.session["started"], 1), "paused_s": st["paused_total_s"],
                "log_bytes": rec["bytes_written"], "log_file": str(engine.rec.path)}

    def _light_lux(self) -> float | None:
        """The ambient light, read at most every LUX_PERIOD_S (an auto-ranged read takes up to ~1.6 s)."""
        sensor = self.rig.parts.get("light_sensor")
        if sensor is None:
            return None
        now = time.monotonic()
        if now - self._lux_read_at >= LUX_PERIOD_S and not self._lux_busy.is_set():
            self._lux_busy.set()
            self._lux_read_at = now

            def read():
                try:
                    self._lux = round(sensor.read_lux(auto=True), 1)
                except Exception as e:  # a sensor fault is a device state, not a crash
                    self._lux = None
                    self._fault("light sensor", str(e).splitlines()[0], False)
                finally:
                    self._lux_busy.clear()

            threading.Thread(target=read, name="lux", daemon=True).start()
        return self._lux

    def _device_states(self) -> dict:
        """Each part: connected, and its last fault; a camera is down while the engine has lost it."""
        lost = self.engine.device_states if self.engine is not None else {}
        states = {}
        for part, dev in self.rig.parts.items():
            connected = bool(getattr(dev, "connected", True))
            if part.startswith("camera_") and lost.get(part.split("_", 1)[1]) == "lost":
                connected = False
            states[part] = {"connected": connected, "last_fault": self.last_faults.get(_part_of(part))}
        return states

    def _fault(self, device: str, reason: str, recovered: bool) -> None:
        """A fault anywhere on the rig (the engine's listener, rig opening, sensors): kept by device, pushed."""
        for name in _devices_named(device):
            self.last_faults[name] = {"device": name, "reason": reason, "recovered": bool(recovered),
                                      "time": time.time()}
        self._event("fault", device=device, reason=reason, recovered=bool(recovered))

    def _on_pair(self, pair, record: dict | None = None) -> None:
        """Keep the newest pair's previews (downsampled, JPEG): the live stream never touches the log."""
        self._preview_seq += 1
        sequence = self._preview_seq
        for camera, frame in pair.frames.items():
            image = images.rggb_half_rgb(frame.image) if frame.encoding == "bayer_rggb8" else frame.image
            sub = image[::4, ::4]
            brightest = sub.max(axis=2) if sub.ndim == 3 else sub
            self.camera_stats[camera] = {"saturated_share": round(float(np.mean(brightest >= SATURATED_DN)), 5),
                                         "mean_dn": round(float(brightest.mean()), 1), "sequence": sequence}
            h, w = image.shape[:2]
            small = cv2.resize(image, (PREVIEW_WIDTH, max(1, h * PREVIEW_WIDTH // w)), interpolation=cv2.INTER_AREA)
            bgr = small[:, :, ::-1] if small.ndim == 3 else small
            ok, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, 80])
            if ok:
                self._previews[camera] = {"camera": camera, "sequence": sequence, "width": small.shape[1],
                                          "height": small.shape[0], "jpeg": base64.b64encode(jpeg).decode()}

    def previews(self) -> list[dict]:
        return list(self._previews.values())

    def _event(self, kind: str, **fields) -> None:
        self._event_seq += 1
        self._events.append({"seq": self._event_seq, "event": kind, "time": time.time(), **fields})

    def events_since(self, subscription: dict) -> list[dict]:
        last = subscription.get("last_event", 0)
        new = [e for e in list(self._events) if e["seq"] > last]
        if new:
            subscription["last_event"] = new[-1]["seq"]
        return new if subscription.get("health") else []


def _devices_named(device: str) -> list[str]:
    """The fault's device text ("camera left, right", "trigger controller") as device names."""
    if device.startswith("camera "):
        return [f"camera {side.strip()}" for side in device[len("camera "):].split(",")]
    return [device]


def _part_of(part: str) -> str:
    """A rig part's key (camera_left, trigger, relay) as the faults name the device."""
    return {"trigger": "trigger controller", "relay": "relay board", "light_sensor": "light sensor"}.get(
        part, part.replace("_", " "))


def main(args) -> int:
    """`phenorig logger --config RIG.toml [--bind HOST:PORT] [--token T] [--log-dir DIR]`"""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = load(args.config)
    host, _, port = (args.bind or "127.0.0.1:7400").rpartition(":")
    if host.startswith("[") and host.endswith("]"):  # an IPv6 address as in a URL: [::1]:7400
        host = host[1:-1]
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise EndpointConfigError(f"--bind must be HOST:PORT, e.g. 127.0.0.1:7400 or [::1]:7400, got {args.bind!r}")
    token = args.token or os.environ.get("PHENORIG_TOKEN")
    service = LoggerService(cfg, args.log_dir)
    server = ControlServer(service, host, int(port), token)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    service.open_rig()
    server.start()
    log.info("phenorig logger: %s, control endpoint %s, logs in %s", cfg["rig"]["name"], server.url, args.log_dir)
    try:
        stop.wait()
    finally:
        server.stop()
        service.close()
        log.info("phenorig logger: stopped cleanly")
    return 0
