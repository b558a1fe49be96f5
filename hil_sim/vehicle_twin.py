"""Twin of a tractor ECU broadcasting Wheel-Based Speed and Distance (PGN 65096) on a python-can bus.

It drives along at a set speed on its own clock, stops where told, and sends
the WBSD bytes every period (100 ms on a real tractor). It packs the bytes with
struct from the ISO 11783-7 layout rather than from the DBC, so a test that
runs it against the cantools driver checks the DBC too. Faults a real bus
shows: silence (stop_bus), malformed frames, the distance counter wrapping at
4 211 081 215 mm and an ECU zeroing it. ``FlakyBusFactory`` is the receiver's
side: a bus_factory whose real python-can buses fail recv on demand (interface
down, USB-CAN adapter pulled) and which can refuse to open new ones for a while.
"""

from __future__ import annotations

import random
import struct
import threading
import time

import can

WBSD_PGN = 0xFE48
PRIORITY = 3
TRACTOR_ECU_ADDRESS = 0xF0
DISTANCE_WRAP_MM = 4_211_081_216  # valid counter 0..4211081215 mm, then it restarts at 0
SPEED_MAX_RAW = 64255
DIRECTION_FORWARD = 1
KEY_NOT_OFF = 1
NOT_AVAILABLE_2BIT = 3
NOT_AVAILABLE_BYTE = 0xFF


def wbsd_payload(speed_m_s: float, counter_mm: int, direction: int = DIRECTION_FORWARD,
                 key_switch: int = KEY_NOT_OFF) -> bytes:
    """Bytes 1-2 speed (mm/s), 3-6 distance (mm), 7 max power time (n/a), 8 four 2-bit states, little endian."""
    speed_raw = min(SPEED_MAX_RAW, max(0, round(speed_m_s * 1000)))
    states = (direction & 3) | (key_switch & 3) << 2 | NOT_AVAILABLE_2BIT << 4 | NOT_AVAILABLE_2BIT << 6
    return struct.pack("<HIBB", speed_raw, counter_mm % DISTANCE_WRAP_MM, NOT_AVAILABLE_BYTE, states)


