"""Fake transports that hold the exact exchanges a driver must make, in the manner of pymeasure's expected_protocol.

Each fake takes a list of (what the driver sends, what the device answers) and
fails when the driver sends something else, sends more than the list holds, or
leaves exchanges unmade (checked when the ``expected_protocol`` block ends).
A reply that is an exception instance is raised instead (a NACK, an unplugged
adapter). The first mismatch is kept, so a driver that catches the assertion
still fails the test at the end.

- ``ExpectedSerial``: pyserial-like byte stream (write / read / in_waiting);
- ``ExpectedHid``: hidapi-like device and enumeration (feature reports);
- ``ExpectedI2C``: smbus2-like register transactions, written as the bytes on the bus;
- ``ExpectedCanBus``: python-can-like bus (send / recv of frames).
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager


class ProtocolMismatch(AssertionError):
    """The driver's exchanges differ from the expected ones."""


class _Script:
    def __init__(self, exchanges):
        self.remaining = list(exchanges)
        self.made = 0
        self.failure: ProtocolMismatch | None = None
        self._lock = threading.RLock()

    def fail(self, message: str):
        with self._lock:
            if self.failure is None:
                self.failure = ProtocolMismatch(f"exchange {self.made + 1}: {message}")
            raise self.failure

    def assert_done(self) -> None:
        if self.failure is not None:
            raise self.failure
        if self.remaining:
            raise ProtocolMismatch(f"{len(self.remaining)} expected exchange(s) not made, the next: "
                                   f"{self.remaining[0]!r}")


@contextmanager
def expected_protocol(fake):
    """Yield the fake; on leaving, fail if an exchange went wrong or was not made."""
    yield fake
    fake.script.assert_done()


def _reply(value):
    if isinstance(value, BaseException):
        raise value
    return value


# ---- serial ---------------------------------------------------------------------------------
class ExpectedSerial:
    """pyserial-like port. exchanges: (bytes written, bytes replied); a write may come in pieces.

    initial: bytes readable at once (a power-up banner). Replies are read back a few bytes at a
    time (chunk), so drivers are held to frames and lines that arrive split."""

    def __init__(self, exchanges, initial: bytes = b"", chunk: int = 3):
        self.script = _Script(exchanges)
        self._pending = bytearray()
        self._rx = bytearray(initial)
        self._cv = threading.Condition()
        self._chunk = chunk
        self.is_open = True

    def write(self, data) -> int:
        data = bytes(data)
        s = self.script
        with s._lock:
            if not self.is_open:
                s.fail(f"write {data.hex(' ')} after close")
            self._pending += data
            if not s.remaining:
                s.fail(f"unexpected write {bytes(self._pending).hex(' ')} (no exchange left)")
            want, reply = s.remaining[0]
            if not want.startswith(bytes(self._pending)):
                s.fail(f"wrote {bytes(self._pending).hex(' ')} ({bytes(self._pending)!r}), "
                       f"expected {want.hex(' ')} ({want!r})")
            if bytes(self._pending) != want:
                return len(data)
            s.remaining.pop(0)
            s.made += 1
            self._pending.clear()
        if isinstance(reply, BaseException):
            raise reply
        with self._cv:
            self._rx += reply
            self._cv.notify_all()
        return len(data)

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        with self._cv:
            if not self._rx:
                self._cv.wait(0.02)
            n = min(size, self._chunk, len(self._rx))
            out = bytes(self._rx[:n])
            del self._rx[:n]
            return out

    def reset_input_buffer(self) -> None:
        with self._cv:
            self._rx.clear()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.is_open = False

    def reopened(self) -> "ExpectedSerial":
        """The same port opened again (what a serial_factory returns on a reconnect); unread input is gone."""
        with self._cv:
            self._rx.clear()
        self.is_open = True
        return self


# ---- HID ------------------------------------------------------------------------------------
class ExpectedHid:
    """hidapi-like: ``device()`` makes hid.device objects and ``enumerate`` is hid.enumerate, all on one
    script of (call name, arguments tuple, return value); feature report data is compared as bytes."""

    def __init__(self, exchanges):
        self.script = _Script(exchanges)
        self.closed = 0

    def call(self, name: str, *args):
        s = self.script
        with s._lock:
            if not s.remaining:
                s.fail(f"unexpected {name}{args!r} (no exchange left)")
            want_name, want_args, reply = s.remaining[0]
            if (name, args) != (want_name, tuple(want_args)):
                s.fail(f"called {name}{args!r}, expected {want_name}{tuple(want_args)!r}")
            s.remaining.pop(0)
            s.made += 1
        return _reply(reply)

    def enumerate(self, vendor_id: int = 0, product_id: int = 0):
        return self.call("enumerate", vendor_id, product_id)

    def device(self):
        return _HidDevice(self)


class _HidDevice:
    def __init__(self, bus: ExpectedHid):
        self._bus = bus

    def open_path(self, path):
        return self._bus.call("open_path", path)

    def get_product_string(self):
        return self._bus.call("get_product_string")

    def get_feature_report(self, report_id, length):
        return self._bus.call("get_feature_report", report_id, length)

    def send_feature_report(self, data):
        return self._bus.call("send_feature_report", bytes(data))

    def write(self, data):
        return self._bus.call("write", bytes(data))

    def close(self):
        self._bus.closed += 1


# ---- I2C ------------------------------------------------------------------------------------
def i2c_write(address: int, register: int, data: bytes | BaseException):
    """A register write as on the bus: START, address+W, register (command code), data bytes, STOP.
    An exception instance instead of the data: the write (of any data) fails with it."""
    return ("write", address, register, data)


