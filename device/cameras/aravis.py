"""GenICam cameras (GigE Vision, USB3 Vision) through Aravis 0.8, behind `base.Camera`.

Aravis is reached through GObject introspection (PyGObject). The import is lazy:
the rest of phenorig, and this module, load without it; opening a camera or
discovering without it raises CameraError saying what to install.

What the driver adds to Aravis's own camera API:

- every setting is checked against the camera's own bounds and list of formats
  before it is written, and read back, so a refusal names what the camera offers;
- frames from buffers that arrived incomplete are counted and re-queued, never
  returned; on a GigE Vision link the stream asks the camera to resend the
  packets it missed (GVSP packet resend), and a frame asked by software trigger
  that still arrives incomplete is asked again (re-triggered) while the wait
  for it lasts; `counters` tallies the resends asked and received and the
  re-triggers;
- frame ids count from 1 at acquisition start (the contract of `base.Frame`, on
  which stereo pairing relies), unwrapped across the 16-bit GVSP block id; the
  device's own id is kept in `Frame.extras["device_frame_id"]`;
- a camera that stops answering raises CameraLinkLost naming it within a bounded
  time (a wait that ends without a frame asks the device one register, which
  either answers at once or times out after Aravis's 5 x 500 ms GVCP retries),
  and `reconnect()` reopens it and replays the settings.

Not thread-safe: one thread drives one camera.
"""

from __future__ import annotations

import logging
import threading
import time

import cv2
import numpy as np

from .base import TRIGGER_SOURCES, Camera, CameraError, CameraLinkLost, Frame, FrameTimeout

log = logging.getLogger(__name__)

ARAVIS_MISSING = "Aravis is not installed: apt-get install gir1.2-aravis-0.8 and pip install 'PyGObject<3.51'"

# Pixel formats the driver decodes: GenICam name -> (PFNC code, how to turn the bytes into an image).
# OpenCV names a Bayer pattern by its second row, so GenICam BayerRG is OpenCV's BayerBG.
PIXEL_FORMATS = {
    "Mono8": (0x01080001, "mono8"),
    "Mono10": (0x01100003, "mono16"),
    "Mono12": (0x01100005, "mono16"),
    "Mono16": (0x01100007, "mono16"),
    "BayerRG8": (0x01080009, cv2.COLOR_BayerBG2RGB),
    "BayerBG8": (0x0108000B, cv2.COLOR_BayerRG2RGB),
    "BayerGR8": (0x01080008, cv2.COLOR_BayerGB2RGB),
    "BayerGB8": (0x0108000A, cv2.COLOR_BayerGR2RGB),
    "RGB8": (0x02180014, "rgb8"),
    "BGR8": (0x02180015, "bgr8"),
}
_FORMAT_BY_CODE = {code: (name, kind) for name, (code, kind) in PIXEL_FORMATS.items()}
_GENICAM_TRIGGER = {"software": "Software", "Line0": "Line0"}
SOCKET_BUFFER_MIN = 1 << 20  # bytes
_POP_SLICE_S = 0.1  # a wait for a frame is sliced so a lost link (heartbeat thread) is noticed promptly
COUNTERS = {"frames": 0, "incomplete": 0, "timeouts": 0, "retriggers": 0, "resend_requests": 0, "resent_packets": 0}
_STREAM_INFOS = {"resend_requests": "n_resend_requests", "resent_packets": "n_resent_packets"}

_gi = None  # (Aravis, GLib) once imported


def _aravis():
    """The Aravis and GLib modules, imported on first use; CameraError saying what to install if absent."""
    global _gi
    if _gi is None:
        try:
            import gi

            gi.require_version("Aravis", "0.8")
            from gi.repository import Aravis, GLib
        except (ImportError, ValueError) as e:  # no PyGObject / no Aravis typelib
            raise CameraError(f"{ARAVIS_MISSING} ({e})") from e
        _gi = (Aravis, GLib)
    return _gi


def discover() -> list[dict]:
    """Every GenICam camera Aravis finds now (a GigE Vision discovery broadcast takes about 1 s)."""
    Aravis, _ = _aravis()
    Aravis.update_device_list()
    return [{"id": Aravis.get_device_id(i), "serial": Aravis.get_device_serial_nbr(i),
             "vendor": Aravis.get_device_vendor(i), "model": Aravis.get_device_model(i),
             "address": Aravis.get_device_address(i), "protocol": Aravis.get_device_protocol(i)}
            for i in range(Aravis.get_n_devices())]


