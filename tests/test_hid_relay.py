"""HID relay board driver: exact bytes on a scripted device, then behaviour against the twin."""

import pytest
from hypothesis import given, settings, strategies as st

from device.drivers.errors import DeviceError, DeviceTimeout, LinkClosed
from device.drivers.hid_relay import HidRelay, RelayNameError, parse_state_report
from hil_sim.hid_relay_twin import HidRelayTwin, TwinBus

NAMES = {"projector_top": 1, "projector_side": 2, "led_supply": 3, "strobe_power": 4}


def report(serial: bytes, mask: int) -> list[int]:
    """What hidapi's get_feature_report(0, 9) returns: report id, 5-byte serial, 2 unused, mask."""
    return [0, *serial, 0, 0, mask]


class ScriptedHid:
    """A hid.device that checks each call against a script, pymeasure expected_protocol style."""

    def __init__(self, script):
        self.script = list(script)

    def _next(self, call, *args):
        assert self.script, f"unexpected call {call}{args}"
        want_call, want_args, reply = self.script.pop(0)
        assert (call, args) == (want_call, want_args)
        return reply

    def open_path(self, path):
        return self._next("open_path", path)

    def get_product_string(self):
        return self._next("get_product_string")

    def get_feature_report(self, report_id, length):
        return self._next("get_feature_report", report_id, length)

    def send_feature_report(self, data):
        return self._next("send_feature_report", bytes(data))

    def close(self):
        pass


OPEN = [("open_path", (b"/dev/hidraw3",), None),
        ("get_product_string", (), "USBRelay2"),
        ("get_feature_report", (0, 9), report(b"QAAMZ", 0x00))]


def test_exact_bytes_for_relay_2_on_and_off():
    dev = ScriptedHid(OPEN + [
        ("send_feature_report", (bytes([0x00, 0xFF, 0x02, 0, 0, 0, 0, 0, 0]),), 9),
        ("get_feature_report", (0, 9), report(b"QAAMZ", 0x02)),
        ("send_feature_report", (bytes([0x00, 0xFD, 0x02, 0, 0, 0, 0, 0, 0]),), 9),
        ("get_feature_report", (0, 9), report(b"QAAMZ", 0x00)),
        ("send_feature_report", (bytes([0x00, 0xFC, 0, 0, 0, 0, 0, 0, 0]),), 9),
        ("get_feature_report", (0, 9), report(b"QAAMZ", 0x00)),
    ])
    relay = HidRelay(path=b"/dev/hidraw3", names={"strobe_power": 2}, device_factory=lambda: dev)
    assert (relay.serial, relay.channels) == ("QAAMZ", 2)
    relay.set("strobe_power", True)
    relay.set(2, False)
    relay.all_off()
    assert dev.script == []


def test_parse_state_report():
    assert parse_state_report([0x00, 0x51, 0x41, 0x41, 0x4D, 0x5A, 0x00, 0x00, 0x05], channels=4) == ("QAAMZ", 0b101)
    with pytest.raises(DeviceError, match="beyond the board's 2"):
        parse_state_report(report(b"QAAMZ", 0x04), channels=2)
    with pytest.raises(DeviceError, match="8 bytes"):
        parse_state_report(report(b"QAAMZ", 0)[1:])


@given(st.lists(st.integers(0, 255), max_size=12))
@settings(max_examples=300, deadline=None)
def test_random_state_reports_parse_or_raise_device_error(raw):
    try:
        serial, mask = parse_state_report(raw, channels=4)
    except DeviceError:
        return
    assert len(serial) <= 5 and 0 <= mask < 16 and raw[0] == 0


@pytest.fixture
def rig():
    bus = TwinBus([HidRelayTwin("PHNR1", channels=4), HidRelayTwin("PHNR2", channels=2)])
    relay = HidRelay(serial="PHNR1", names=NAMES, device_factory=bus.device, enumerate_fn=bus.enumerate)
    yield bus, relay
    relay.close()


