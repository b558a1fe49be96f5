"""Driver for the phenorig trigger/strobe controller (Pico firmware) over USB CDC serial.

The far end may be the real Pico or hil_sim's twin behind a pty: the driver only
knows the device path (or a pyserial URL). A background reader thread decodes
frames, hands each reply to the request waiting for its sequence number, and
queues TRIGGER_EVENTs (stamped with host monotonic ns at reception) and FAULTs.
Every wait times out with a DeviceTimeout naming the device and the request.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

import serial

from protocol import controller as c
from protocol import framing

from .errors import DeviceError, DeviceTimeout, LinkClosed

log = logging.getLogger(__name__)


class DeviceNack(DeviceError):
    """The controller refused a request; ``reason`` is the protocol's NACK code."""

    def __init__(self, message, reason):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class TriggerEvent:
    trigger_id: int
    controller_us: int
    host_ns: int  # time.monotonic_ns() when the frame arrived
    strobe_delay_us: int = 0
    strobe_width_us: int = 0
    lines_mask: int = 0


@dataclass(frozen=True)
class Fault:
    code: int
    text: str
    host_ns: int


class _Pending:
    def __init__(self, request: str):
        self.request = request
        self.done = threading.Event()
        self.reply: c.Message | None = None


class TriggerController:
    def __init__(self, port: str, timeout_s: float = 1.0, name: str = "trigger controller",
                 baudrate: int = 115200, serial_factory=None, max_events: int = 100_000):
        """serial_factory(port, baudrate) -> pyserial-like object; tests pass a fake."""
        self.port = port
        self.timeout_s = timeout_s
        self.name = name
        self._baudrate = baudrate
        self._factory = serial_factory or (lambda p, b: serial.serial_for_url(p, baudrate=b, timeout=0.05))
        self._ser = None
        self._reader: threading.Thread | None = None
        self._frames = framing.FrameDecoder()
        self._messages = c.MessageDecoder()
        self._lock = threading.RLock()  # seq allocation, pending table, writes
        self._pending: dict[int, _Pending] = {}
        self._seq = 0
        self._events: queue.Queue[TriggerEvent] = queue.Queue(maxsize=max_events)
        self.faults: list[Fault] = []
        self._link_error: str | None = None
        self._closing = False
        self._last_event_seq: int | None = None
        self.unmatched_replies = 0
        self.events_dropped = 0
        self.event_seq_gaps = 0

    # ---- lifecycle ------------------------------------------------------
    def open(self) -> "TriggerController":
        try:
            self._ser = self._factory(self.port, self._baudrate)
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"{self._who()}: cannot open: {e}") from e
        self._closing = False
        self._link_error = None
        self._frames.reset()
        self._reader = threading.Thread(target=self._read_loop, name="trigger-controller-reader", daemon=True)
        self._reader.start()
        self._write(b"\x00")  # a lone delimiter ends any partial frame on the device side
        return self

    def close(self) -> None:
        self._closing = True
        self._fail_all("closed")
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=1.0)
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:
                pass
        self._ser = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    @property
    def counters(self) -> dict[str, int]:
        """Link health: corrupt frames, undecodable messages, replies nobody waited for."""
        return {
            "frames": self._frames.frames,
            "corrupt_frames": self._frames.errors,
            "bad_messages": self._messages.errors,
            "unmatched_replies": self.unmatched_replies,
            "events_dropped": self.events_dropped,
            "event_seq_gaps": self.event_seq_gaps,
        }

    # ---- requests -------------------------------------------------------
    def hello(self) -> dict:
        r = self._request(c.HELLO)
        if r["protocol"] != c.PROTOCOL_VERSION or r.version != c.PROTOCOL_VERSION:
            raise DeviceError(f"{self._who()}: firmware speaks protocol {r['protocol']}, "
                              f"this driver speaks {c.PROTOCOL_VERSION}")
        return {"protocol": r["protocol"], "firmware": r["firmware"], "build": r["build"]}

    def configure_lines(self, mask: int, pulse_us: int) -> None:
        self._request(c.CONFIGURE_LINES, lines_mask=mask, pulse_us=pulse_us)

    def set_strobe(self, delay_us: int, width_us: int) -> None:
        self._request(c.SET_STROBE, delay_us=delay_us, width_us=width_us)

    def set_dimming(self, channel: int, level: int) -> None:
        self._request(c.SET_DIMMING, channel=channel, level=level)

    def arm(self) -> None:
        self._request(c.ARM)

    def disarm(self) -> None:
        self._request(c.DISARM)

    def fire(self, count: int = 1) -> None:
        """Fire now; each trigger's TriggerEvent arrives asynchronously (wait_event)."""
        self._request(c.FIRE, count=count)

    def start_rate(self, hz: float) -> None:
        mhz = round(hz * 1000)
        if mhz < 1:
            raise ValueError(f"{self._who()}: rate {hz} Hz is below 1 mHz")
        self._request(c.START_RATE, rate_mhz=mhz)

    def stop(self) -> None:
        self._request(c.STOP)

    def status(self) -> dict:
        r = self._request(c.GET_STATUS)
        return {"armed": bool(r["armed"]), "running": bool(r["running"]),
                "next_trigger_id": r["next_trigger_id"], "controller_us": r["controller_us"],
                "fault": r["fault"], "fault_name": c.FAULT_NAMES.get(r["fault"], str(r["fault"]))}

    # ---- events ---------------------------------------------------------
    def wait_event(self, timeout_s: float | None = None) -> TriggerEvent:
        """Next trigger event; DeviceTimeout if none within timeout_s, LinkClosed if the link died."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self._events.get(timeout=min(0.05, max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                pass
            if self._link_error is not None:
                raise LinkClosed(f"{self._who()}: link {self._link_error} while waiting for a trigger event")
            if time.monotonic() >= deadline:
                raise DeviceTimeout(f"{self._who()}: no trigger event within {timeout_s:g} s")

    def events(self, timeout_s: float = 0.0) -> list[TriggerEvent]:
        """All events that arrive within timeout_s (0: just those already queued)."""
        out = []
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                out.append(self._events.get(timeout=left) if left > 0 else self._events.get_nowait())
            except queue.Empty:
                if left <= 0:
                    return out

    # ---- internals ------------------------------------------------------
    def _who(self) -> str:
        return f"{self.name} ({self.port})"

    def _write(self, data: bytes) -> None:
        if self._ser is None or self._link_error is not None:
            raise LinkClosed(f"{self._who()}: link {self._link_error or 'not open'}")
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as e:
            self._link_lost(f"failed ({e})")
            raise LinkClosed(f"{self._who()}: link failed on write: {e}") from e

    def _request(self, msg_type: int, **fields) -> c.Message:
        req = c.type_name(msg_type)
        with self._lock:
            if self._link_error is not None or self._ser is None:
                raise LinkClosed(f"{self._who()}: link {self._link_error or 'not open'}, cannot send {req}")
            self._seq = self._seq % 0xFFFF + 1  # 1..65535
            seq = self._seq
            frame = framing.encode_frame(c.encode(msg_type, seq, **fields))
            pending = _Pending(req)
            self._pending[seq] = pending
            try:
                self._write(frame)
            except LinkClosed:
                self._pending.pop(seq, None)
                raise
        if not pending.done.wait(self.timeout_s):
            with self._lock:
                self._pending.pop(seq, None)
            raise DeviceTimeout(f"{self._who()}: no reply to {req} (seq {seq}) within {self.timeout_s:g} s")
        reply = pending.reply
        if reply is None:
            raise LinkClosed(f"{self._who()}: link {self._link_error} while waiting for the reply to {req}")
        if reply.type == c.NACK:
            reason = reply["reason"]
            raise DeviceNack(f"{self._who()}: {req} refused: {c.nack_reason(reason)} (NACK {reason})", reason)
        return reply

    def _read_loop(self) -> None:
        ser = self._ser
        while not self._closing:
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                if not self._closing:
                    self._link_lost(f"lost ({e})")
                return
            if not data:
                continue
            host_ns = time.monotonic_ns()
            for payload in self._frames.feed(data):
                msg = self._messages.decode(payload)
                if msg is None:
                    log.debug("%s: bad message: %s", self._who(), self._messages.last_error)
                    continue
                self._dispatch(msg, host_ns)

    def _dispatch(self, msg: c.Message, host_ns: int) -> None:
        if msg.type in c.REPLIES:
            with self._lock:
                pending = self._pending.pop(msg.seq, None)
            if pending is None:
                self.unmatched_replies += 1
                return
            pending.reply = msg
            pending.done.set()
            return
        if self._last_event_seq is not None and msg.seq != (self._last_event_seq + 1) & 0xFFFF:
            self.event_seq_gaps += 1
        self._last_event_seq = msg.seq
        if msg.type == c.TRIGGER_EVENT:
            ev = TriggerEvent(msg["trigger_id"], msg["controller_us"], host_ns, msg["strobe_delay_us"],
                              msg["strobe_width_us"], msg["lines_mask"])
            try:
                self._events.put_nowait(ev)
            except queue.Full:
                self.events_dropped += 1
        elif msg.type == c.FAULT:
            log.warning("%s: FAULT %d: %s", self._who(), msg["code"], msg["text"])
            self.faults.append(Fault(msg["code"], msg["text"], host_ns))
        else:  # a request type coming from the device
            self.unmatched_replies += 1

    def _link_lost(self, why: str) -> None:
        if self._link_error is None:
            self._link_error = why
        self._fail_all(why)

    def _fail_all(self, why: str) -> None:
        if self._link_error is None:
            self._link_error = why
        with self._lock:
            pending = list(self._pending.values())
            self._pending.clear()
        for p in pending:
            p.done.set()  # reply stays None -> LinkClosed