class _FrameCounter:
    """Device frame ids -> frames since acquisition start (from 1).

    GigE Vision 1.x block ids are 16 bit and run 1..65535 (0 is never sent), and
    a camera need not restart them at acquisition start (Aravis's fake camera
    starts at 65400 and never resets), so the first frame seen is frame 1 and
    later ones advance by the (wrapped) difference: a frame lost in transit
    still advances the count.
    """

    def __init__(self):
        self.last_raw: int | None = None
        self.count = 0

    def advance(self, raw: int) -> int:
        if self.last_raw is None:
            self.count = 1
        else:
            step = raw - self.last_raw
            if raw <= 0xFFFF and self.last_raw <= 0xFFFF:
                step %= 0xFFFF
            self.count += max(step, 1)
        self.last_raw = raw
        return self.count


def decode(data: bytes, width: int, height: int, pixel_format: int) -> np.ndarray:
    """Buffer bytes -> HxW (mono) or HxWx3 RGB (colour; Bayer demosaiced) numpy array."""
    if pixel_format not in _FORMAT_BY_CODE:
        raise CameraError(f"pixel format 0x{pixel_format:08x} cannot be decoded; "
                          f"decodable: {', '.join(PIXEL_FORMATS)}")
    name, kind = _FORMAT_BY_CODE[pixel_format]
    channels, dtype = {"mono16": (1, "<u2"), "rgb8": (3, np.uint8), "bgr8": (3, np.uint8)}.get(kind, (1, np.uint8))
    need = width * height * channels * np.dtype(dtype).itemsize
    if len(data) < need:
        raise CameraError(f"{name} {width}x{height} needs {need} bytes, the buffer holds {len(data)}")
    flat = np.frombuffer(data, dtype, count=width * height * channels)
    if kind in ("mono8", "mono16"):
        return flat.reshape(height, width).astype(np.uint16 if kind == "mono16" else np.uint8)  # a writable copy
    if kind == "rgb8":
        return flat.reshape(height, width, 3).copy()
    if kind == "bgr8":
        return flat.reshape(height, width, 3)[:, :, ::-1].copy()
    return cv2.cvtColor(flat.reshape(height, width), kind)


