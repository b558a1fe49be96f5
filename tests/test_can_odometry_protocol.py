"""CAN odometry against PGN 65096 as ISO 11783-7 lays it out, frame by frame on a scripted bus (no twin).

Wheel-based Speed and Distance (WBSD), PGN 65096 = 0xFE48 (PF 254, PS 72), 8 data
bytes, default priority 3, 100 ms (isobus.net's ISO 11783 parameter database and
protocol/odometry.dbc): bytes 1-2 SPN 1862 speed, 0.001 m/s per bit; bytes 3-6
SPN 1863 distance, 0.001 m per bit (0xFAFFFFFF is the last valid value, then 0);
byte 7 SPN 1866 maximum time of tractor power, 1 min per bit; byte 8 bits 1-2
SPN 1864 direction (0 reverse, 1 forward), bits 3-4 SPN 1865 key switch, bits 5-6
SPN 5203 start/stop, bits 7-8 SPN 5244 operator direction reversed. Little endian.
The Tractor ECU's preferred address is 0xF0, so its frames carry id 0x0CFE48F0.
"""

import pytest

from device.drivers.can_odometry import CanOdometry
from tests.expected_protocol import ExpectedCanBus, ProtocolMismatch, expected_protocol, frame

TECU = 0x0CFE48F0


def wbsd(speed: bytes, distance: bytes, power: int = 0xFF, byte8: int = 0xF5, arbitration_id: int = TECU):
    """One WBSD frame from its fields' bytes (byte 8 0xF5: forward, key not off, start/stop and reversed n/a)."""
    return frame(arbitration_id, speed + distance + bytes([power, byte8]))


def odometry(bus, **kw):
    return CanOdometry("can0", interface="socketcan", bus_factory=bus.factory, stale_after_s=60.0, poll_s=0.01, **kw)


def test_the_bus_is_opened_with_a_filter_on_pgn_65096_extended_ids():
    with expected_protocol(ExpectedCanBus([])) as bus:
        odo = odometry(bus)
        odo.close()
    (kw,) = bus.opened_with
    assert (kw["channel"], kw["interface"], kw["bitrate"]) == ("can0", "socketcan", 250000)
    assert kw["can_filters"] == [{"can_id": 0x00FE4800, "can_mask": 0x03FFFF00, "extended": True}]
    assert bus.shut_down == 1


def test_speed_direction_and_travel_from_two_broadcasts():
    with expected_protocol(ExpectedCanBus([(None, [
        wbsd(bytes([0xDC, 0x05]), bytes([0x39, 0x30, 0x00, 0x00])),   # 1.500 m/s forward, counter 12.345 m
        wbsd(bytes([0xDC, 0x05]), bytes([0x9D, 0x30, 0x00, 0x00])),   # the next broadcast: 12.445 m
    ])])) as bus:
        odo = odometry(bus)
        try:
            bus.wait_delivered()
            assert odo.speed_m_s == pytest.approx(1.5)
            assert odo.direction == "forward"
            assert odo.distance_m == pytest.approx(0.100)
            assert odo.counters["decoded"] == 2
        finally:
            odo.close()


def test_the_distance_counter_wraps_after_0xfaffffff():
    with expected_protocol(ExpectedCanBus([(None, [
        wbsd(bytes([0xE8, 0x03]), bytes([0xCE, 0xFF, 0xFF, 0xFA])),   # 4 211 081.166 m, 49 mm before the end
        wbsd(bytes([0xE8, 0x03]), bytes([0x32, 0x00, 0x00, 0x00])),   # 0.050 m: 50 mm past 0
    ])])) as bus:
        odo = odometry(bus)
        try:
            bus.wait_delivered()
            assert odo.distance_m == pytest.approx(0.100)
            assert odo.counters["wraps"] == 1
        finally:
            odo.close()


def test_reverse_not_available_and_other_messages():
    with expected_protocol(ExpectedCanBus([(None, [
        wbsd(bytes([0xFF, 0xFF]), bytes([0xFF, 0xFF, 0xFF, 0xFF]), byte8=0xF4),   # speed, distance n/a; reverse
        wbsd(bytes([0x00, 0x00]), bytes([0x00, 0x00, 0x00, 0x00]), arbitration_id=0x0CFE49F0),  # PGN 65097
        frame(TECU, bytes([0xDC, 0x05, 0x39, 0x30, 0x00, 0x00, 0xFF])),            # 7 bytes: not WBSD
        frame(0x648, bytes(8), extended=False),                                     # an 11-bit id
    ])])) as bus:
        odo = odometry(bus)
        try:
            bus.wait_delivered()
            assert odo.speed_m_s is None
            assert odo.direction == "reverse"
            got = odo.counters
            assert (got["decoded"], got["distance_not_available"], got["ignored"], got["undecodable"]) == (1, 1, 2, 1)
        finally:
            odo.close()


def test_a_pinned_source_address_ignores_other_ecus():
    with expected_protocol(ExpectedCanBus([(None, [
        wbsd(bytes([0xDC, 0x05]), bytes([0x39, 0x30, 0x00, 0x00]), arbitration_id=0x0CFE4827),  # from 0x27
        wbsd(bytes([0xE8, 0x03]), bytes([0x39, 0x30, 0x00, 0x00])),                            # from the TECU
    ])])) as bus:
        odo = odometry(bus, source_address=0xF0)
        try:
            bus.wait_delivered()
            assert odo.speed_m_s == pytest.approx(1.0)
            assert odo.counters["ignored"] == 1
        finally:
            odo.close()
    assert bus.opened_with[0]["can_filters"] == [{"can_id": 0x00FE48F0, "can_mask": 0x03FFFFFF, "extended": True}]


def test_a_frame_the_driver_never_receives_is_a_missing_exchange():
    bus = ExpectedCanBus([(None, [wbsd(bytes(2), bytes(4))]), (frame(0x18EAFFF0, bytes([0x48, 0xFE, 0x00])), [])])
    with pytest.raises(ProtocolMismatch, match="not made"):
        with expected_protocol(bus):
            pass
