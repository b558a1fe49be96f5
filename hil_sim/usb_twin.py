"""A pyusb backend serving simulated USB devices, so usb.core.find() and usb.util.get_string run their own code.

The rig's USB inventory (cameras, relay boards, the trigger controller) is
tested without a USB host: ``UsbTwinBackend`` implements usb.backend.IBackend
the way pyusb's libusb1 backend does (descriptor objects, open handles, control
transfers answering GET_DESCRIPTOR, reset), and fails the way libusb fails:
an unplugged device raises USBError errno 19 (ENODEV, LIBUSB_ERROR_NO_DEVICE),
a hung one USBTimeoutError errno 110 (LIBUSB_ERROR_TIMEOUT) until it is reset.
"""

from __future__ import annotations

import errno
import struct
import threading
from dataclasses import dataclass, field

import usb.backend
import usb.core
import usb.util

LIBUSB_ERROR_NO_DEVICE = -4
LIBUSB_ERROR_TIMEOUT = -7
LIBUSB_ERROR_PIPE = -9
LANGID_EN_US = 0x0409
GET_DESCRIPTOR = 0x06
STRING_INDEX = {"manufacturer": 1, "product": 2, "serial": 3}


@dataclass
class UsbTwinDevice:
    """One simulated device: identity as the descriptors report it, plus its fault state."""

    vid: int
    pid: int
    serial: str | None = None
    manufacturer: str | None = None
    product: str | None = None
    bus: int = 1
    address: int = 1
    port_numbers: tuple[int, ...] = (1,)
    speed: int = usb.util.SPEED_HIGH
    bcd_device: int = 0x0100
    present: bool = field(default=True, compare=False)
    hung: bool = field(default=False, compare=False)
    resets: int = field(default=0, compare=False)
    open_handles: int = field(default=0, compare=False)

    def strings(self) -> dict[int, str]:
        values = {"manufacturer": self.manufacturer, "product": self.product, "serial": self.serial}
        return {STRING_INDEX[k]: v for k, v in values.items() if v is not None}


class _Descriptor:
    """Plain attribute bag: pyusb copies the fields it knows by name."""

    def __init__(self, **fields):
        self.__dict__.update(fields)


class _Handle:
    def __init__(self, device: UsbTwinDevice):
        self.device = device


def _no_device(dev: UsbTwinDevice) -> usb.core.USBError:
    return usb.core.USBError(f"No such device (it may have been disconnected): {dev.vid:04x}:{dev.pid:04x}",
                             LIBUSB_ERROR_NO_DEVICE, errno.ENODEV)


def _timeout() -> usb.core.USBTimeoutError:
    return usb.core.USBTimeoutError("Operation timed out", LIBUSB_ERROR_TIMEOUT, errno.ETIMEDOUT)


def _stall() -> usb.core.USBError:
    return usb.core.USBError("Pipe error", LIBUSB_ERROR_PIPE, errno.EPIPE)