class AravisCamera(Camera):
    """One GenICam camera, opened by Aravis device id, by IP address or by serial number.

    Give at least one of device_id, address, serial. The camera is opened by id if
    given, else by address, else by serial (found by discovery, about 1 s); a
    serial given beside an id or address is checked against the camera, so a
    swapped cable or a wrong address is an error rather than the other camera's frames.
    """

    def __init__(self, name: str, device_id: str | None = None, serial: str | None = None,
                 address: str | None = None, n_buffers: int = 8):
        if not (device_id or serial or address):
            raise CameraError(f"camera {name}: give a device_id, serial or address to open")
        if n_buffers < 2:
            raise CameraError(f"camera {name}: n_buffers must be at least 2, got {n_buffers}")
        self.name = name
        self.device_id, self.serial, self.address = device_id, serial, address
        self.n_buffers = n_buffers
        self.counters = dict(COUNTERS)
        self.reconnects = 0
        self._owed = 0  # software triggers whose frame has not come whole yet
        self._stream_base: dict[str, int] = {}  # the resend tallies of the streams before this one
        self._camera = None
        self._device = None
        self._stream = None
        self._lost_handler = None
        self._link_lost = threading.Event()  # set by Aravis's heartbeat thread or by a register timeout
        self._frame_ids = _FrameCounter()
        self._settings: dict = {}  # what was set, replayed by reconnect() (a restarted camera has its defaults)
        self._trigger = None
        self._acquiring = False  # start() called and not stop(): reconnect() restarts acquisition
        self._exposure_s = self._gain = 0.0
        self._sensor_size = (0, 0)
        self._pixel_formats: tuple[str, ...] = ()  # offered and decodable
        self._offered_formats: tuple[str, ...] = ()  # offered by the camera

    # ---- identity and errors -------------------------------------------------------------

    def _who(self) -> str:
        ids = [f"{k} {v}" for k, v in (("id", self.device_id), ("serial", self.serial), ("address", self.address)) if v]
        return f"camera {self.name} ({', '.join(ids)})"

    def _lost(self) -> CameraLinkLost:
        return CameraLinkLost(f"{self._who()}: link lost (the device stopped answering); reconnect() to go on")

    def _io(self, what: str, fn, *args):
        """Call Aravis; a GError becomes CameraError naming the camera, a device timeout CameraLinkLost."""
        if self._link_lost.is_set():
            raise self._lost()
        _, GLib = _aravis()
        try:
            return fn(*args)
        except GLib.GError as e:
            if e.domain == "arv-device-error-quark" and e.code == 5:  # ARV_DEVICE_ERROR_TIMEOUT
                self._link_lost.set()
                raise CameraLinkLost(f"{self._who()}: link lost: {what}: no answer from the device "
                                     f"({e.message}); reconnect() to go on") from e
            raise CameraError(f"{self._who()}: {what}: {e.message}") from e

    def _need_open(self):
        if self._camera is None:
            raise CameraError(f"{self._who()}: not open")
        return self._camera

    def _need_stopped(self, what: str):
        cam = self._need_open()
        if self._stream is not None:
            raise CameraError(f"{self._who()}: cannot change {what} while acquiring; stop() first")
        return cam

    # ---- open / close ----------------------------------------------------------------------

    def open(self) -> None:
        if self._camera is not None:
            return
        Aravis, GLib = _aravis()
        if self.device_id:
            target = self.device_id
        elif self.address:
            target = self.address
        else:
            devices = discover()
            found = [d for d in devices if d["serial"] == self.serial]
            if not found:
                seen = ", ".join(f"{d['serial']} at {d['address']}" for d in devices) or "none"
                raise CameraError(f"{self._who()}: no camera with serial {self.serial} found (found: {seen})")
            target = found[0]["id"]
        try:
            cam = Aravis.Camera.new(target)
        except GLib.GError as e:
            raise CameraError(f"{self._who()}: cannot open {target}: {e.message}") from e
        self._camera, self._device = cam, cam.get_device()
        self._link_lost.clear()
        try:
            self._check_identity()
            gv = isinstance(self._device, Aravis.GvDevice)
            if gv and self._device.get_device_address().get_address().get_is_loopback():
                # Aravis may pick a non-loopback interface for a loopback device (found by discovery), and its
                # packet-socket receiver then listens on that interface while the packets travel on lo.
                self._device.set_stream_options(Aravis.GvStreamOption.PACKET_SOCKET_DISABLED)
            self._lost_handler = self._device.connect("control-lost", lambda *_: self._link_lost.set())
            size = self._io("read the sensor size", cam.get_sensor_size)
            self._sensor_size = (int(size[0]), int(size[1]))
            offered = self._io("list the pixel formats", cam.dup_available_pixel_formats_as_strings)
            self._pixel_formats = tuple(f for f in offered if f in PIXEL_FORMATS)
            self._offered_formats = tuple(offered)
            self._io("set continuous acquisition", cam.set_acquisition_mode, Aravis.AcquisitionMode.CONTINUOUS)
            self._read_back_exposure_gain()
            log.info("%s: open (%s %s)", self._who(), self._io("read the vendor", cam.get_vendor_name),
                     self._io("read the model", cam.get_model_name))
        except BaseException:
            self._forget()
            raise

    def _check_identity(self) -> None:
        """The serial, if given, must be the opened camera's (the device id is what it was opened by:
        Aravis's id is vendor-model-serial, not the camera's DeviceID feature, so it cannot be read back)."""
        have = self._io("read the serial number", self._camera.get_device_serial_number)
        if self.serial and have != self.serial:
            raise CameraError(f"{self._who()}: the camera opened has serial {have}, not {self.serial}")

    def _forget(self) -> None:
        """Drop the Aravis objects without waiting on the device (it may be gone).

        Freeing a GvDevice whose camera is gone blocks for about 10 s (it joins a
        heartbeat thread in its retry loop and then tries to release control, 5 x
        500 ms); so the last references to a lost camera are dropped on a daemon
        thread instead.
        """
        if self._device is not None and self._lost_handler is not None:
            self._device.disconnect(self._lost_handler)
        doomed = [self._stream, self._camera, self._device]
        self._stream = self._camera = self._device = self._lost_handler = None
        if self._link_lost.is_set() and doomed[2] is not None:
            threading.Thread(target=doomed.clear, name=f"aravis-release-{self.name}", daemon=True).start()
        del doomed

    def close(self) -> None:
        """Stop and release the camera; after a lost link this returns at once (see _forget)."""
        self._acquiring = False
        if self._camera is None:
            return
        try:
            self.stop()
        finally:
            self._forget()

    def reconnect(self, timeout_s: float = 10.0, backoff: tuple[float, float] = (0.1, 2.0)) -> None:
        """Reopen the camera after a lost link, replay its settings, restart acquisition if it was running.

        Waits backoff[0], doubling up to backoff[1], between attempts; CameraLinkLost
        if it is not back within timeout_s. Frame ids restart at 1.
        """
        self._forget()
        deadline, delay, attempts = time.monotonic() + timeout_s, backoff[0], 0
        while True:
            attempts += 1
            try:
                self.open()
                self._replay_settings()
                if self._acquiring:
                    self._start_stream()
                break
            except CameraError as e:
                last = e
                self._forget()
            left = deadline - time.monotonic()
            if left <= 0:
                raise CameraLinkLost(f"{self._who()}: did not come back within {timeout_s:g} s "
                                     f"({attempts} attempts; last: {last})") from last
            time.sleep(min(delay, left))
            delay = min(delay * 2, backoff[1])
        self.reconnects += 1
        log.info("%s: reconnected after %d attempts", self._who(), attempts)

    def _replay_settings(self) -> None:
        saved = dict(self._settings)
        for key, apply in (("binning", self.set_binning), ("pixel_format", self.set_pixel_format),
                           ("region", self.set_region), ("exposure", self.set_exposure),
                           ("gain", self.set_gain), ("trigger", self.set_trigger)):
            if key in saved:
                value = saved[key]
                apply(*value) if isinstance(value, tuple) else apply(value)

    # ---- read-back ---------------------------------------------------------------------------

    @property
    def sensor_size(self) -> tuple[int, int]:
        self._need_open()
        return self._sensor_size

    @property
    def pixel_formats(self) -> tuple[str, ...]:
        self._need_open()
        return self._pixel_formats

    @property
    def pixel_format(self) -> str:
        return self._io("read the pixel format", self._need_open().get_pixel_format_as_string)

    @property
    def region(self) -> tuple[int, int, int, int]:
        r = self._io("read the region", self._need_open().get_region)
        return int(r[0]), int(r[1]), int(r[2]), int(r[3])

    @property
    def binning(self) -> tuple[int, int]:
        b = self._io("read the binning", self._need_open().get_binning)
        return int(b[0]), int(b[1])

    @property
    def exposure_s(self) -> float:
        return self._io("read the exposure", self._need_open().get_exposure_time) * 1e-6

    @property
    def gain(self) -> float:
        return float(self._io("read the gain", self._need_open().get_gain))

    @property
    def trigger(self) -> dict:
        """The FrameStart trigger as the camera reports it (TriggerMode, TriggerSource)."""
        self._need_open()
        dev = self._device
        self._io("select the FrameStart trigger", dev.set_string_feature_value, "TriggerSelector", "FrameStart")
        return {f: self._io(f"read {f}", dev.get_string_feature_value, f) for f in ("TriggerMode", "TriggerSource")}

    def _read_back_exposure_gain(self) -> None:
        """What frames report: the camera's values, read once after each change rather than per frame."""
        self._exposure_s = self.exposure_s
        self._gain = self.gain if self._camera.is_gain_available() else 1.0

    # ---- settings -----------------------------------------------------------------------------

    def set_pixel_format(self, name: str) -> None:
        cam = self._need_stopped("the pixel format")
        if name not in self._offered_formats:
            raise CameraError(f"{self._who()}: pixel format {name!r} not offered; "
                              f"it has {', '.join(self._offered_formats)}")
        if name not in PIXEL_FORMATS:
            raise CameraError(f"{self._who()}: pixel format {name!r} is offered but this driver cannot decode it; "
                              f"use one of {', '.join(self._pixel_formats)}")
        self._io(f"set pixel format {name}", cam.set_pixel_format_from_string, name)
        self._settings["pixel_format"] = name

    def set_binning(self, bx: int, by: int) -> None:
        cam = self._need_stopped("the binning")
        if (bx, by) != (1, 1) and not cam.is_binning_available():
            raise CameraError(f"{self._who()}: binning {bx}x{by} requested, the camera has no binning")
        for axis, b, bounds in (("horizontal", bx, cam.get_x_binning_bounds),
                                ("vertical", by, cam.get_y_binning_bounds)):
            lo, hi = self._io(f"read the {axis} binning range", bounds)
            if int(b) != b or not lo <= b <= hi:
                raise CameraError(f"{self._who()}: {axis} binning {b} outside {lo} .. {hi}")
        self._io(f"set binning {bx}x{by}", cam.set_binning, int(bx), int(by))
        self._settings["binning"] = (int(bx), int(by))

    def set_region(self, x: int, y: int, width: int, height: int) -> None:
        """Checked against the binned sensor and the camera's increments, then read back."""
        cam = self._need_stopped("the region")
        bx, by = self.binning
        max_w, max_h = self._sensor_size[0] // bx, self._sensor_size[1] // by
        where = f"region x={x} y={y} {width}x{height}"
        if min(x, y) < 0 or width < 1 or height < 1 or x + width > max_w or y + height > max_h:
            raise CameraError(f"{self._who()}: {where} outside the {max_w}x{max_h} sensor (binning {bx}x{by})")
        w_min = self._io("read the width range", cam.get_width_bounds)[0]
        h_min = self._io("read the height range", cam.get_height_bounds)[0]
        if width < w_min or height < h_min:
            raise CameraError(f"{self._who()}: {where} smaller than the camera's minimum {w_min}x{h_min}")
        for label, value, incr in (("x", x, cam.get_x_offset_increment), ("y", y, cam.get_y_offset_increment),
                                   ("width", width, cam.get_width_increment),
                                   ("height", height, cam.get_height_increment)):
            step = self._io(f"read the {label} increment", incr)
            if step > 1 and value % step:
                raise CameraError(f"{self._who()}: {where}: {label} must be a multiple of {step}")
        self._io(f"set {where}", cam.set_region, int(x), int(y), int(width), int(height))
        got = self.region
        if got != (x, y, width, height):
            raise CameraError(f"{self._who()}: {where} requested, "
                              f"the camera set x={got[0]} y={got[1]} {got[2]}x{got[3]}")
        self._settings["region"] = (int(x), int(y), int(width), int(height))

    def set_exposure(self, seconds: float) -> None:
        cam = self._need_open()
        lo, hi = self._io("read the exposure range", cam.get_exposure_time_bounds)
        if not lo <= seconds * 1e6 <= hi:
            raise CameraError(f"{self._who()}: exposure {seconds:g} s outside {lo * 1e-6:g} .. {hi * 1e-6:g} s")
        self._io(f"set exposure {seconds:g} s", cam.set_exposure_time, seconds * 1e6)  # Aravis takes microseconds
        self._settings["exposure"] = float(seconds)
        self._read_back_exposure_gain()

    def set_gain(self, gain: float) -> None:
        """In the camera's unit (GenICam Gain is usually dB); the camera may round it (read `gain` back)."""
        cam = self._need_open()
        if not cam.is_gain_available():
            raise CameraError(f"{self._who()}: the camera has no gain control")
        lo, hi = self._io("read the gain range", cam.get_gain_bounds)
        if not lo <= gain <= hi:
            raise CameraError(f"{self._who()}: gain {gain:g} outside {lo:g} .. {hi:g}")
        self._io(f"set gain {gain:g}", cam.set_gain, float(gain))
        self._settings["gain"] = float(gain)
        self._read_back_exposure_gain()

    def set_trigger(self, source: str) -> None:
        """FrameStart trigger On from `source` ('software' or 'Line0', rising edge)."""
        cam = self._need_open()
        if source not in TRIGGER_SOURCES:
            raise CameraError(f"{self._who()}: trigger source must be one of {TRIGGER_SOURCES}, got {source!r}")
        genicam = _GENICAM_TRIGGER[source]
        offered = self._io("list the trigger sources", cam.dup_available_trigger_sources)
        if genicam not in offered:
            raise CameraError(f"{self._who()}: trigger source {genicam} not offered; it has {', '.join(offered)}")
        # Aravis turns every trigger off, then sets FrameStart: TriggerMode On, TriggerSource, RisingEdge.
        self._io(f"set trigger {genicam}", cam.set_trigger, genicam)
        self._trigger = source
        self._settings["trigger"] = source

    # ---- acquisition ----------------------------------------------------------------------------

    def start(self) -> None:
        """A fresh stream with n_buffers buffers of the current payload size, then AcquisitionStart."""
        self._need_open()
        if self._stream is None:
            self._start_stream()
        self._acquiring = True

    def _start_stream(self) -> None:
        cam = self._camera
        Aravis, _ = _aravis()
        payload = self._io("read the payload size", cam.get_payload)
        stream = self._io("create the stream", cam.create_stream, None, None)
        if isinstance(stream, Aravis.GvStream):
            # Aravis leaves the UDP receive buffer at the kernel default (~208 kB), which a frame burst
            # of more than ~120 kB overflows (incomplete frames, even on loopback). The kernel caps the
            # request at net.core.rmem_max.
            stream.set_property("socket-buffer", Aravis.GvStreamSocketBuffer.FIXED)
            stream.set_property("socket-buffer-size", max(4 * payload, SOCKET_BUFFER_MIN))
            # A packet lost on the link is asked for again (GVCP PACKETRESEND) before the frame is given up.
            stream.set_property("packet-resend", Aravis.GvStreamPacketResend.ALWAYS)
        for _ in range(self.n_buffers):
            stream.push_buffer(Aravis.Buffer.new_allocate(payload))
        self._stream = stream
        self._stream_base = {k: self.counters[k] for k in _STREAM_INFOS}
        self._frame_ids = _FrameCounter()
        self._owed = 0
        try:
            self._io("start acquisition", cam.start_acquisition)
        except CameraError:
            self._stream = None
            raise

    def stop(self) -> None:
        """AcquisitionStop and drop the stream; no device I/O once the link is known lost (never hangs)."""
        self._acquiring = False
        self._owed = 0
        if self._stream is None:
            return
        self._read_stream_tallies()
        try:
            if not self._link_lost.is_set():
                self._io("stop acquisition", self._camera.stop_acquisition)
        finally:
            self._stream = None

    def software_trigger(self) -> None:
        cam = self._need_open()
        if self._trigger != "software":
            raise CameraError(f"{self._who()}: software trigger while the trigger source is {self._trigger}")
        self._io("software trigger", cam.software_trigger)
        self._owed += 1

    def _read_stream_tallies(self) -> None:
        """The stream's resend figures (Aravis counts them per stream) added to those of earlier streams."""
        for key, info in _STREAM_INFOS.items():
            try:
                n = int(self._stream.get_info_uint64_by_name(info))
            except (AttributeError, TypeError):  # an Aravis before 0.8.11, or not a GigE Vision stream
                return
            self.counters[key] = self._stream_base.get(key, 0) + n

    def get_frame(self, timeout_s: float) -> Frame:
        """The next complete frame; incomplete buffers are counted and re-queued, and a frame owed to a
        software trigger is triggered again after an incomplete one (within timeout_s).

        FrameTimeout after timeout_s with the link alive (the owed frames are then given up);
        CameraLinkLost if the device no longer answers (this takes up to about 2.5 s more to tell).
        """
        self._need_open()
        if self._stream is None:
            raise CameraError(f"{self._who()}: get_frame before start()")
        Aravis, _ = _aravis()
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            if self._link_lost.is_set():  # Aravis's heartbeat thread gave up on the device
                raise self._lost()
            buf = self._stream.timeout_pop_buffer(max(1, int(min(left, _POP_SLICE_S) * 1e6)))
            if buf is None:
                continue
            try:
                count = self._frame_ids.advance(buf.get_frame_id())
                status = buf.get_status()
                frame = self._frame(buf, count) if status == Aravis.BufferStatus.SUCCESS else None
            finally:
                self._stream.push_buffer(buf)
            self._read_stream_tallies()
            if frame is None:
                self.counters["incomplete"] += 1
                log.debug("%s: frame %d %s, dropped", self._who(), count, status.value_nick)
                if self._owed and self._trigger == "software":  # ask for the frame once more
                    self._io("software trigger", self._camera.software_trigger)
                    self.counters["retriggers"] += 1
                continue
            self._owed = max(0, self._owed - 1)
            self.counters["frames"] += 1
            return frame
        self._owed = 0
        self.counters["timeouts"] += 1
        self._probe_link()
        raise FrameTimeout(f"{self._who()}: no frame within {timeout_s:.2f} s "
                           f"(trigger {self._trigger}; {self.counters['incomplete']} incomplete so far)")

    def _probe_link(self) -> None:
        """Tell "no frame yet" from "camera gone": read bootstrap register 0 (GigE and USB3 Vision both have it)."""
        self._io("check the link", self._device.read_register, 0)

    def _frame(self, buf, count: int) -> Frame:
        image = decode(buf.get_data(), buf.get_image_width(), buf.get_image_height(), buf.get_image_pixel_format())
        extras = {"device_frame_id": buf.get_frame_id(), "system_timestamp_ns": buf.get_system_timestamp(),
                  "pixel_format": _FORMAT_BY_CODE[buf.get_image_pixel_format()][0]}
        return Frame(image, count, buf.get_timestamp(), self._exposure_s, self._gain, extras)