class VehicleTwin:
    def __init__(self, channel, speed_m_s: float = 1.5, noise_m_s: float = 0.02, period_s: float = 0.1,
                 stops=(), seed: int = 0, source_address: int = TRACTOR_ECU_ADDRESS,
                 counter_start_m: float = 0.0, interface: str = "virtual", clock=time.monotonic):
        """stops: [(at_distance_m, duration_s), ...] in driving order; the vehicle halts exactly there.
        counter_start_m: the ECU's distance counter at the start (put it near the wrap to test that)."""
        self.channel = channel
        self.period_s = period_s
        self.noise_m_s = noise_m_s
        self.arbitration_id = PRIORITY << 26 | WBSD_PGN << 8 | (source_address & 0xFF)
        self._clock = clock
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._set_speed = float(speed_m_s)
        self._distance_m = 0.0
        self._counter_offset_mm = round(counter_start_m * 1000)
        self._stops = sorted((float(a), float(d)) for a, d in stops)
        self._stopped_until: float | None = None
        self._sending = True
        self._last_t = clock()
        self.frames_sent = 0
        self.malformed_sent = 0
        self._bus = can.Bus(interface=interface, channel=channel)
        self._stop_event = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vehicle-twin", daemon=True)
        self._thread.start()

    # ---- truth ----------------------------------------------------------
    @property
    def distance_m(self) -> float:
        """True distance driven since the twin started."""
        with self._lock:
            self._integrate(self._clock())
            return self._distance_m

    @property
    def speed_m_s(self) -> float:
        """True current speed (0 while in a stop)."""
        with self._lock:
            self._integrate(self._clock())
            return self._true_speed(self._clock())

    @property
    def counter_mm(self) -> int:
        """The raw distance counter the ECU would send now."""
        with self._lock:
            self._integrate(self._clock())
            return self._counter()

    # ---- controls -------------------------------------------------------
    def set_speed(self, speed_m_s: float) -> None:
        with self._lock:
            self._integrate(self._clock())
            self._set_speed = float(speed_m_s)

    def stop_bus(self) -> None:
        """Stop broadcasting (the vehicle keeps moving): what a pulled connector looks like."""
        with self._lock:
            self._sending = False

    def resume(self) -> None:
        with self._lock:
            self._sending = True

    def reset_counter(self) -> None:
        """The ECU zeroes its distance counter (restart, or an operator reset)."""
        with self._lock:
            self._integrate(self._clock())
            self._counter_offset_mm = -round(self._distance_m * 1000)

    def inject_malformed(self, kind: str = "short") -> None:
        """Send one broken frame with the WBSD id: 'short' (DLC 5), 'empty' (DLC 0), 'long' (12-byte FD)."""
        with self._lock:
            payload = wbsd_payload(self._set_speed, self._counter())
        if kind == "short":
            msg = can.Message(arbitration_id=self.arbitration_id, is_extended_id=True, data=payload[:5])
        elif kind == "empty":
            msg = can.Message(arbitration_id=self.arbitration_id, is_extended_id=True, data=b"")
        elif kind == "long":
            msg = can.Message(arbitration_id=self.arbitration_id, is_extended_id=True, is_fd=True,
                              data=payload + b"\xde\xad\xbe\xef")
        else:
            raise ValueError(f"vehicle twin: unknown malformed kind {kind!r}")
        self._bus.send(msg)
        with self._lock:
            self.malformed_sent += 1

    def close(self) -> None:
        self._stop_event.set()
        self._thread.join(timeout=2.0)
        self._bus.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- internals ------------------------------------------------------
    def _counter(self) -> int:
        return (self._counter_offset_mm + round(self._distance_m * 1000)) % DISTANCE_WRAP_MM

    def _true_speed(self, now: float) -> float:
        if self._stopped_until is not None and now < self._stopped_until:
            return 0.0
        return self._set_speed

    def _integrate(self, now: float) -> None:
        """Advance the truth to now (caller holds the lock); a stop point is never overshot."""
        t = self._last_t
        while t < now:
            if self._stopped_until is not None:
                if now < self._stopped_until:
                    t = now
                    break
                t = max(t, self._stopped_until)
                self._stopped_until = None
                continue
            v = self._set_speed
            step = v * (now - t)
            if self._stops and v > 0 and self._distance_m + step >= self._stops[0][0]:
                at, duration = self._stops.pop(0)
                t += max(0.0, at - self._distance_m) / v
                self._distance_m = max(self._distance_m, at)
                self._stopped_until = t + duration
                continue
            self._distance_m += step
            t = now
        self._last_t = now

    def _run(self) -> None:
        next_t = self._clock()
        while not self._stop_event.is_set():
            now = self._clock()
            with self._lock:
                self._integrate(now)
                speed = self._true_speed(now)
                reported = max(0.0, speed + self._rng.gauss(0.0, self.noise_m_s)) if speed > 0 else 0.0
                payload = wbsd_payload(reported, self._counter())
                sending = self._sending
            if sending:
                try:
                    self._bus.send(can.Message(arbitration_id=self.arbitration_id, is_extended_id=True,
                                               data=payload))
                    with self._lock:
                        self.frames_sent += 1
                except can.CanError:
                    pass  # the bus is being shut down
            next_t += self.period_s
            if next_t < now:
                next_t = now + self.period_s
            self._stop_event.wait(max(0.0, next_t - self._clock()))


class FlakyBus:
    """A real python-can bus whose recv raises can.CanOperationError once told to, like a downed interface."""

    def __init__(self, bus: can.BusABC):
        self.bus = bus
        self.failing = False
        self.shut_down = False

    def fail(self) -> None:
        """recv raises from now on (a dead socket stays dead; the driver must open a new bus)."""
        self.failing = True

    def recv(self, timeout=None):
        if self.failing:
            raise can.CanOperationError("Network is down [Errno 100] (twin: interface failed)")
        return self.bus.recv(timeout=timeout)

    def send(self, msg, timeout=None):
        if self.failing:
            raise can.CanOperationError("Network is down [Errno 100] (twin: interface failed)")
        return self.bus.send(msg, timeout=timeout)

    def shutdown(self) -> None:
        self.shut_down = True
        self.bus.shutdown()


class FlakyBusFactory:
    """Stands in for can.Bus as a driver's bus_factory: each call opens a virtual bus on the channel.

    ``buses`` lists what was opened; ``refuse(n)`` makes the next n opens raise OSError (n=None: all,
    until ``refuse(0)``), as opening can0 does while the adapter is unplugged."""

    def __init__(self):
        self.buses: list[FlakyBus] = []
        self.refused = 0
        self._refuse: int | None = 0

    def refuse(self, n: int | None) -> None:
        self._refuse = n

    def __call__(self, channel, interface="virtual", **kw) -> FlakyBus:
        if self._refuse is None or self._refuse > 0:
            if self._refuse is not None:
                self._refuse -= 1
            self.refused += 1
            raise OSError(19, f"No such device (twin: {channel} not there)")
        bus = FlakyBus(can.Bus(channel=channel, interface="virtual", **kw))
        self.buses.append(bus)
        return bus

    def fail_current(self) -> None:
        """The bus opened last fails, as when the interface goes down under a running reader."""
        self.buses[-1].fail()
