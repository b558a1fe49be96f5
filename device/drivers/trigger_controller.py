"""Driver for the phenorig trigger/strobe controller (Pico firmware) over USB CDC serial.

The far end may be the real Pico or hil_sim's twin behind a pty: the driver only
knows the device path (or a pyserial URL). A background reader thread decodes
frames, hands each reply to the request waiting for its sequence number, and
queues TRIGGER_EVENTs (stamped with host monotonic ns at reception) and FAULTs.
Every wait times out with a DeviceTimeout naming the device and the request.

When the link goes away (USB unplugged) every waiting request and wait_event
fails at once with LinkClosed. reconnect() reopens the same path with backoff
(a by-id symlink survives a replug), redoes the HELLO/version check and restores
the lines, strobe and dimming configured before, so the caller can arm() again.
A replug is a power cycle for the controller: it comes back disarmed and its
trigger ids restart at 1 (``reconnects`` tells the epochs apart).

Link noise never stops the reader: corrupt frames, bad CRCs, undecodable
messages, replies to a sequence number nobody waits for and replies of the
wrong type for a request are counted (``counters``) and dropped.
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

from .base import Driver
from .errors import DeviceError, DeviceTimeout, DeviceUnavailable, LinkClosed

log = logging.getLogger(__name__)


class DeviceNack(DeviceError):
    """The controller refused a request; ``reason`` is the protocol's NACK code."""

    def __init__(self, message, reason):
        super().__init__(message)
        self.reason = reason


class ControllerFault(DeviceError):
    """The controller latched a fault (FAULT message); it is disarmed until disarm() clears it."""

    def __init__(self, message, code):
        super().__init__(message)
        self.code = code


# the reply each request expects besides NACK; anything else under its seq is counted and dropped
_EXPECTED_REPLY = {c.HELLO: c.HELLO_REPLY, c.GET_STATUS: c.STATUS}


def drain_events(events: queue.Queue, timeout_s: float) -> list:
    """Every item the queue yields within timeout_s (0: just those already queued): a trigger driver's events()."""
    out = []
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        try:
            out.append(events.get(timeout=left) if left > 0 else events.get_nowait())
        except queue.Empty:
            if left <= 0:
                return out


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
    def __init__(self, request: str, expected: int):
        self.request = request
        self.expected = expected
        self.done = threading.Event()
        self.reply: c.Message | None = None
        self.faults_before = 0  # faults received before the reply (the wire is ordered)


