"""The expected-protocol fakes fail on a missing, an extra or an out-of-order exchange, on every transport."""

import pytest

from tests.expected_protocol import (ExpectedCanBus, ExpectedHid, ExpectedI2C, ExpectedSerial, ProtocolMismatch,
                                     expected_protocol, frame, i2c_read, i2c_write)


def test_serial_missing_extra_out_of_order_and_split_writes():
    with pytest.raises(ProtocolMismatch, match="1 expected exchange"):
        with expected_protocol(ExpectedSerial([(b"a\n", b"ok\r\n"), (b"b\n", b"ok\r\n")])) as port:
            port.write(b"a\n")
    port = ExpectedSerial([(b"a\n", b"ok\r\n")])
    port.write(b"a")
    port.write(b"\n")  # one exchange written in two pieces
    assert port.read(8) == b"ok\r"
    with pytest.raises(ProtocolMismatch, match="no exchange left"):
        port.write(b"c\n")
    with pytest.raises(ProtocolMismatch, match="expected 62 0a"):
        ExpectedSerial([(b"b\n", b""), (b"a\n", b"")]).write(b"a\n")


def test_a_swallowed_mismatch_still_fails_at_the_end():
    port = ExpectedSerial([(b"a\n", b"")])
    with pytest.raises(ProtocolMismatch, match="wrote 7a"):
        with expected_protocol(port):
            try:
                port.write(b"z")
            except AssertionError:
                pass  # a driver catching everything
            port.write(b"a\n")


def test_hid_missing_extra_and_out_of_order():
    with pytest.raises(ProtocolMismatch, match="not made"):
        with expected_protocol(ExpectedHid([("get_product_string", (), "USBRelay2")])):
            pass
    bus = ExpectedHid([("open_path", (b"/dev/hidraw0",), None), ("get_product_string", (), "USBRelay2")])
    with pytest.raises(ProtocolMismatch, match="called get_product_string"):
        bus.device().get_product_string()
    with pytest.raises(ProtocolMismatch, match="no exchange left"):
        ExpectedHid([]).enumerate(0x16C0, 0x05DF)


def test_i2c_words_are_low_byte_first_and_checked():
    bus = ExpectedI2C([i2c_write(0x10, 0x00, bytes([0x34, 0x12])), i2c_read(0x10, 0x04, bytes([0xCD, 0xAB]))])
    with expected_protocol(bus):
        bus.write_word_data(0x10, 0x00, 0x1234)
        assert bus.read_word_data(0x10, 0x04) == 0xABCD
    with pytest.raises(ProtocolMismatch, match="expected 34 12"):
        ExpectedI2C([i2c_write(0x10, 0x00, bytes([0x34, 0x12]))]).write_word_data(0x10, 0x00, 0x3412)
    with pytest.raises(ProtocolMismatch, match="register 0x05"):
        ExpectedI2C([i2c_read(0x10, 0x04, bytes(2))]).read_word_data(0x10, 0x05)
    with pytest.raises(ProtocolMismatch, match="no exchange left"):
        ExpectedI2C([]).read_word_data(0x10, 0x04)


def test_can_sends_are_checked_and_replies_follow_them():
    request = frame(0x18EAF0FE, bytes([0x48, 0xFE, 0x00]))
    answer = frame(0x0CFE48F0, bytes(8))
    bus = ExpectedCanBus([(request, [answer])])
    assert bus.recv(0.01) is None  # nothing before the request
    bus.send(frame(0x18EAF0FE, bytes([0x48, 0xFE, 0x00])))
    assert bus.recv(0.01) is answer
    with pytest.raises(ProtocolMismatch, match="no exchange left"):
        bus.send(request)
    with pytest.raises(ProtocolMismatch, match="expected 0x18EAF0FE"):
        ExpectedCanBus([(request, [])]).send(frame(0x18EAF0FF, bytes([0x48, 0xFE, 0x00])))
