"""HID relay board driver against the boards' feature reports, call by call on a scripted hidapi (no twin).

The V-USB relay boards (VID 0x16C0, PID 0x05DF, product string "USBRelayN")
declare one 8-byte feature report without a report id. SET_REPORT: byte 0 the
command (0xFF on, 0xFD off, 0xFE all on, 0xFC all off), byte 1 the relay 1..N.
GET_REPORT: bytes 0-4 the board's serial (ASCII), byte 7 the bitmask of relays
on (bit 0 = relay 1). hidapi puts the report id (0) in front: 9 bytes each way.
(darrylb123/usbrelay; JPEWdev's open firmware for these boards; crelay.)
"""

import pytest

from device.drivers.errors import DeviceError, LinkClosed
from device.drivers.hid_relay import HidRelay
from tests.expected_protocol import ExpectedHid, ProtocolMismatch, expected_protocol

PATH = b"/dev/hidraw2"
SERIAL = b"PHNR1"
NAMES = {"projector_top": 1, "projector_side": 2, "led_supply": 3, "strobe_power": 4}


def state(mask: int, serial: bytes = SERIAL) -> list[int]:
    return [0x00, *serial, 0x00, 0x00, mask]


def command(cmd: int, relay: int = 0) -> tuple:
    return ("send_feature_report", (bytes([0x00, cmd, relay, 0, 0, 0, 0, 0, 0]),), 9)


def read(mask: int, serial: bytes = SERIAL) -> tuple:
    return ("get_feature_report", (0, 9), state(mask, serial))


ENUMERATE = ("enumerate", (0x16C0, 0x05DF), [{"path": PATH, "vendor_id": 0x16C0, "product_id": 0x05DF,
                                               "product_string": "USBRelay4", "serial_number": ""}])
OPEN = [ENUMERATE, ("open_path", (PATH,), None), ("get_product_string", (), "USBRelay4"), read(0x00)]


def board(bus, **kw):
    return HidRelay(serial="PHNR1", names=NAMES, device_factory=bus.device, enumerate_fn=bus.enumerate,
                    clock=lambda: 0.0, sleep=lambda s: None, **kw)


def test_open_by_serial_switch_one_relay_and_read_it_back():
    with expected_protocol(ExpectedHid(OPEN + [
        command(0xFF, 1), read(0x01),     # projector_top on
        command(0xFF, 4), read(0x09),     # strobe_power on
        command(0xFD, 1), read(0x08),     # projector_top off
        read(0x08),                       # states()
    ])) as bus:
        relay = board(bus)
        assert (relay.serial, relay.channels, relay.path) == ("PHNR1", 4, PATH)
        relay.set("projector_top", True)
        relay.set("strobe_power", True)
        relay.set("projector_top", False)
        assert relay.states() == {"projector_top": False, "projector_side": False, "led_supply": False,
                                  "strobe_power": True}


def test_all_off_is_one_report_then_a_read_back():
    with expected_protocol(ExpectedHid(OPEN + [command(0xFC), read(0x00)])) as bus:
        board(bus).all_off()


def test_a_relay_that_does_not_follow_is_an_error_naming_it():
    with expected_protocol(ExpectedHid(OPEN + [command(0xFF, 2), read(0x00)])) as bus:
        relay = board(bus)
        with pytest.raises(DeviceError, match=r"'projector_side' \(channel 2\) did not switch on"):
            relay.set("projector_side", True)


def test_a_garbled_read_back_is_read_again_and_counted():
    with expected_protocol(ExpectedHid(OPEN + [command(0xFF, 3), read(0x04, serial=b"\x00\x00\x00\x00\x00"),
                                               read(0x04)])) as bus:
        relay = board(bus)
        relay.set("led_supply", True)
        assert relay.counters["corrupt_reads"] == 1


def test_unplugged_then_reconnect_switches_back_on_what_was_on():
    with expected_protocol(ExpectedHid(OPEN + [
        command(0xFF, 1), read(0x01),
        ("send_feature_report", (bytes([0x00, 0xFF, 2, 0, 0, 0, 0, 0, 0]),), OSError("device disconnected")),
        # reconnect: the last path first, the board powered up with every relay off
        ("open_path", (PATH,), None), ("get_product_string", (), "USBRelay4"), read(0x00),
        read(0x00),                       # the restore reads the state once
        command(0xFF, 1), read(0x01),     # and switches projector_top back on
    ])) as bus:
        relay = board(bus)
        relay.set("projector_top", True)
        with pytest.raises(LinkClosed, match="PHNR1"):
            relay.set("projector_side", True)
        assert not relay.connected
        relay.reconnect(timeout_s=1.0)
        assert relay.connected and relay.reconnects == 1


def test_a_closed_board_is_found_again_at_its_path_by_a_with_block():
    with expected_protocol(ExpectedHid(OPEN + [("open_path", (PATH,), None), ("get_product_string", (), "USBRelay4"),
                                               read(0x00)])) as bus:
        relay = board(bus)
        relay.close()
        assert not relay.connected
        with relay:
            assert relay.connected
        assert not relay.connected and bus.closed == 2


def test_two_boards_and_no_serial_configured_is_refused_by_name():
    two = ("enumerate", (0x16C0, 0x05DF), [{"path": b"/dev/hidraw2"}, {"path": b"/dev/hidraw5"}])
    with expected_protocol(ExpectedHid([
        two, ("open_path", (b"/dev/hidraw2",), None), ("get_product_string", (), "USBRelay4"), read(0x00),
        ("open_path", (b"/dev/hidraw5",), None), ("get_product_string", (), "USBRelay2"), read(0x00, b"QAAMZ"),
    ])) as bus:
        with pytest.raises(DeviceError, match="2 HID relay boards present.*PHNR1, QAAMZ"):
            HidRelay(device_factory=bus.device, enumerate_fn=bus.enumerate)


def test_the_fake_hid_catches_a_report_out_of_order():
    bus = ExpectedHid(OPEN)
    with pytest.raises(ProtocolMismatch, match="called open_path"):
        bus.device().open_path(PATH)
