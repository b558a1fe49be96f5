"""Trigger controller driver against protocol/CONTROLLER.md, frame by frame on a scripted port (no twin).

The frames are built here from the document alone (COBS of payload and CRC-16/CCITT-FALSE
big-endian, then 0x00; a 4-byte little-endian header version, type, seq), not with
protocol/framing.py or protocol/controller.py, so a misreading shared by the driver and
its codec shows up.
"""

import binascii
import struct

import pytest

from device.drivers.errors import DeviceError, DeviceTimeout
from device.drivers.trigger_controller import ControllerFault, DeviceNack, TriggerController
from tests.expected_protocol import ExpectedSerial, expected_protocol

HELLO, CONFIGURE_LINES, SET_STROBE, SET_DIMMING, ARM, DISARM, FIRE, START_RATE, STOP, GET_STATUS = range(1, 11)
ACK, NACK, HELLO_REPLY, STATUS, TRIGGER_EVENT, FAULT = 0x80, 0x81, 0x82, 0x83, 0xC0, 0xC1


def cobs(data: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for b in data:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
    return bytes(out + bytes([len(block) + 1]) + block)


def frame(msg_type: int, seq: int, body: bytes = b"") -> bytes:
    payload = struct.pack("<BBH", 1, msg_type, seq) + body
    return cobs(payload + binascii.crc_hqx(payload, 0xFFFF).to_bytes(2, "big")) + b"\x00"


def text(s: str) -> bytes:
    return bytes([len(s)]) + s.encode()


def hello_reply(seq, protocol=1, firmware="0.2.1", build="f00d"):
    return frame(HELLO_REPLY, seq, bytes([protocol]) + text(firmware) + text(build))


def test_the_frames_built_here_match_the_documents_example():
    assert frame(HELLO, 1) == bytes.fromhex("04 01 01 01 03 F6 75 00")


def scripted(exchanges, timeout_s=0.5):
    port = ExpectedSerial([(b"\x00", b"")] + exchanges)  # a lone delimiter first, ending any partial frame
    return TriggerController("/dev/ttyACM0", timeout_s=timeout_s, serial_factory=lambda p, b: port), port


def test_hello_configure_arm_fire_and_the_trigger_event():
    event = struct.pack("<IQIIH", 1, 5_000_123, 200, 1500, 0b11)
    tc, port = scripted([
        (frame(HELLO, 1), hello_reply(1)),
        (frame(CONFIGURE_LINES, 2, struct.pack("<HI", 0b11, 100)), frame(ACK, 2)),
        (frame(SET_STROBE, 3, struct.pack("<II", 200, 1500)), frame(ACK, 3)),
        (frame(SET_DIMMING, 4, struct.pack("<BH", 1, 32768)), frame(ACK, 4)),
        (frame(ARM, 5), frame(ACK, 5)),
        (frame(FIRE, 6, struct.pack("<H", 1)), frame(ACK, 6) + frame(TRIGGER_EVENT, 0, event)),
    ])
    with expected_protocol(port), tc:
        assert tc.hello() == {"protocol": 1, "firmware": "0.2.1", "build": "f00d"}
        tc.configure_lines(0b11, 100)
        tc.set_strobe(200, 1500)
        tc.set_dimming(1, 32768)
        tc.arm()
        tc.fire()
        ev = tc.wait_event(1.0)
        assert (ev.trigger_id, ev.controller_us, ev.strobe_delay_us, ev.strobe_width_us, ev.lines_mask) == \
            (1, 5_000_123, 200, 1500, 0b11)


def test_status_rate_and_stop():
    status = struct.pack("<BBIQH", 1, 1, 42, 9_876_543_210, 0)
    tc, port = scripted([
        (frame(START_RATE, 1, struct.pack("<I", 14_500)), frame(ACK, 1)),   # 14.5 Hz in millihertz
        (frame(GET_STATUS, 2), frame(STATUS, 2, status)),
        (frame(STOP, 3), frame(ACK, 3)),
        (frame(DISARM, 4), frame(ACK, 4)),
    ])
    with expected_protocol(port), tc:
        tc.start_rate(14.5)
        st = tc.status()
        assert (st["armed"], st["running"], st["next_trigger_id"], st["controller_us"], st["fault"]) == \
            (True, True, 42, 9_876_543_210, 0)
        tc.stop()
        tc.disarm()


def test_a_nack_names_the_reason():
    tc, port = scripted([(frame(FIRE, 1, struct.pack("<H", 1)), frame(NACK, 1, bytes([5, FIRE])))])
    with expected_protocol(port), tc:
        with pytest.raises(DeviceNack, match="FIRE refused: not armed") as e:
            tc.fire()
        assert e.value.reason == 5


def test_a_fault_message_stops_the_wait_for_events():
    status = struct.pack("<BBIQH", 0, 0, 1, 7_000_000, 2)  # disarmed, fault 2 latched
    tc, port = scripted([(frame(ARM, 1), frame(ACK, 1)),
                         (frame(GET_STATUS, 2), frame(STATUS, 2, status)
                          + frame(FAULT, 0, struct.pack("<H", 2) + text("host silent for 5000 ms")))])
    with expected_protocol(port), tc:
        tc.arm()
        assert tc.status()["fault"] == 2
        with pytest.raises(ControllerFault, match="host silent for 5000 ms") as e:
            tc.wait_event(1.0)
        assert e.value.code == 2


def test_another_protocol_version_is_refused():
    tc, port = scripted([(frame(HELLO, 1), hello_reply(1, protocol=2))])
    with expected_protocol(port), tc:
        with pytest.raises(DeviceError, match="firmware speaks protocol 2, this driver speaks 1"):
            tc.hello()


def test_a_reply_with_a_bad_crc_is_dropped_and_the_request_times_out():
    good = hello_reply(1)
    bad = good[:-3] + bytes([good[-3] ^ 0x01]) + good[-2:]
    tc, port = scripted([(frame(HELLO, 1), bad)], timeout_s=0.2)
    with expected_protocol(port), tc:
        with pytest.raises(DeviceTimeout, match="no reply to HELLO"):
            tc.hello()
        assert tc.counters["bad_crc"] == 1


def test_a_fault_right_after_the_arm_reply_is_kept_for_the_wait():
    """The controller may fault at once after acknowledging ARM (FAULT follows the ACK on the wire): arm()
    forgets only faults that came before its reply, so the wait still says why no event comes."""
    fault = frame(FAULT, 0, struct.pack("<H", 3) + text("strobe shorter than the exposure"))
    for _ in range(20):
        port = ExpectedSerial([(b"\x00", b""), (frame(ARM, 1), frame(ACK, 1) + fault)], chunk=1 << 16)
        tc = TriggerController("/dev/ttyACM0", timeout_s=0.5, serial_factory=lambda p, b: port)
        with expected_protocol(port), tc:
            tc.arm()
            with pytest.raises(ControllerFault, match="strobe shorter than the exposure"):
                tc.wait_event(0.5)


def test_a_fault_before_the_arm_reply_is_answered_by_the_arm():
    fault = frame(FAULT, 0, struct.pack("<H", 2) + text("host silent for 5000 ms"))
    tc, port = scripted([(frame(GET_STATUS, 1), frame(STATUS, 1, struct.pack("<BBIQH", 0, 0, 1, 7_000_000, 2))
                          + fault), (frame(ARM, 2), frame(ACK, 2))])
    with expected_protocol(port), tc:
        tc.status()
        tc.arm()
        with pytest.raises(DeviceTimeout):
            tc.wait_event(0.2)
