"""Vehicle odometry from the ISO 11783 / J1939 Wheel-Based Speed and Distance message (PGN 65096, WBSD).

A mobile rig takes one stereo pair every D metres, so the driver's job is a
trustworthy travelled distance: the tractor ECU broadcasts WBSD every 100 ms
with a 1 mm distance counter that runs 0..4 211 081 215 mm and then restarts
at zero, and an ECU restart zeroes it too. ``CanOdometry`` turns that counter
into a monotonic travelled distance (wraps and resets handled, implausible
jumps rejected), reports speed and direction, and says clearly when the bus
went quiet instead of serving an old speed as if it were current.

The byte layout lives in ``protocol/odometry.dbc`` (sources cited there) and
is decoded with cantools; receivers match the PGN, not the whole CAN id, so any
source address works unless ``source_address`` pins one.

Two different failures: a quiet bus (the ECU stops sending; ``stale``, cleared
by the next frame) and a failed bus object (recv raises: interface down, USB
adapter unplugged), which is LinkClosed until ``reconnect()`` recreates the bus
through ``bus_factory``. Either way the travelled distance carries on from the
ECU's absolute counter, so travel during the gap is counted, not lost or doubled.
"""

from __future__ import annotations

import importlib.resources
import logging
import math
import threading
import time
from dataclasses import dataclass
from functools import lru_cache

import can
import cantools

from .base import Driver
from .errors import DeviceError, DeviceTimeout, DeviceUnavailable, LinkClosed

log = logging.getLogger(__name__)

WBSD_PGN = 0xFE48  # 65096
WBSD_PRIORITY = 3
TRACTOR_ECU_ADDRESS = 0xF0  # ISO 11783 industry group 2 preferred address of the Tractor ECU
WBSD_DLC = 8
SPEED_MAX_VALID_RAW = 64255  # SAEvl01; 0xFB00.. = error / not available
DISTANCE_MAX_VALID_RAW = 4_211_081_215  # SAEds05; the counter restarts at 0 after this
DISTANCE_WRAP_RAW = DISTANCE_MAX_VALID_RAW + 1
SPEED_MAX_M_S = SPEED_MAX_VALID_RAW / 1000.0
JUMP_SLACK_M = 1.0  # a forward step larger than max speed x elapsed + this is not real travel

DIRECTIONS = {0: "reverse", 1: "forward", 2: "error", 3: "not available"}
KEY_SWITCH = {0: "off", 1: "not off", 2: "error", 3: "not available"}


class WbsdDecodeError(DeviceError, ValueError):
    """A frame with the WBSD id whose payload is not a WBSD payload (wrong length, remote frame)."""


class OdometryStale(DeviceError):
    """No WBSD frame for longer than the stale limit: the bus stopped or the ECU went silent."""


@dataclass(frozen=True)
class WbsdFrame:
    """One decoded WBSD payload; None where the ECU sends error / not available."""

    speed_m_s: float | None
    distance_raw_mm: int | None
    direction: str
    key_switch: str
    max_power_time_min: int | None

    @property
    def distance_m(self) -> float | None:
        return None if self.distance_raw_mm is None else self.distance_raw_mm / 1000.0


@lru_cache(maxsize=1)
def wbsd_message() -> cantools.database.can.Message:
    """The WBSD definition from the DBC shipped in the protocol package (read once)."""
    text = importlib.resources.files("protocol").joinpath("odometry.dbc").read_text(encoding="utf-8")
    return cantools.database.load_string(text, database_format="dbc").get_message_by_name("WBSD")


def wbsd_arbitration_id(source_address: int = TRACTOR_ECU_ADDRESS, priority: int = WBSD_PRIORITY) -> int:
    """29-bit id: priority (3 bits), EDP/DP 0, PF 0xFE, PS 0x48, source address."""
    return (priority & 0x7) << 26 | WBSD_PGN << 8 | (source_address & 0xFF)


def pgn_of(arbitration_id: int) -> int:
    """J1939 PGN of a 29-bit id; for PDU1 (PF < 240) the PS byte is a destination, not part of the PGN."""
    pf = (arbitration_id >> 16) & 0xFF
    if pf < 240:
        return (arbitration_id >> 8) & 0x3FF00
    return (arbitration_id >> 8) & 0x3FFFF