class UsbTwinBackend(usb.backend.IBackend):
    def __init__(self, devices=()):
        super().__init__()
        self.devices: list[UsbTwinDevice] = list(devices)
        self._lock = threading.Lock()

    # ---- fault injection ------------------------------------------------
    def device(self, serial: str) -> UsbTwinDevice:
        for d in self.devices:
            if d.serial == serial:
                return d
        raise KeyError(f"usb twin: no device with serial {serial!r}")

    def unplug(self, serial: str) -> None:
        """The device leaves enumeration; existing handles get ENODEV like libusb's."""
        with self._lock:
            self.device(serial).present = False

    def plug(self, serial: str) -> None:
        with self._lock:
            d = self.device(serial)
            d.present, d.hung = True, False

    def hang(self, serial: str) -> None:
        """Control transfers time out until the device is reset (firmware wedged, bus still sees it)."""
        with self._lock:
            self.device(serial).hung = True

    # ---- IBackend: enumeration and descriptors --------------------------
    def enumerate_devices(self):
        with self._lock:
            present = [d for d in self.devices if d.present]
        return iter(present)

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev: UsbTwinDevice):
        strings = dev.strings()
        return _Descriptor(
            bLength=18, bDescriptorType=usb.util.DESC_TYPE_DEVICE, bcdUSB=0x0200,
            bDeviceClass=0, bDeviceSubClass=0, bDeviceProtocol=0, bMaxPacketSize0=64,
            idVendor=dev.vid, idProduct=dev.pid, bcdDevice=dev.bcd_device,
            iManufacturer=STRING_INDEX["manufacturer"] if STRING_INDEX["manufacturer"] in strings else 0,
            iProduct=STRING_INDEX["product"] if STRING_INDEX["product"] in strings else 0,
            iSerialNumber=STRING_INDEX["serial"] if STRING_INDEX["serial"] in strings else 0,
            bNumConfigurations=1, bus=dev.bus, address=dev.address,
            port_number=dev.port_numbers[-1] if dev.port_numbers else None,
            port_numbers=tuple(dev.port_numbers), speed=dev.speed)

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(f"usb twin: configuration index {config} (the twin has one)")
        return _Descriptor(bLength=9, bDescriptorType=usb.util.DESC_TYPE_CONFIG, wTotalLength=9 + 9 + 7,
                           bNumInterfaces=1, bConfigurationValue=1, iConfiguration=0,
                           bmAttributes=0x80, bMaxPower=50, extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError(f"usb twin: interface {intf} alt {alt} config {config} (the twin has 0/0/0)")
        return _Descriptor(bLength=9, bDescriptorType=usb.util.DESC_TYPE_INTERFACE, bInterfaceNumber=0,
                           bAlternateSetting=0, bNumEndpoints=1, bInterfaceClass=0xFF,
                           bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0, extra_descriptors=[])

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if (ep, intf, alt, config) != (0, 0, 0, 0):
            raise IndexError(f"usb twin: endpoint {ep} (the twin has one bulk IN endpoint)")
        return _Descriptor(bLength=7, bDescriptorType=usb.util.DESC_TYPE_ENDPOINT, bEndpointAddress=0x81,
                           bmAttributes=usb.util.ENDPOINT_TYPE_BULK, wMaxPacketSize=512, bInterval=0,
                           bRefresh=0, bSynchAddress=0, extra_descriptors=[])

    # ---- IBackend: handles and transfers --------------------------------
    def open_device(self, dev: UsbTwinDevice):
        with self._lock:
            if not dev.present:
                raise _no_device(dev)
            dev.open_handles += 1
        return _Handle(dev)

    def close_device(self, dev_handle: _Handle):
        with self._lock:
            dev_handle.device.open_handles = max(0, dev_handle.device.open_handles - 1)

    def get_configuration(self, dev_handle):
        self._usable(dev_handle.device)
        return 1

    def set_configuration(self, dev_handle, config_value):
        self._usable(dev_handle.device)

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        self._usable(dev_handle.device)

    def claim_interface(self, dev_handle, intf):
        self._present(dev_handle.device)

    def release_interface(self, dev_handle, intf):
        pass

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def detach_kernel_driver(self, dev_handle, intf):
        pass

    def attach_kernel_driver(self, dev_handle, intf):
        pass

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        dev = dev_handle.device
        self._usable(dev)
        is_in = bmRequestType & usb.util.CTRL_IN
        if not (is_in and bRequest == GET_DESCRIPTOR and bmRequestType & 0x60 == usb.util.CTRL_TYPE_STANDARD):
            raise _stall()  # the twin answers descriptor reads only
        desc_type, index = wValue >> 8, wValue & 0xFF
        if desc_type == usb.util.DESC_TYPE_STRING:
            reply = self._string_descriptor(dev, index, wIndex)
        elif desc_type == usb.util.DESC_TYPE_DEVICE:
            reply = self._device_descriptor_bytes(dev)
        else:
            raise _stall()
        n = min(len(reply), len(data) * data.itemsize)
        for i in range(n):
            data[i] = reply[i]
        return n

    def reset_device(self, dev_handle):
        dev = dev_handle.device
        with self._lock:
            if not dev.present:
                raise _no_device(dev)
            dev.hung = False
            dev.resets += 1

    # ---- internals ------------------------------------------------------
    def _present(self, dev: UsbTwinDevice) -> None:
        if not dev.present:
            raise _no_device(dev)

    def _usable(self, dev: UsbTwinDevice) -> None:
        self._present(dev)
        if dev.hung:
            raise _timeout()

    @staticmethod
    def _string_descriptor(dev: UsbTwinDevice, index: int, langid: int) -> bytes:
        if index == 0:
            return bytes([4, usb.util.DESC_TYPE_STRING]) + struct.pack("<H", LANGID_EN_US)
        strings = dev.strings()
        if langid != LANGID_EN_US or index not in strings:
            raise _stall()
        body = strings[index].encode("utf-16-le")[:252]
        return bytes([2 + len(body), usb.util.DESC_TYPE_STRING]) + body

    def _device_descriptor_bytes(self, dev: UsbTwinDevice) -> bytes:
        d = self.get_device_descriptor(dev)
        return struct.pack("<BBHBBBBHHHBBBB", d.bLength, d.bDescriptorType, d.bcdUSB, d.bDeviceClass,
                           d.bDeviceSubClass, d.bDeviceProtocol, d.bMaxPacketSize0, d.idVendor, d.idProduct,
                           d.bcdDevice, d.iManufacturer, d.iProduct, d.iSerialNumber, d.bNumConfigurations)