def test_open_by_serial_among_two_twins(rig):
    bus, relay = rig
    assert (relay.serial, relay.channels, relay.path) == ("PHNR1", 4, bus.twins[0].path)
    other = HidRelay(serial="PHNR2", device_factory=bus.device, enumerate_fn=bus.enumerate)
    assert (other.serial, other.channels) == ("PHNR2", 2)
    other.set(2, True)
    assert bus.twins[1].state == 0b10 and bus.twins[0].state == 0
    with pytest.raises(DeviceError, match="PHNR9.*PHNR1, PHNR2"):
        HidRelay(serial="PHNR9", device_factory=bus.device, enumerate_fn=bus.enumerate)
    with pytest.raises(DeviceError, match="2 HID relay boards present"):
        HidRelay(device_factory=bus.device, enumerate_fn=bus.enumerate)


def test_set_get_states_all_off_by_name(rig):
    bus, relay = rig
    relay.set("projector_side", True)
    relay.set("strobe_power", True)
    assert bus.twins[0].state == 0b1010
    assert relay.get("projector_side") and not relay.get("projector_top")
    assert relay.states() == {"projector_top": False, "projector_side": True,
                              "led_supply": False, "strobe_power": True}
    relay.set("projector_side", False)
    assert not relay.get(2)
    relay.all_off()
    assert bus.twins[0].state == 0 and not any(relay.states().values())


def test_unplugged_board_is_link_closed_naming_it(rig):
    bus, relay = rig
    bus.twins[0].unplug()
    with pytest.raises(LinkClosed, match="relay board PHNR1"):
        relay.set("led_supply", True)  # send_feature_report returns -1
    with pytest.raises(LinkClosed, match="relay board PHNR1"):
        relay.get("led_supply")  # get_feature_report raises OSError


def test_stuck_relay_is_reported(rig):
    bus, relay = rig
    bus.twins[0].stick(3)
    with pytest.raises(DeviceError, match=r"PHNR1.*'led_supply' \(channel 3\) did not switch on"):
        relay.set("led_supply", True)
    bus.twins[0].state = 0b100  # welded closed
    with pytest.raises(DeviceError, match="still on: 'led_supply'"):
        relay.all_off()


def test_corrupt_read_is_a_clear_error(rig):
    bus, relay = rig
    bus.twins[0].corrupt_next_read()
    with pytest.raises(DeviceError, match="PHNR1.*no readable serial"):
        relay.get(1)
    assert relay.get(1) is False  # the next read is clean


def test_one_corrupt_read_back_is_counted_and_survived(rig):
    bus, relay = rig
    bus.twins[0].corrupt_next_read()
    relay.set("led_supply", True)  # the read-back after the switch is garbled once
    assert relay.counters["corrupt_reads"] == 1
    assert bus.twins[0].state == 0b100 and relay.get("led_supply")
    bus.twins[0].corrupt_next_read(2)
    relay.all_off()
    assert relay.counters["corrupt_reads"] == 3 and bus.twins[0].state == 0


def test_corrupt_read_back_three_times_fails_the_set(rig):
    bus, relay = rig
    bus.twins[0].corrupt_next_read(3)  # the first read and both retries
    with pytest.raises(DeviceError, match="PHNR1.*no readable serial"):
        relay.set("led_supply", True)
    assert relay.counters["corrupt_reads"] == 3
    relay.set("led_supply", False)  # the link goes on
    assert relay.connected


class FakeTime:
    """clock/sleep for reconnect(): sleeping advances the clock at once and is logged."""

    def __init__(self):
        self.t, self.sleeps = 0.0, []

    def clock(self):
        return self.t

    def sleep(self, s):
        self.sleeps.append(round(s, 6))
        self.t += s