def i2c_read(address: int, register: int, data: bytes | BaseException):
    """A register read: START, address+W, register, repeated START, address+R, the device's bytes, STOP."""
    return ("read", address, register, data)


class ExpectedI2C:
    """smbus2.SMBus-like. SMBus word transactions carry the low byte first (SMBus 2.0, 6.5.4/6.5.5), so a
    word call is checked against the bytes of the exchange in that order."""

    def __init__(self, exchanges):
        self.script = _Script(exchanges)
        self.closed = False

    def _next(self, kind: str, address: int, register: int, data: bytes = b"", length: int = 0):
        """The next exchange, checked: a write's bytes, or a read's length; returns what the device answers."""
        s = self.script
        doing = (f"read of {length} byte(s) from register 0x{register:02X} at 0x{address:02X}" if kind == "read"
                 else f"write of {data.hex(' ')} to register 0x{register:02X} at 0x{address:02X}")
        with s._lock:
            if self.closed:
                s.fail(f"{doing} after close")
            if not s.remaining:
                s.fail(f"unexpected {doing} (no exchange left)")
            want_kind, want_address, want_register, answer = s.remaining[0]
            if (kind, address, register) != (want_kind, want_address, want_register):
                s.fail(f"{doing}, expected {s.remaining[0]!r}")
            if kind == "write" and not isinstance(answer, BaseException) and data != answer:
                s.fail(f"{doing}, expected {answer.hex(' ')}")
            if kind == "read" and not isinstance(answer, BaseException) and len(answer) != length:
                s.fail(f"{doing}, expected a read of {len(answer)} byte(s)")
            s.remaining.pop(0)
            s.made += 1
        if isinstance(answer, BaseException):
            raise answer
        return answer if kind == "read" else None

    def read_word_data(self, i2c_addr: int, register: int, force=None) -> int:
        lo, hi = self._next("read", i2c_addr, register, length=2)
        return lo | hi << 8

    def write_word_data(self, i2c_addr: int, register: int, value: int, force=None) -> None:
        self._next("write", i2c_addr, register, bytes([value & 0xFF, value >> 8 & 0xFF]))

    def read_byte_data(self, i2c_addr: int, register: int, force=None) -> int:
        return self._next("read", i2c_addr, register, length=1)[0]

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force=None) -> None:
        self._next("write", i2c_addr, register, bytes([value]))

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force=None) -> list[int]:
        return list(self._next("read", i2c_addr, register, length=length))

    def write_i2c_block_data(self, i2c_addr: int, register: int, data, force=None) -> None:
        self._next("write", i2c_addr, register, bytes(data))

    def close(self) -> None:
        self.closed = True

    def reopened(self) -> "ExpectedI2C":
        """The same bus opened again (what a bus_factory returns on a reconnect)."""
        self.closed = False
        return self


# ---- CAN ------------------------------------------------------------------------------------
def frame(arbitration_id: int, data: bytes, extended: bool = True, **kw):
    """A python-can Message as it arrives from the bus."""
    import can

    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended, **kw)


class ExpectedCanBus:
    """python-can BusABC-like. exchanges: (frame the driver sends, or None for none, [frames the bus
    delivers after it]). Frames after a None are on the bus from the start, or once the send before
    them was made. ``factory`` stands for can.Bus and records its keyword arguments."""

    def __init__(self, exchanges):
        self.script = _Script(exchanges)
        self._rx: list = []
        self._cv = threading.Condition()
        self.opened_with: list[dict] = []
        self.shut_down = 0
        self._popped = self._handled = 0
        self._deliver_unprompted()

    def factory(self, **kwargs):
        self.opened_with.append(kwargs)
        return self

    def _deliver_unprompted(self) -> None:
        s = self.script
        with s._lock, self._cv:
            while s.remaining and s.remaining[0][0] is None:
                self._rx.extend(s.remaining.pop(0)[1])
                s.made += 1
            self._cv.notify_all()

    def send(self, msg, timeout=None) -> None:
        s = self.script
        got = (msg.arbitration_id, bytes(msg.data), msg.is_extended_id)
        with s._lock:
            if not s.remaining:
                s.fail(f"unexpected send of 0x{got[0]:08X} {got[1].hex(' ')} (no exchange left)")
            want, replies = s.remaining[0]
            if got != (want.arbitration_id, bytes(want.data), want.is_extended_id):
                s.fail(f"sent 0x{got[0]:08X} {got[1].hex(' ')}, expected 0x{want.arbitration_id:08X} "
                       f"{bytes(want.data).hex(' ')}")
            s.remaining.pop(0)
            s.made += 1
            with self._cv:
                self._rx.extend(replies)
                self._cv.notify_all()
        self._deliver_unprompted()

    def recv(self, timeout=None):
        with self._cv:
            self._handled = self._popped  # a single reader asks again only once it has handled the last frame
            self._cv.notify_all()
            if not self._rx:
                self._cv.wait(timeout if timeout is not None else 0.05)
            if not self._rx:
                return None
            msg = self._rx.pop(0)
            self._popped += 1
        return _reply(msg)

    def wait_delivered(self, timeout_s: float = 2.0) -> None:
        """Until the driver has received, and handled, every frame delivered so far."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._rx or self._handled < self._popped:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ProtocolMismatch(f"{len(self._rx)} frame(s) never received by the driver")
                self._cv.wait(left)

    def shutdown(self) -> None:
        self.shut_down += 1