def decode_wbsd(data) -> WbsdFrame:
    """8 payload bytes -> WbsdFrame via cantools; any other length is a WbsdDecodeError."""
    data = bytes(data)
    if len(data) != WBSD_DLC:
        raise WbsdDecodeError(f"WBSD payload has {len(data)} bytes, expected {WBSD_DLC}: {data.hex()}")
    msg = wbsd_message()
    try:
        raw = msg.decode(data, decode_choices=False, scaling=False)
    except cantools.database.errors.DecodeError as e:  # only on a length cantools disagrees with
        raise WbsdDecodeError(f"WBSD payload {data.hex()}: {e}") from None
    speed_raw = raw["WheelBasedMachineSpeed"]
    distance_raw = raw["WheelBasedMachineDistance"]
    power_raw = raw["MaximumTimeOfTractorPower"]
    speed_signal = msg.get_signal_by_name("WheelBasedMachineSpeed")
    return WbsdFrame(
        speed_m_s=float(speed_signal.conversion.raw_to_scaled(speed_raw)) if speed_raw <= SPEED_MAX_VALID_RAW else None,
        distance_raw_mm=int(distance_raw) if distance_raw <= DISTANCE_MAX_VALID_RAW else None,
        direction=DIRECTIONS[raw["WheelBasedMachineDirection"]],
        key_switch=KEY_SWITCH[raw["KeySwitchState"]],
        max_power_time_min=int(power_raw) if power_raw <= 250 else None,
    )


def encode_wbsd(speed_m_s: float, distance_m: float, direction: str = "forward",
                key_switch: str = "not off") -> bytes:
    """cantools-encoded WBSD payload (start/stop, operator-reversed and power time sent as not available)."""
    inverse_dir = {v: k for k, v in DIRECTIONS.items()}
    inverse_key = {v: k for k, v in KEY_SWITCH.items()}
    return bytes(wbsd_message().encode({
        "WheelBasedMachineSpeed": round(speed_m_s * 1000),
        "WheelBasedMachineDistance": round(distance_m * 1000) % DISTANCE_WRAP_RAW,
        "MaximumTimeOfTractorPower": 0xFF,
        "WheelBasedMachineDirection": inverse_dir[direction],
        "KeySwitchState": inverse_key[key_switch],
        "ImplementStartStopOperations": 3,
        "OperatorDirectionReversed": 3,
    }, scaling=False, strict=False))


class _StepWatch:
    """One on_distance registration: fires at every further step_mm of travel."""

    def __init__(self, step_mm: int, start_mm: int, fn):
        self.step_mm = step_mm
        self.next_mm = start_mm + step_mm
        self.count = 0
        self.fn = fn