def test_unplug_replug_reconnect_restores_the_relays():
    bus = TwinBus([HidRelayTwin("PHNR1", channels=4), HidRelayTwin("PHNR2", channels=2)])
    relay = HidRelay(serial="PHNR1", names=NAMES, device_factory=bus.device, enumerate_fn=bus.enumerate)
    board = bus.twins[0]
    relay.set("projector_top", True)
    relay.set("strobe_power", True)
    relay.set("led_supply", False)
    assert relay.connected and relay.reconnects == 0
    board.unplug()
    with pytest.raises(LinkClosed, match="relay board PHNR1"):
        relay.get("projector_top")
    assert not relay.connected
    with pytest.raises(LinkClosed, match="relay board PHNR1.*reconnect"):
        relay.set("projector_side", True)  # refused at once: nothing sent to a missing board
    with pytest.raises(LinkClosed):
        relay.set("strobe_power", False)  # meant off while away: must not come back on
    board.replug(path=b"twin-hidrelay:renumbered")  # powers up all off, at another hidraw path
    assert board.state == 0
    relay.reconnect(timeout_s=1.0, backoff=(0.01, 0.05))
    assert relay.connected and relay.reconnects == 1
    assert relay.path == b"twin-hidrelay:renumbered"
    assert board.state == 0b0001  # projector_top back on; the failed on and the failed off not replayed
    assert bus.twins[1].state == 0  # the other board was not touched
    relay.set("projector_side", True)  # works again
    assert board.state == 0b0011
    relay.close()


def test_reconnect_waits_with_backoff_until_the_board_is_back():
    ft = FakeTime()
    bus = TwinBus([HidRelayTwin("PHNR1", channels=4)])
    relay = HidRelay(serial="PHNR1", names=NAMES, device_factory=bus.device, enumerate_fn=bus.enumerate,
                     clock=ft.clock, sleep=ft.sleep)
    relay.set("led_supply", True)
    bus.twins[0].unplug()

    def sleep_then_replug(s):
        ft.sleep(s)
        if len(ft.sleeps) == 3:
            bus.twins[0].replug()
    relay._sleep = sleep_then_replug
    relay.reconnect(timeout_s=5.0, backoff=(0.1, 0.3))
    assert ft.sleeps == [0.1, 0.2, 0.3]  # doubling, capped
    assert bus.twins[0].state == 0b100 and relay.reconnects == 1


def test_board_that_stays_away_is_a_device_timeout_naming_it():
    ft = FakeTime()
    bus = TwinBus([HidRelayTwin("PHNR1", channels=4), HidRelayTwin("PHNR2", channels=2)])
    relay = HidRelay(serial="PHNR1", device_factory=bus.device, enumerate_fn=bus.enumerate,
                     clock=ft.clock, sleep=ft.sleep)
    bus.twins[0].unplug()
    with pytest.raises(DeviceTimeout, match=r"relay board PHNR1.*within 0.5 s.*no HID relay board with serial 'PHNR1'"):
        relay.reconnect(timeout_s=0.5, backoff=(0.1, 0.2))
    assert ft.t == pytest.approx(0.5)  # bounded: no attempt after the deadline
    assert not relay.connected and relay.reconnects == 0


def test_reconnect_to_a_board_with_a_stuck_relay_fails_at_once(rig):
    bus, relay = rig
    relay.set("led_supply", True)
    bus.twins[0].unplug()
    bus.twins[0].replug()
    bus.twins[0].stick(3)
    with pytest.raises(DeviceError, match="'led_supply' \\(channel 3\\) did not switch on") as info:
        relay.reconnect(timeout_s=5.0, backoff=(0.01, 0.02))
    assert not isinstance(info.value, DeviceTimeout)  # not retried for 5 s: a welded relay will not heal


def test_wrong_name_or_channel_is_a_clear_error(rig):
    bus, relay = rig
    with pytest.raises(RelayNameError, match="unknown relay 'projector_rear'.*led_supply"):
        relay.set("projector_rear", True)
    with pytest.raises(RelayNameError, match="no channel 5.*1..4"):
        relay.get(5)
    with pytest.raises(ValueError, match="channel 3.*1..2"):
        HidRelay(serial="PHNR2", names={"led_supply": 3}, device_factory=bus.device, enumerate_fn=bus.enumerate)
    assert bus.twins[0].sent == []  # nothing reached the board
