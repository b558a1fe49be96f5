"""USB inventory: is every device the rig needs plugged in, and which physical unit is which.

Two cameras of the same model share VID:PID, so a device is named by its
iSerialNumber string (read with usb.util.get_string through pyusb). A wedged
device often still enumerates but stops answering control transfers; the
inventory remembers where (bus, port path, address) each serial was last seen
so ``reset(name)`` can still reach it. Uses pyusb's libusb1 backend with the
libusb bundled in ``libusb_package`` (no system libusb needed on the rig), or
any IBackend passed in, e.g. hil_sim.usb_twin.UsbTwinBackend in tests.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import usb.core
import usb.util

from .errors import DeviceError

log = logging.getLogger(__name__)

_USB_FAILURES = (usb.core.USBError, ValueError, NotImplementedError)


@dataclass(frozen=True)
class ExpectedDevice:
    name: str
    vid: int
    pid: int
    serial: str | None = None

    @property
    def vid_pid(self) -> str:
        return f"{self.vid:04x}:{self.pid:04x}"

    def describe(self) -> str:
        s = f" serial {self.serial!r}" if self.serial is not None else ""
        return f"{self.name!r} ({self.vid_pid}{s})"


@dataclass(frozen=True)
class InventoryRow:
    """One expected device as the last scan saw it; note says why it is missing or partly unreadable."""

    name: str
    vid_pid: str
    serial: str | None
    found: bool
    bus: int | None = None
    address: int | None = None
    port_path: str | None = None
    manufacturer: str | None = None
    product: str | None = None
    note: str = ""


def default_backend():
    """libusb1 with libusb_package's bundled library, else the system libusb-1.0; none -> DeviceError."""
    backend = None
    problems = []
    try:
        import libusb_package
        backend = libusb_package.get_libusb1_backend()
        if backend is None:
            problems.append("libusb_package has no usable bundled libusb")
    except Exception as e:  # ImportError, or a broken bundled library
        problems.append(f"libusb_package: {e}")
    if backend is None:
        try:
            import usb.backend.libusb1
            backend = usb.backend.libusb1.get_backend()
            if backend is None:
                problems.append("no system libusb-1.0 found")
        except Exception as e:
            problems.append(f"system libusb-1.0: {e}")
    if backend is None:
        raise DeviceError("usb inventory: no USB backend could be loaded (" + "; ".join(problems) + ")")
    return backend


def _port_path(dev) -> str | None:
    ports = getattr(dev, "port_numbers", None)
    if not ports:
        return None
    return f"{dev.bus}-" + ".".join(str(p) for p in ports)


def _location(dev) -> tuple:
    return (dev.bus, _port_path(dev), dev.address)


def read_string(dev, index: int) -> str | None:
    """String descriptor at index in the device's first language; USBError/ValueError propagate.
    Reads the language table explicitly so a timeout shows as a timeout, not as 'no langid'."""
    if not index:
        return None
    langids = usb.util.get_langids(dev)
    if not langids:
        raise ValueError("device offers no string descriptor languages")
    return usb.util.get_string(dev, index, langids[0])


