"""Driver for the common V-USB HID relay boards ("USBRelay1/2/4/8", VID 0x16c0, PID 0x05df).

The boards switch the projectors, LED supply and strobe power. They are
driverless HID devices controlled by feature reports only; the byte layout
below is the one the open-source tools use:

- darrylb123/usbrelay, libusbrelay.c (``operate_relay``): a 9-byte buffer,
  report id 0, then 0xFF (on) / 0xFD (off) and the relay number 1..8, zero
  padded; the relay count is the number after "USBRelay" in the product string.
- JPEWdev/pyhid-usb-relay, controller.py: 0xFE / 0xFC switch all relays on /
  off; the 8-byte feature report 0 holds the board serial in bytes 0..4
  (ASCII) and the bitmask of relays that are on in byte 7 (bit 0 = relay 1).
- hidapi (hid_get_feature_report, cython-hidapi ``get_feature_report``): the
  returned list starts with the report id, so ``get_feature_report(0, 9)`` is
  ``[0, s0, s1, s2, s3, s4, x, x, mask]``; we strip that first byte.

The boards report no USB serial number (all read back the same), so a board
is found by the serial inside its feature report. Every switch is read back:
a welded contact or a brown-out shows up as an error, not as a dark projector.

Faults: an unplugged board is LinkClosed naming it; ``reconnect()`` finds it
again (by its serial: the hidraw path can change on re-plug) with exponential
backoff and switches back on the relays it had set, because a board powers up
with every relay off. A garbled state report during a switch's read-back is
counted in ``counters["corrupt_reads"]`` and read again (USB noise on these
boards is transient; the switch itself was already sent).
"""

from __future__ import annotations

import logging
import re
import threading
import time

import hid

from .base import Driver
from .errors import DeviceError, DeviceUnavailable, LinkClosed

log = logging.getLogger(__name__)

VENDOR_ID = 0x16C0
PRODUCT_ID = 0x05DF
CMD_ON = 0xFF
CMD_OFF = 0xFD
CMD_ALL_ON = 0xFE
CMD_ALL_OFF = 0xFC
REPORT_ID = 0
REPORT_LEN = 9  # report id + 8 data bytes
SERIAL_LEN = 5
MASK_INDEX = 7  # in the data bytes, after the report id
MAX_CHANNELS = 8
READBACK_RETRIES = 2  # extra state reads after a corrupt one before a switch counts as failed

_PRODUCT_RE = re.compile(r"USBRelay(\d+)")


class RelayNameError(DeviceError, ValueError):
    """An unknown relay name or a channel the board does not have (a configuration mistake)."""


def command_report(cmd: int, channel: int = 0) -> bytes:
    """The 9 bytes for one command: report id 0, command, relay number, zero padding."""
    return bytes([REPORT_ID, cmd, channel]) + bytes(REPORT_LEN - 3)


def parse_state_report(raw, who: str = "HID relay board", channels: int = MAX_CHANNELS) -> tuple[str, int]:
    """hidapi's get_feature_report(0, 9) list -> (board serial, on-bitmask). A garbled read is a DeviceError."""
    raw = list(raw)
    if len(raw) != REPORT_LEN:
        raise DeviceError(f"{who}: state report has {len(raw)} bytes, expected {REPORT_LEN}: {raw!r}")
    if any(not isinstance(b, int) or not 0 <= b <= 255 for b in raw):
        raise DeviceError(f"{who}: state report holds non-byte values: {raw!r}")
    if raw[0] != REPORT_ID:
        raise DeviceError(f"{who}: state report has report id {raw[0]}, expected {REPORT_ID}: {bytes(raw).hex(' ')}")
    data = raw[1:]
    serial_bytes = bytes(data[:SERIAL_LEN]).rstrip(b"\x00")
    if not serial_bytes or any(not 0x20 < b < 0x7F for b in serial_bytes):
        raise DeviceError(f"{who}: state report has no readable serial: {bytes(raw).hex(' ')}")
    mask = data[MASK_INDEX]
    if mask >> channels:
        raise DeviceError(f"{who}: state report has relays beyond the board's {channels} on "
                          f"(mask 0x{mask:02x}): {bytes(raw).hex(' ')}")
    return serial_bytes.decode("ascii"), mask