class CanOdometry(Driver):
    def __init__(self, channel, interface: str = "socketcan", bitrate: int = 250000,
                 source_address: int | None = None, bus_factory=can.Bus, stale_after_s: float = 0.5,
                 name: str = "odometry", poll_s: float = 0.05, clock=time.monotonic, sleep=time.sleep):
        """Opens the bus and starts the reader thread. source_address: accept WBSD only from that
        ECU (else from any). stale_after_s: 0.5 s is five missed 100 ms broadcasts. clock / sleep:
        what reconnect() waits with."""
        super().__init__(name, clock=clock, sleep=sleep)
        self.channel = channel
        self.interface = interface
        self.source_address = source_address
        self.stale_after_s = stale_after_s
        self.poll_s = poll_s
        self._cond = threading.Condition()
        self._speed: float | None = None
        self._direction = "not available"
        self._last_update_ns: int | None = None
        self._last_raw: int | None = None
        self._last_raw_ns: int | None = None
        self._travelled_mm = 0
        self._watches: list[_StepWatch] = []
        self._closed = True
        self._bus = None
        self._opened_ns = time.monotonic_ns()
        self.frames_decoded = 0
        self.frames_undecodable = 0
        self.frames_ignored = 0  # other PGNs / other source addresses
        self.error_frames = 0
        self.distance_not_available = 0
        self.wraps_seen = 0
        self.resets_seen = 0
        self.jumps_rejected = 0
        self.last_decode_error: str | None = None
        mask = 0x03FFFF00 | (0xFF if source_address is not None else 0)
        filters = [{"can_id": WBSD_PGN << 8 | (source_address or 0), "can_mask": mask, "extended": True}]
        self._bus_factory = bus_factory
        self._bus_kwargs = {"channel": channel, "interface": interface, "bitrate": bitrate, "can_filters": filters}
        self.open()

    def _open_bus(self):
        try:
            return self._bus_factory(**self._bus_kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as e:  # reconnect() retries DeviceUnavailable
            raise DeviceUnavailable(f"{self._who()}: cannot open CAN bus: {e}") from e

    def _start_reader(self) -> None:
        """One reader thread per bus object; it gets its bus and stop event so a replaced one never
        touches the new bus."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, args=(self._bus, self._stop),
                                        name=f"{self.name}-can-reader", daemon=True)
        self._thread.start()

    def _stop_reader(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        try:
            self._bus.shutdown()
        except Exception:
            pass

    # ---- lifecycle ------------------------------------------------------
    def open(self) -> "CanOdometry":
        """Open the bus and start its reader (the constructor does; open() again after close())."""
        if not self._closed:
            return self
        bus = self._open_bus()
        with self._cond:
            self._bus = bus
            self._link_error = None
            self._closed = False
        self._start_reader()
        return self

    def close(self) -> None:
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        self._stop_reader()

    def _link_open(self) -> bool:
        return not self._closed

    def reconnect(self, timeout_s: float = 10.0, backoff: tuple[float, float] = (0.1, 2.0)) -> "CanOdometry":
        """Recreate the bus through bus_factory (exponential backoff) and restart the reader.

        The travelled distance, counters and on_distance registrations carry on: the next frame's
        counter is folded in against the last one seen, so travel while the bus was down is counted
        once (wraps, ECU resets and implausible jumps handled as ever). `stale` until that frame.
        DeviceTimeout naming the device if the bus cannot be opened within timeout_s.
        """
        with self._cond:  # a working bus is down from here until reopened (a failed one keeps its reason)
            self._link_lost("CAN bus shut down by reconnect(), not reopened yet")
            self._cond.notify_all()
        return super().reconnect(timeout_s, backoff)

    # ---- state ----------------------------------------------------------
    @property
    def distance_m(self) -> float:
        """Travelled distance since the first frame this driver saw (monotonic; wraps and resets absorbed)."""
        with self._cond:
            return self._travelled_mm / 1000.0

    @property
    def speed_m_s(self) -> float | None:
        """Last reported speed; None if the ECU sends 'not available'. Stale -> OdometryStale."""
        with self._cond:
            self._raise_if_stale()
            return self._speed

    @property
    def direction(self) -> str:
        """'forward', 'reverse', 'error' or 'not available' (the last direction is kept at standstill)."""
        with self._cond:
            return self._direction

    @property
    def last_update_ns(self) -> int | None:
        """time.monotonic_ns() of the last decoded WBSD frame (None before the first)."""
        with self._cond:
            return self._last_update_ns

    @property
    def stale(self) -> bool:
        with self._cond:
            return self._stale_for_s() is not None

    def check(self) -> None:
        """Raise a DeviceError naming the device if the bus failed, was closed or went quiet."""
        with self._cond:
            self._raise_if_down()
            self._raise_if_stale()

    def _link_counters(self) -> dict[str, int]:
        with self._cond:
            return {"decoded": self.frames_decoded, "undecodable": self.frames_undecodable,
                    "ignored": self.frames_ignored, "error_frames": self.error_frames,
                    "distance_not_available": self.distance_not_available, "wraps": self.wraps_seen,
                    "resets": self.resets_seen, "jumps_rejected": self.jumps_rejected}

    # ---- waiting and callbacks -----------------------------------------
    def wait_distance(self, delta_m: float, timeout_s: float) -> float:
        """Block until the vehicle has travelled delta_m beyond where it is now; returns the distance
        reached. DeviceTimeout (saying whether the bus is quiet or the vehicle just stands) on timeout."""
        if not math.isfinite(delta_m) or delta_m < 0:
            raise ValueError(f"{self._who()}: distance step {delta_m!r} must be finite and >= 0")
        deadline = time.monotonic() + timeout_s
        with self._cond:
            start = self._travelled_mm
            target = start + round(delta_m * 1000)
            while self._travelled_mm < target:
                self._raise_if_down()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeout(f"{self._who()}: vehicle did not travel {delta_m:g} m within {timeout_s:g} s "
                                        f"(moved {(self._travelled_mm - start) / 1000:.3f} m; {self._why_no_progress()})")
                self._cond.wait(min(remaining, self.poll_s))
            return self._travelled_mm / 1000.0

    def on_distance(self, step_m: float, fn):
        """Call fn(n, distance_m) from the reader thread each time another step_m has been travelled
        (n = 1, 2, ...; one call per step even if a frame covers several). Returns an unsubscribe callable.
        fn must be quick; its exceptions are logged, never kill the reader."""
        step_mm = round(step_m * 1000)
        if step_mm < 1:
            raise ValueError(f"{self._who()}: distance step {step_m!r} m is below the 1 mm resolution")
        with self._cond:
            watch = _StepWatch(step_mm, self._travelled_mm, fn)
            self._watches.append(watch)

        def unsubscribe():
            with self._cond:
                if watch in self._watches:
                    self._watches.remove(watch)
        return unsubscribe

    # ---- frame handling (the reader thread; tests may feed frames directly) ----
    def handle_message(self, msg: can.Message, now_ns: int | None = None) -> None:
        """Account for one received frame. Never raises: malformed frames are counted and dropped."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        if msg.is_error_frame:
            with self._cond:
                self.error_frames += 1
            return
        arb = msg.arbitration_id
        if (not msg.is_extended_id or pgn_of(arb) != WBSD_PGN
                or (self.source_address is not None and arb & 0xFF != self.source_address)):
            with self._cond:
                self.frames_ignored += 1
            return
        try:
            if msg.is_remote_frame:
                raise WbsdDecodeError("remote frame with the WBSD id (J1939 requests use PGN 59904)")
            if msg.dlc != len(msg.data):
                raise WbsdDecodeError(f"DLC {msg.dlc} but {len(msg.data)} data bytes")
            frame = decode_wbsd(msg.data)
        except Exception as e:  # WbsdDecodeError, or anything odd a foreign frame provokes
            with self._cond:
                self.frames_undecodable += 1
                self.last_decode_error = str(e)
            log.debug("%s: dropped WBSD frame 0x%08X: %s", self._who(), arb, e)
            return
        with self._cond:
            self.frames_decoded += 1
            self._speed = frame.speed_m_s
            self._direction = frame.direction
            if frame.distance_raw_mm is None:
                self.distance_not_available += 1
            else:
                self._advance(frame.distance_raw_mm, now_ns)
            self._last_update_ns = now_ns
            due = self._due_callbacks()
            self._cond.notify_all()
        for fn, n, dist in due:
            try:
                fn(n, dist)
            except Exception:
                log.exception("%s: on_distance callback %r failed", self._who(), fn)

    # ---- internals ------------------------------------------------------
    def _who(self) -> str:
        return f"{self.name} (CAN {self.interface}:{self.channel})"

    def _advance(self, raw: int, now_ns: int) -> None:
        """Fold one counter value into the travelled distance (caller holds the lock)."""
        last, last_ns = self._last_raw, self._last_raw_ns
        self._last_raw, self._last_raw_ns = raw, now_ns
        if last is None:
            return
        dt_s = max(0.0, (now_ns - last_ns) / 1e9)
        limit_mm = int(1000 * (SPEED_MAX_M_S * dt_s + JUMP_SLACK_M))
        forward = (raw - last) % DISTANCE_WRAP_RAW
        if forward <= limit_mm:
            if raw < last:
                self.wraps_seen += 1
            self._travelled_mm += forward
        elif raw <= limit_mm:
            self.resets_seen += 1
            log.warning("%s: distance counter went back from %d mm to %d mm (ECU reset); counting on",
                        self._who(), last, raw)
            self._travelled_mm += raw
        else:
            self.jumps_rejected += 1
            log.warning("%s: distance counter jumped from %d mm to %d mm in %.3f s; ignored that step",
                        self._who(), last, raw, dt_s)

    def _due_callbacks(self) -> list:
        due = []
        for w in self._watches:
            while self._travelled_mm >= w.next_mm:
                w.count += 1
                w.next_mm += w.step_mm
                due.append((w.fn, w.count, self._travelled_mm / 1000.0))
        return due

    def _stale_for_s(self) -> float | None:
        ref = self._last_update_ns if self._last_update_ns is not None else self._opened_ns
        age = (time.monotonic_ns() - ref) / 1e9
        return age if age > self.stale_after_s else None

    def _raise_if_stale(self) -> None:
        age = self._stale_for_s()
        if age is not None:
            what = "no WBSD frame yet" if self._last_update_ns is None else "no WBSD frame"
            raise OdometryStale(f"{self._who()}: {what} for {age:.2f} s (limit {self.stale_after_s:g} s): "
                                f"CAN bus stopped, unplugged, or the vehicle ECU is off")

    def _raise_if_down(self) -> None:
        if self._link_error is not None:
            raise LinkClosed(f"{self._who()}: {self._link_error}")
        if self._closed:
            raise LinkClosed(f"{self._who()}: closed")

    def _why_no_progress(self) -> str:
        age = self._stale_for_s()
        if age is not None:
            return f"no WBSD frame for {age:.2f} s: bus stopped or ECU off"
        return f"frames arrive, speed {self._speed} m/s: the vehicle is standing"

    def _read_loop(self, bus, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                msg = bus.recv(timeout=self.poll_s)
            except Exception as e:  # can.CanError, OSError: interface down, adapter unplugged
                with self._cond:
                    if not self._closed and not stop.is_set() and self._link_lost(
                            f"CAN receive failed: {e}; reconnect() to recreate the bus"):
                        log.error("%s: %s", self._who(), self._link_error)
                    self._cond.notify_all()
                return
            if msg is not None:
                self.handle_message(msg)