class UsbInventory:
    def __init__(self, expected: list[dict], backend=None, name: str = "usb inventory"):
        """expected: [{'name': 'left camera', 'vid': 0x2bdf, 'pid': 0x0001, 'serial': 'A1'}, ...];
        serial None matches the first unclaimed device with that VID:PID."""
        self.name = name
        self.expected = [ExpectedDevice(e["name"], int(e["vid"]), int(e["pid"]), e.get("serial"))
                         for e in expected]
        names = [e.name for e in self.expected]
        if len(set(names)) != len(names):
            raise ValueError(f"{name}: device names must be unique, got {names}")
        self.backend = backend if backend is not None else default_backend()
        self._last_seen: dict[str, tuple] = {}  # serial -> (bus, port path, address)

    # ---- public ---------------------------------------------------------
    def scan(self) -> list[InventoryRow]:
        """One row per expected device, in configuration order."""
        matches, devices, errors = self._match_all()
        rows = []
        for exp in self.expected:
            dev, note = matches.get(exp.name, (None, ""))
            if dev is None:
                rows.append(InventoryRow(exp.name, exp.vid_pid, exp.serial, False,
                                         note=note or self._why_missing(exp, devices, errors)))
                continue
            manufacturer, product, problems = None, None, []
            for attr, index in (("manufacturer", dev.iManufacturer), ("product", dev.iProduct)):
                try:
                    value = read_string(dev, index)
                except _USB_FAILURES as e:
                    problems.append(f"{attr} unreadable: {e}")
                    value = None
                if attr == "manufacturer":
                    manufacturer = value
                else:
                    product = value
            rows.append(InventoryRow(exp.name, exp.vid_pid, exp.serial, True, dev.bus, dev.address,
                                     _port_path(dev), manufacturer, product,
                                     "; ".join(filter(None, [note] + problems))))
        return rows

    def missing(self) -> list[str]:
        return [row.name for row in self.scan() if not row.found]

    def find(self, name: str) -> usb.core.Device:
        """The pyusb Device for a configured name; missing -> DeviceError naming it and what is there."""
        exp = self._expected(name)
        matches, devices, errors = self._match_all()
        dev, _ = matches.get(name, (None, ""))
        if dev is None:
            raise DeviceError(f"{self.name}: {exp.describe()} not found: {self._why_missing(exp, devices, errors)}")
        return dev

    def reset(self, name: str) -> None:
        """USB port reset (usb.core.Device.reset), then check the device answers again."""
        exp = self._expected(name)
        dev = self.find(name)
        try:
            dev.reset()
        except _USB_FAILURES as e:
            raise DeviceError(f"{self.name}: {exp.describe()} at {_port_path(dev)}: reset failed: "
                              f"{self._usb_reason(e)}") from e
        finally:
            usb.util.dispose_resources(dev)
        try:
            read_string(dev, dev.iSerialNumber)
        except _USB_FAILURES as e:
            raise DeviceError(f"{self.name}: {exp.describe()} still not answering after reset: "
                              f"{self._usb_reason(e)}") from e
        finally:
            usb.util.dispose_resources(dev)
        log.info("%s: reset %s", self.name, exp.describe())

    # ---- internals ------------------------------------------------------
    def _expected(self, name: str) -> ExpectedDevice:
        for exp in self.expected:
            if exp.name == name:
                return exp
        raise DeviceError(f"{self.name}: no device named {name!r} is configured "
                          f"(configured: {[e.name for e in self.expected]})")

    def _enumerate(self) -> list:
        try:
            return list(usb.core.find(find_all=True, backend=self.backend))
        except _USB_FAILURES as e:
            raise DeviceError(f"{self.name}: USB enumeration failed: {self._usb_reason(e)}") from e

    def _match_all(self):
        """-> ({name: (device, note)}, [(device, serial or None)], {location: error}) for one enumeration."""
        wanted = {(e.vid, e.pid) for e in self.expected}
        devices, errors = [], {}
        for dev in self._enumerate():
            if (dev.idVendor, dev.idProduct) not in wanted:
                continue
            try:
                serial = read_string(dev, dev.iSerialNumber)
            except _USB_FAILURES as e:
                serial = None
                errors[_location(dev)] = self._usb_reason(e)
            finally:
                usb.util.dispose_resources(dev)
            if serial is not None:
                self._last_seen[serial] = _location(dev)
            devices.append((dev, serial))

        matches, claimed = {}, set()
        for exp in (e for e in self.expected if e.serial is not None):  # exact serials first
            for i, (dev, serial) in enumerate(devices):
                if i not in claimed and (dev.idVendor, dev.idProduct) == (exp.vid, exp.pid) and serial == exp.serial:
                    matches[exp.name] = (dev, "")
                    claimed.add(i)
                    break
            else:  # serial unreadable now, but a device answers at the place we last saw this serial
                for i, (dev, serial) in enumerate(devices):
                    loc = _location(dev)
                    if (i not in claimed and serial is None and loc in errors
                            and self._last_seen.get(exp.serial) == loc):
                        note = (f"not answering ({errors[loc]}); identified by its "
                                f"earlier position {loc[1]} address {loc[2]}")
                        matches[exp.name] = (dev, note)
                        claimed.add(i)
                        break
        for exp in (e for e in self.expected if e.serial is None):
            for i, (dev, serial) in enumerate(devices):
                if i not in claimed and (dev.idVendor, dev.idProduct) == (exp.vid, exp.pid):
                    matches[exp.name] = (dev, "")
                    claimed.add(i)
                    break
        return matches, devices, errors

    @staticmethod
    def _why_missing(exp: ExpectedDevice, devices, errors) -> str:
        same = [(d, s) for d, s in devices if (d.idVendor, d.idProduct) == (exp.vid, exp.pid)]
        if not same:
            return f"no {exp.vid_pid} device on USB (unplugged, unpowered, or a different model)"
        parts = []
        for d, s in same:
            loc = _location(d)
            parts.append(f"serial {s!r} at {loc[1]}" if s is not None
                         else f"unreadable serial at {loc[1]} ({errors.get(loc, 'unknown error')})")
        return f"{len(same)} {exp.vid_pid} device(s) present, none is this one: " + ", ".join(parts)

    @staticmethod
    def _usb_reason(e: Exception) -> str:
        code = getattr(e, "errno", None)
        hints = {19: "device gone (ENODEV): unplugged or re-enumerated", 110: "timed out (ETIMEDOUT): device hung",
                 13: "permission denied (EACCES): udev rule missing?"}
        return f"{e} [{hints[code]}]" if code in hints else str(e)