def channels_from_product(product: str | None, who: str) -> int:
    """'USBRelay2' -> 2; anything else is not a board this driver knows."""
    m = _PRODUCT_RE.fullmatch((product or "").strip())
    if not m or not 1 <= int(m.group(1)) <= MAX_CHANNELS:
        raise DeviceError(f"{who}: product string {product!r} is not USBRelay1..USBRelay{MAX_CHANNELS}")
    return int(m.group(1))


class HidRelay(Driver):
    """One relay board, opened by its serial (as printed by usbrelay) or its hidraw path."""

    def __init__(self, serial: str | None = None, path: bytes | str | None = None,
                 names: dict[str, int] | None = None, device_factory=hid.device,
                 enumerate_fn=hid.enumerate, name: str = "relay board", clock=time.monotonic,
                 sleep=time.sleep):
        """names maps configured relay names to channels 1..N. With neither serial nor path,
        the single board present is opened. device_factory / enumerate_fn let tests use twins;
        clock / sleep are what reconnect() waits with."""
        super().__init__(name, clock=clock, sleep=sleep)
        self._factory = device_factory
        self._enumerate = enumerate_fn
        self._lock = threading.RLock()
        self._dev = None
        self._wanted: dict[int, bool] = {}  # what set()/all_off() last asked per channel, replayed by reconnect()
        self.corrupt_reads = 0
        self.path = path.encode() if isinstance(path, str) else path
        self.serial: str | None = serial
        self.channels = 0
        if path is not None:
            self._dev, self.channels, found = self._probe(self.path)
            if serial is not None and found != serial:
                self.close()
                raise DeviceError(f"{self._who()}: board at {self.path!r} has serial {found!r}, "
                                  f"configured {serial!r}")
            self.serial = found
        else:
            self._open_by_serial(serial)
        try:
            self.names = self._check_names(names or {})
        except BaseException:
            self.close()
            raise

    # ---- lifecycle ------------------------------------------------------
    def close(self) -> None:
        if self._dev is not None:
            try:
                self._dev.close()
            except Exception:
                pass
        self._dev = None

    def open(self) -> HidRelay:
        """The board is opened by the constructor; open() finds it again after close()."""
        if self._dev is None:
            self._reconnect_attempt()
        return self

    def _link_open(self) -> bool:
        return self._dev is not None

    def _link_counters(self) -> dict[str, int]:
        return {"corrupt_reads": self.corrupt_reads}

    def _reconnect_attempt(self) -> None:
        """Find the board again, then switch its relays back to what was last set: a re-plugged board
        powers up with every relay off, so acquisition could not resume without the restore. A board
        that comes back with another channel count fails at once. The lock is held per attempt, not
        across the backoff sleeps."""
        with self._lock:
            self._reopen()
            self._link_error = None  # the restore's own set() calls need the link
            try:
                self._restore_relays()
            except BaseException:
                self.close()
                raise

    # ---- relays ---------------------------------------------------------
    def set(self, relay: str | int, on: bool) -> None:
        """Switch one relay and read it back; a relay that did not follow is a DeviceError."""
        ch = self._channel(relay)
        with self._lock:
            if not on:  # remembered even if this fails: reconnect() must not switch on what was meant off
                self._wanted[ch] = False
            self._send(command_report(CMD_ON if on else CMD_OFF, ch))
            mask = self._read_mask(retries=READBACK_RETRIES)
            if bool(mask >> (ch - 1) & 1) != bool(on):
                raise DeviceError(f"{self._who()}: relay {self._label(ch)} did not switch "
                                  f"{'on' if on else 'off'} (board reports it {'on' if not on else 'off'})")
            self._wanted[ch] = bool(on)  # on only once confirmed: a failed set() is not replayed

    def get(self, relay: str | int) -> bool:
        ch = self._channel(relay)
        return bool(self._read_mask() >> (ch - 1) & 1)

    def states(self) -> dict[str, bool]:
        """Every channel, keyed by its configured name (unnamed channels by their number as text)."""
        mask = self._read_mask()
        by_channel = {ch: nm for nm, ch in self.names.items()}
        return {by_channel.get(ch, str(ch)): bool(mask >> (ch - 1) & 1) for ch in range(1, self.channels + 1)}

    def all_off(self) -> None:
        """The safe state (0xFC), read back: any relay still on is named in the error."""
        with self._lock:
            self._wanted = {ch: False for ch in range(1, self.channels + 1)}
            self._send(command_report(CMD_ALL_OFF))
            mask = self._read_mask(retries=READBACK_RETRIES)
        if mask:
            still = [self._label(ch) for ch in range(1, self.channels + 1) if mask >> (ch - 1) & 1]
            raise DeviceError(f"{self._who()}: all-off did not take, still on: {', '.join(still)}")

    # ---- internals ------------------------------------------------------
    def _who(self) -> str:
        where = f" at {self.path.decode(errors='replace')}" if self.path else ""
        return f"{self.name} {self.serial or '(no serial)'}{where}"

    def _label(self, ch: int) -> str:
        named = [nm for nm, c in self.names.items() if c == ch]
        return f"{named[0]!r} (channel {ch})" if named else f"channel {ch}"

    def _check_names(self, names: dict[str, int]) -> dict[str, int]:
        seen: dict[int, str] = {}
        for nm, ch in names.items():
            if isinstance(ch, bool) or not isinstance(ch, int) or not 1 <= ch <= self.channels:
                raise RelayNameError(f"{self._who()}: relay {nm!r} is configured on channel {ch!r}, "
                                     f"but the board has channels 1..{self.channels}")
            if ch in seen:
                raise RelayNameError(f"{self._who()}: relays {seen[ch]!r} and {nm!r} are both on channel {ch}")
            seen[ch] = nm
        return dict(names)

    def _channel(self, relay: str | int) -> int:
        if isinstance(relay, str) and relay in self.names:
            return self.names[relay]
        if isinstance(relay, str) and relay.isdigit():
            relay = int(relay)
        if isinstance(relay, int) and not isinstance(relay, bool):
            if 1 <= relay <= self.channels:
                return relay
            raise RelayNameError(f"{self._who()}: no channel {relay}; the board has channels 1..{self.channels}")
        known = ", ".join(sorted(self.names)) or "none configured"
        raise RelayNameError(f"{self._who()}: unknown relay {relay!r} (known: {known})")

    def _probe(self, path: bytes):
        """Open one board by path -> (device, channels, serial read from its feature report)."""
        who = f"{self.name} at {path!r}"
        dev = self._factory()
        try:
            dev.open_path(path)
        except (OSError, ValueError) as e:
            raise DeviceError(f"{who}: cannot open: {e}") from e
        try:
            channels = channels_from_product(dev.get_product_string(), who)
            serial, _ = parse_state_report(self._feature(dev, who), who, channels)
        except BaseException:
            try:
                dev.close()
            except Exception:
                pass
            raise
        return dev, channels, serial

    def _open_by_serial(self, serial: str | None) -> None:
        boards = self._enumerate(VENDOR_ID, PRODUCT_ID)
        seen, failed = [], []
        for info in boards:
            path = info["path"]
            try:
                dev, channels, found = self._probe(path)
            except DeviceError as e:
                failed.append(str(e))
                continue
            if serial is None and len(boards) > 1:
                dev.close()
                seen.append(found)
                continue
            if serial is None or found == serial:
                self._dev, self.channels, self.serial, self.path = dev, channels, found, path
                return
            dev.close()
            seen.append(found)
        detail = f"boards seen: {', '.join(seen) or 'none'}"
        if failed:
            detail += "; could not read: " + "; ".join(failed)
        if serial is None and len(boards) > 1:
            raise DeviceError(f"{self.name}: {len(boards)} HID relay boards present, configure which "
                              f"serial to use ({detail})")
        want = f" with serial {serial!r}" if serial else ""
        raise DeviceError(f"{self.name}: no HID relay board{want} "
                          f"(VID 0x{VENDOR_ID:04x} PID 0x{PRODUCT_ID:04x}); {detail}")

    def _reopen(self) -> None:
        """Open the board with the serial seen at first open: at its last path if it is still there,
        else wherever enumeration finds it. Not there (yet) is DeviceUnavailable, which reconnect retries."""
        if self.path is not None:
            try:
                dev, channels, found = self._probe(self.path)
            except DeviceError:
                pass  # gone from that path, or re-enumerated elsewhere
            else:
                if found == self.serial:
                    self._dev = dev
                    self._check_channels(channels)
                    return
                dev.close()  # another board took the path
        before = self.channels
        try:
            self._open_by_serial(self.serial)
        except DeviceError as e:
            raise DeviceUnavailable(str(e)) from e
        found_channels, self.channels = self.channels, before
        self._check_channels(found_channels)

    def _check_channels(self, channels: int) -> None:
        """The configured names refer to the channel count seen at first open; another count is another board."""
        if channels != self.channels:
            self.close()
            raise DeviceError(f"{self._who()}: came back as USBRelay{channels}, was USBRelay{self.channels}")

    def _restore_relays(self) -> None:
        """Switch every channel whose state differs from the last one set (each read back)."""
        if not self._wanted:
            return
        mask = self._read_mask(retries=READBACK_RETRIES)
        for ch, on in sorted(self._wanted.items()):
            if bool(mask >> (ch - 1) & 1) != on:
                self.set(ch, on)

    def _feature(self, dev, who: str) -> list[int]:
        try:
            return dev.get_feature_report(REPORT_ID, REPORT_LEN)
        except (OSError, ValueError) as e:  # OSError: unplugged; ValueError: hidapi's 'not open'
            raise LinkClosed(f"{who}: link lost reading the state report: {e}") from e

    def _read_mask(self, retries: int = 0) -> int:
        """The on-bitmask. A garbled report is counted and, up to `retries` times, read again."""
        with self._lock:
            self._check_link()
            attempts = 0
            while True:
                attempts += 1
                try:
                    raw = self._feature(self._dev, self._who())
                except LinkClosed as e:
                    self._lost(e)
                    raise
                try:
                    serial, mask = parse_state_report(raw, self._who(), self.channels)
                    if serial != self.serial:
                        raise DeviceError(f"{self._who()}: state report names board {serial!r}; "
                                          f"garbled read or wrong board")
                    return mask
                except DeviceError as e:
                    self.corrupt_reads += 1
                    if attempts > retries:
                        raise
                    log.warning("%s: corrupt state report, reading again", e)

    def _check_link(self) -> None:
        if self._link_error is not None:
            raise LinkClosed(f"{self._link_error}; reconnect() when it is back")
        if self._dev is None:
            raise LinkClosed(f"{self._who()}: not open")

    def _lost(self, e: LinkClosed) -> LinkClosed:
        """Remember the first sign the board is gone, so later calls say so at once."""
        if self._link_lost(str(e)):
            log.error("%s", e)
        return e

    def _send(self, report: bytes) -> None:
        self._check_link()
        try:
            n = self._dev.send_feature_report(report)
        except (OSError, ValueError) as e:
            raise self._lost(LinkClosed(f"{self._who()}: link lost sending {report.hex(' ')}: {e}")) from e
        if n is not None and n < 0:  # cython-hidapi returns -1 here instead of raising
            raise self._lost(LinkClosed(f"{self._who()}: sending {report.hex(' ')} failed (unplugged?)"))
