"""USB inventory through pyusb's own find()/get_string() on the twin backend."""

import errno

import pytest
import usb.core
import usb.util

from device.drivers import usb_inventory
from device.drivers.errors import DeviceError
from device.drivers.usb_inventory import UsbInventory
from hil_sim.usb_twin import UsbTwinBackend, UsbTwinDevice

CAM_VID, CAM_PID = 0x2BDF, 0x0001
RELAY_VID, RELAY_PID = 0x16C0, 0x05DF


def rig_devices():
    return [
        UsbTwinDevice(CAM_VID, CAM_PID, "CAM-L-0042", "Hikrobot", "MV-CA050", bus=1, address=4, port_numbers=(2, 1)),
        UsbTwinDevice(CAM_VID, CAM_PID, "CAM-R-0043", "Hikrobot", "MV-CA050", bus=1, address=5, port_numbers=(2, 2)),
        UsbTwinDevice(RELAY_VID, RELAY_PID, None, "www.dcttech.com", "USBRelay2", bus=2, address=3, port_numbers=(1,)),
        UsbTwinDevice(0x1D6B, 0x0002, None, "Linux Foundation", "2.0 root hub", bus=1, address=1, port_numbers=()),
    ]


EXPECTED = [
    {"name": "left camera", "vid": CAM_VID, "pid": CAM_PID, "serial": "CAM-L-0042"},
    {"name": "right camera", "vid": CAM_VID, "pid": CAM_PID, "serial": "CAM-R-0043"},
    {"name": "relay board", "vid": RELAY_VID, "pid": RELAY_PID},
]


@pytest.fixture
def twin():
    return UsbTwinBackend(rig_devices())


@pytest.fixture
def inventory(twin):
    return UsbInventory(EXPECTED, backend=twin)


# ---- the twin as pyusb sees it --------------------------------------------
def test_pyusb_find_and_get_string_work_on_the_twin(twin):
    cams = list(usb.core.find(find_all=True, backend=twin, idVendor=CAM_VID, idProduct=CAM_PID))
    assert [usb.util.get_string(d, d.iSerialNumber) for d in cams] == ["CAM-L-0042", "CAM-R-0043"]
    assert cams[0].manufacturer == "Hikrobot" and cams[0].product == "MV-CA050"
    assert cams[1].bus == 1 and cams[1].address == 5 and cams[1].port_numbers == (2, 2)
    relay = usb.core.find(backend=twin, idVendor=RELAY_VID)
    assert relay.iSerialNumber == 0 and usb.util.get_string(relay, relay.iSerialNumber) is None
    cfg = cams[0].get_active_configuration()
    assert cfg.bConfigurationValue == 1 and cfg[(0, 0)][0].bEndpointAddress == 0x81


def test_twin_faults_look_like_libusb(twin):
    cam = usb.core.find(backend=twin, idVendor=CAM_VID)
    twin.hang("CAM-L-0042")
    with pytest.raises(usb.core.USBTimeoutError) as hung:
        usb.util.get_langids(cam)
    assert hung.value.errno == errno.ETIMEDOUT
    twin.unplug("CAM-L-0042")
    with pytest.raises(usb.core.USBError) as gone:
        cam.reset()
    assert gone.value.errno == errno.ENODEV
    assert [d.serial_number for d in usb.core.find(find_all=True, backend=twin, idVendor=CAM_VID)] == ["CAM-R-0043"]


# ---- inventory -------------------------------------------------------------
def test_scan_finds_every_configured_device(inventory):
    rows = {r.name: r for r in inventory.scan()}
    assert all(r.found for r in rows.values())
    left = rows["left camera"]
    assert (left.vid_pid, left.serial, left.bus, left.address, left.port_path) == \
        ("2bdf:0001", "CAM-L-0042", 1, 4, "1-2.1")
    assert (left.manufacturer, left.product) == ("Hikrobot", "MV-CA050")
    assert rows["relay board"].product == "USBRelay2"
    assert inventory.missing() == []


def test_same_vid_pid_told_apart_by_serial(twin):
    inv = UsbInventory(list(reversed(EXPECTED)), backend=twin)
    assert inv.find("right camera").address == 5
    assert inv.find("left camera").address == 4


def test_missing_device_is_reported(twin):
    inv = UsbInventory(EXPECTED + [{"name": "trigger controller", "vid": 0x2E8A, "pid": 0x000A, "serial": "T1"}],
                       backend=twin)
    assert inv.missing() == ["trigger controller"]
    row = next(r for r in inv.scan() if r.name == "trigger controller")
    assert not row.found and "no 2e8a:000a device" in row.note
    with pytest.raises(DeviceError, match="'trigger controller'.*not found"):
        inv.find("trigger controller")


def test_wrong_serial_lists_what_is_there(twin):
    inv = UsbInventory([{"name": "left camera", "vid": CAM_VID, "pid": CAM_PID, "serial": "CAM-L-9999"}],
                       backend=twin)
    with pytest.raises(DeviceError, match="CAM-L-9999.*2 2bdf:0001 device.*'CAM-L-0042'.*'CAM-R-0043'"):
        inv.find("left camera")


def test_unplugged_device_is_a_clear_error_naming_it(inventory, twin):
    inventory.scan()
    twin.unplug("CAM-R-0043")
    assert inventory.missing() == ["right camera"]
    with pytest.raises(DeviceError, match="'right camera'.*CAM-R-0043.*not found"):
        inventory.reset("right camera")
    twin.plug("CAM-R-0043")
    assert inventory.missing() == []


def test_reset_of_a_hung_device_makes_it_answer_again(inventory, twin):
    inventory.scan()
    twin.hang("CAM-L-0042")
    row = next(r for r in inventory.scan() if r.name == "left camera")
    assert row.found and "not answering" in row.note and "timed out" in row.note
    inventory.reset("left camera")
    assert twin.device("CAM-L-0042").resets == 1
    rows = {r.name: r for r in inventory.scan()}
    assert rows["left camera"].found and rows["left camera"].note == ""
    assert twin.device("CAM-R-0043").resets == 0  # the other camera was left alone


def test_hung_device_never_seen_answering_is_not_guessed(twin):
    twin.hang("CAM-L-0042")
    inv = UsbInventory(EXPECTED, backend=twin)
    row = next(r for r in inv.scan() if r.name == "left camera")
    assert not row.found and "unreadable serial at 1-2.1" in row.note and "timed out" in row.note


def test_unknown_name_is_a_device_error(inventory):
    with pytest.raises(DeviceError, match="no device named 'projector'"):
        inventory.find("projector")


def test_no_backend_at_all_is_a_device_error(monkeypatch):
    import libusb_package
    import usb.backend.libusb1
    monkeypatch.setattr(libusb_package, "get_libusb1_backend", lambda: None)
    monkeypatch.setattr(usb.backend.libusb1, "get_backend", lambda *a, **k: None)
    with pytest.raises(DeviceError, match="no USB backend could be loaded.*no system libusb"):
        UsbInventory(EXPECTED)


def test_default_backend_prefers_libusb_package(monkeypatch):
    sentinel = object()
    import libusb_package
    monkeypatch.setattr(libusb_package, "get_libusb1_backend", lambda: sentinel)
    assert usb_inventory.default_backend() is sentinel
