"""Simulated V-USB HID relay board ("USBRelayN", VID 0x16c0, PID 0x05df) with the calls of hid.device.

The twin parses the feature-report bytes the way the board's firmware does
(report id 0; 0xFF/0xFD + relay number; 0xFE/0xFC all on/off) and answers
get_feature_report(0, n) as hidapi returns it: report id first, then the
5-byte ASCII serial, two unused bytes and the on-bitmask. It knows nothing of
the driver. Several twins sit on a TwinBus, whose ``enumerate`` and
``device`` stand in for ``hid.enumerate`` and ``hid.device``.

Faults: ``unplug()`` (calls fail as hidapi's do: OSError, or -1 from
send_feature_report), ``replug()`` (back in enumeration, powered up with every
relay off, handles opened before stay dead), ``stick(channel)`` (a welded relay
that ignores commands), ``corrupt_next_read(count)`` (garbled state reports).
"""

from __future__ import annotations

VENDOR_ID = 0x16C0
PRODUCT_ID = 0x05DF


class HidRelayTwin:
    """One board. Inspect ``state`` (bitmask, bit 0 = relay 1) and ``sent`` (reports received)."""

    def __init__(self, serial: str = "PHNR1", channels: int = 4, path: bytes | None = None):
        if not 1 <= channels <= 8:
            raise ValueError(f"HID relay boards have 1..8 channels, not {channels}")
        if len(serial) != 5 or not serial.isascii():
            raise ValueError(f"the board serial is 5 ASCII characters, not {serial!r}")
        self.serial = serial
        self.channels = channels
        self.path = path or f"twin-hidrelay:{serial}".encode()
        self.state = 0
        self.sent: list[bytes] = []
        self.is_open = False
        self.unplugged = False
        self._stuck: set[int] = set()
        self._corrupt = 0

    # ---- faults ---------------------------------------------------------
    def unplug(self) -> None:
        self.unplugged = True

    def stick(self, channel: int) -> None:
        self._stuck.add(channel)

    def replug(self, path: bytes | None = None) -> None:
        """Plugged in again: enumerated (at ``path`` if given: hidraw numbers change), relays off
        as after power-up. Handles from before stay closed, as a removed device's fd does."""
        self.unplugged = False
        self.is_open = False
        self.state = 0
        self._corrupt = 0
        if path is not None:
            self.path = path

    def corrupt_next_read(self, count: int = 1) -> None:
        """The next `count` state reports come back garbled."""
        self._corrupt = count

    # ---- hid.device calls -----------------------------------------------
    def open(self, vendor_id: int = 0, product_id: int = 0, serial_number: str | None = None) -> None:
        self._alive()
        # The boards have no USB serial string, so opening by one fails as on the real hardware.
        if (vendor_id, product_id) != (VENDOR_ID, PRODUCT_ID) or serial_number:
            raise OSError("open failed")
        self.is_open = True

    def open_path(self, path: bytes) -> None:
        self._alive()
        if path != self.path:
            raise OSError("open failed")
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def get_product_string(self) -> str:
        self._ready()
        return f"USBRelay{self.channels}"

    def get_manufacturer_string(self) -> str:
        self._ready()
        return "www.dcttech.com"

    def get_serial_number_string(self) -> str:
        self._ready()
        return ""

    def send_feature_report(self, data) -> int:
        """Firmware side of SET_REPORT: hidapi strips report id 0 and sends the 8 data bytes."""
        if not self.is_open:
            raise ValueError("not open")
        data = bytes(data)
        if self.unplugged or not data or data[0] != 0:
            return -1  # cython-hidapi returns hidapi's -1 rather than raising
        self.sent.append(data)
        payload = data[1:] + bytes(2)
        cmd, relay = payload[0], payload[1]
        if cmd in (0xFF, 0xFD) and 1 <= relay <= self.channels:
            self._switch(1 << (relay - 1), cmd == 0xFF)
        elif cmd in (0xFE, 0xFC):
            self._switch((1 << self.channels) - 1, cmd == 0xFE)
        return len(data)

    def get_feature_report(self, report_id: int, length: int) -> list[int]:
        self._ready()
        if report_id != 0:
            raise OSError("read error")
        data = list(self.serial.encode("ascii")) + [0, 0, self.state]
        if self._corrupt:
            self._corrupt -= 1
            data = [0xFF, 0x13, 0x00, 0x7F, 0xA5, 0x00, 0x00, 0xFF]
        return ([0] + data)[:length]

    # ---- internals ------------------------------------------------------
    def _switch(self, bits: int, on: bool) -> None:
        for ch in self._stuck:
            bits &= ~(1 << (ch - 1))
        self.state = self.state | bits if on else self.state & ~bits

    def _alive(self) -> None:
        if self.unplugged:
            raise OSError("open failed")

    def _ready(self) -> None:
        if not self.is_open:
            raise ValueError("not open")
        if self.unplugged:
            raise OSError("read error")


class TwinBus:
    """The USB bus the twins are plugged into: ``enumerate`` like hid.enumerate, ``device`` like hid.device."""

    def __init__(self, twins=()):
        self.twins: list[HidRelayTwin] = list(twins)

    def add(self, twin: HidRelayTwin) -> HidRelayTwin:
        self.twins.append(twin)
        return twin

    def enumerate(self, vendor_id: int = 0, product_id: int = 0) -> list[dict]:
        return [{"path": t.path, "vendor_id": VENDOR_ID, "product_id": PRODUCT_ID, "serial_number": "",
                 "release_number": 0x0100, "manufacturer_string": "www.dcttech.com",
                 "product_string": f"USBRelay{t.channels}", "usage_page": 0xFF00, "usage": 1,
                 "interface_number": 0}
                for t in self.twins
                if not t.unplugged and vendor_id in (0, VENDOR_ID) and product_id in (0, PRODUCT_ID)]

    def device(self) -> "_BusHandle":
        return _BusHandle(self)


class _BusHandle:
    """What hid.device() returns: unbound until open/open_path picks a twin, then forwards to it."""

    def __init__(self, bus: TwinBus):
        self._bus = bus
        self._twin: HidRelayTwin | None = None

    def open_path(self, path: bytes) -> None:
        for t in self._bus.twins:
            if t.path == path:
                t.open_path(path)
                self._twin = t
                return
        raise OSError("open failed")

    def open(self, vendor_id: int = 0, product_id: int = 0, serial_number: str | None = None) -> None:
        for t in self._bus.twins:
            if not t.unplugged:
                t.open(vendor_id, product_id, serial_number)
                self._twin = t
                return
        raise OSError("open failed")

    def close(self) -> None:
        if self._twin is not None:
            self._twin.close()
        self._twin = None

    def __getattr__(self, attr):
        if self._twin is None:
            raise ValueError("not open")
        return getattr(self._twin, attr)