class TriggerController(Driver):
    def __init__(self, port: str, timeout_s: float = 1.0, name: str = "trigger controller",
                 baudrate: int = 115200, serial_factory=None, max_events: int = 100_000,
                 keepalive_s: float | None = None):
        """serial_factory(port, baudrate) -> pyserial-like object; tests pass a fake.

        keepalive_s: send GET_STATUS whenever the link has been quiet this long, so the
        firmware's host-silence watchdog (safe state when the host dies) never trips on a
        healthy host that is only waiting, e.g. during a long free-run.
        """
        super().__init__(name)
        self.port = port
        self.keepalive_s = keepalive_s
        self._last_write = time.monotonic()
        self.timeout_s = timeout_s
        self._baudrate = baudrate
        self._factory = serial_factory or (lambda p, b: serial.serial_for_url(
            p, baudrate=b, timeout=0.05, write_timeout=timeout_s))
        self._ser = None
        self._reader: threading.Thread | None = None
        self._link_gen = 0  # bumped per open: a reader of an old link cannot touch the new one
        self._frames = framing.FrameDecoder()
        self._messages = c.MessageDecoder()
        self._lock = threading.RLock()  # seq allocation, pending table, writes
        self._pending: dict[int, _Pending] = {}
        self._seq = 0
        self._events: queue.Queue[TriggerEvent] = queue.Queue(maxsize=max_events)
        self.faults: list[Fault] = []
        self._closing = False
        self._last_event_seq: int | None = None
        self._unreported_fault: Fault | None = None
        self.unmatched_replies = 0
        self.mismatched_replies = 0
        self.events_dropped = 0
        self.event_seq_gaps = 0
        self._hello: dict | None = None  # the HELLO of the last reconnect
        # what was configured, replayed after a reconnect (the controller boots with defaults)
        self._lines: tuple[int, int] | None = None
        self._strobe: tuple[int, int] | None = None
        self._dimming: dict[int, int] = {}

    # ---- lifecycle ------------------------------------------------------
    def open(self) -> "TriggerController":
        try:
            ser = self._factory(self.port, self._baudrate)
        except (serial.SerialException, OSError) as e:
            raise DeviceUnavailable(f"{self._who()}: cannot open: {e}") from e
        self._ser = ser
        self._closing = False
        self._link_error = None
        self._frames.reset()
        self._link_gen += 1
        self._reader = threading.Thread(target=self._read_loop, args=(ser, self._link_gen),
                                        name="trigger-controller-reader", daemon=True)
        self._reader.start()
        self._write(b"\x00")  # a lone delimiter ends any partial frame on the device side
        if self.keepalive_s:
            threading.Thread(target=self._keepalive_loop, args=(self._link_gen,),
                             name="trigger-controller-keepalive", daemon=True).start()
        return self

    def _keepalive_loop(self, gen: int) -> None:
        while not self._closing and gen == self._link_gen and self._link_error is None:
            if time.monotonic() - self._last_write >= self.keepalive_s:
                try:
                    self.status()
                except DeviceError:
                    pass  # the next real request reports the link's state
            time.sleep(self.keepalive_s / 4)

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

    def _link_open(self) -> bool:
        return self._ser is not None

    def reconnect(self, timeout_s: float = 10.0, backoff: tuple[float, float] = (0.1, 2.0)) -> dict:
        """Reopen the port (with exponential backoff), check HELLO, restore lines/strobe/dimming.

        The controller comes back disarmed; arm() to continue. DeviceTimeout if it
        is not back within timeout_s; a wrong protocol version fails at once.
        Returns the HELLO information.
        """
        super().reconnect(timeout_s, backoff)
        return self._hello

    def _reconnect_attempt(self) -> None:
        try:
            self.open()
            self._hello = self.hello()
            self._restore_configuration()
        except BaseException:
            self.close()
            raise
        self._last_event_seq = None  # the controller's event counter restarted with it
        self._unreported_fault = None

    def _restore_configuration(self) -> None:
        if self._lines is not None:
            self.configure_lines(*self._lines)
        if self._strobe is not None:
            self.set_strobe(*self._strobe)
        for channel, level in sorted(self._dimming.items()):
            self.set_dimming(channel, level)

    def _link_counters(self) -> dict[str, int]:
        """Corrupt frames, undecodable messages, replies nobody waited for, events lost, faults."""
        return {
            "frames": self._frames.frames,
            "corrupt_frames": self._frames.errors,
            "bad_crc": self._frames.bad_crc,
            "bad_cobs": self._frames.bad_cobs,
            "bad_messages": self._messages.errors,
            "unmatched_replies": self.unmatched_replies,
            "mismatched_replies": self.mismatched_replies,
            "events_dropped": self.events_dropped,
            "event_seq_gaps": self.event_seq_gaps,
            "faults": len(self.faults),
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
        self._lines = (mask, pulse_us)

    def set_strobe(self, delay_us: int, width_us: int) -> None:
        self._request(c.SET_STROBE, delay_us=delay_us, width_us=width_us)
        self._strobe = (delay_us, width_us)

    def set_dimming(self, channel: int, level: int) -> None:
        self._request(c.SET_DIMMING, channel=channel, level=level)
        self._dimming[channel] = level

    def arm(self) -> None:
        self._answer_faults(self._exchange(c.ARM))

    def disarm(self) -> None:
        self._answer_faults(self._exchange(c.DISARM))

    def _answer_faults(self, pending: "_Pending") -> None:
        """ARM and DISARM clear the controller's fault: forget the one not yet reported if it came before
        their reply, but keep one that came after it (the controller faulted again at once)."""
        with self._lock:
            if len(self.faults) <= pending.faults_before:
                self._unreported_fault = None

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
        """Next trigger event; DeviceTimeout if none within timeout_s, LinkClosed if the link died,
        ControllerFault if the controller latched a fault (it is disarmed: no event would come)."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self._events.get(timeout=min(0.02, max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                pass
            if self._link_error is not None:
                raise LinkClosed(f"{self._who()}: link {self._link_error} while waiting for a trigger event")
            fault, self._unreported_fault = self._unreported_fault, None
            if fault is not None:
                raise ControllerFault(f"{self._who()}: controller fault {c.FAULT_NAMES.get(fault.code, fault.code)} "
                                      f"({fault.code}) while waiting for a trigger event: {fault.text}; "
                                      f"disarm() clears it", fault.code)
            if time.monotonic() >= deadline:
                raise DeviceTimeout(f"{self._who()}: no trigger event within {timeout_s:g} s")

    def events(self, timeout_s: float = 0.0) -> list[TriggerEvent]:
        """All events that arrive within timeout_s (0: just those already queued)."""
        return drain_events(self._events, timeout_s)

    # ---- internals ------------------------------------------------------
    def _who(self) -> str:
        return f"{self.name} ({self.port})"

    def _write(self, data: bytes) -> None:
        if self._ser is None or self._link_error is not None:
            raise LinkClosed(f"{self._who()}: link {self._link_error or 'not open'}")
        try:
            self._ser.write(data)
            self._last_write = time.monotonic()
        except serial.SerialTimeoutException as e:
            raise DeviceTimeout(f"{self._who()}: write not accepted within {self.timeout_s:g} s "
                                f"(the device is not reading)") from e
        except (serial.SerialException, OSError) as e:
            self._link_lost(f"failed ({e})")
            raise LinkClosed(f"{self._who()}: link failed on write: {e}") from e

    def _request(self, msg_type: int, **fields) -> c.Message:
        return self._exchange(msg_type, **fields).reply

    def _exchange(self, msg_type: int, **fields) -> "_Pending":
        """Send one request and wait for its reply (in the returned _Pending); NACK, a timeout and a lost
        link are errors naming the request."""
        req = c.type_name(msg_type)
        with self._lock:
            if self._link_error is not None or self._ser is None:
                raise LinkClosed(f"{self._who()}: link {self._link_error or 'not open'}, cannot send {req}")
            self._seq = self._seq % 0xFFFF + 1  # 1..65535
            seq = self._seq
            frame = framing.encode_frame(c.encode(msg_type, seq, **fields))
            pending = _Pending(req, _EXPECTED_REPLY.get(msg_type, c.ACK))
            self._pending[seq] = pending
            try:
                self._write(frame)
            except (LinkClosed, DeviceTimeout):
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
        return pending

    def _read_loop(self, ser, gen: int) -> None:
        while not self._closing and gen == self._link_gen:
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                if not self._closing and gen == self._link_gen:
                    self._link_lost(f"lost (unplugged? {e})")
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
                pending = self._pending.get(msg.seq)
                if pending is not None and msg.type not in (pending.expected, c.NACK):
                    self.mismatched_replies += 1  # keep waiting for the right reply (or time out)
                    log.debug("%s: %s for %s (seq %d) dropped", self._who(), msg.name, pending.request, msg.seq)
                    return
                self._pending.pop(msg.seq, None)
                if pending is not None:
                    pending.faults_before = len(self.faults)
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
            fault = Fault(msg["code"], msg["text"], host_ns)
            with self._lock:  # with arm()'s check: a fault is counted and pending together
                self.faults.append(fault)
                self._unreported_fault = fault
        else:  # a request type coming from the device
            self.unmatched_replies += 1

    def _link_lost(self, why: str) -> bool:
        first = super()._link_lost(why)
        self._fail_all(why)
        return first

    def _fail_all(self, why: str) -> None:
        if self._link_error is None:
            self._link_error = why
        with self._lock:
            pending = list(self._pending.values())
            self._pending.clear()
        for p in pending:
            p.done.set()  # reply stays None -> LinkClosed
