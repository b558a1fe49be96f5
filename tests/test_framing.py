"""Framing (COBS + CRC-16/CCITT-FALSE) and the controller message set."""

import ast
import binascii
import pathlib

import pytest
from hypothesis import given, settings, strategies as st

from device.firmware.trigger_logic import ControllerLogic
from protocol import controller as c
from protocol import framing as f

ROOT = pathlib.Path(__file__).resolve().parents[1]


# ---- CRC and COBS -------------------------------------------------------
def test_crc16_check_value():
    assert f.crc16(b"123456789") == 0x29B1
    assert f.crc16(b"") == 0xFFFF


@given(st.binary(max_size=300))
def test_crc16_matches_binascii(data):
    assert f.crc16(data) == binascii.crc_hqx(data, 0xFFFF)


@pytest.mark.parametrize("raw,encoded", [
    ("", "01"),
    ("00", "0101"),
    ("0000", "010101"),
    ("001100", "01021101"),
    ("11220033", "0311220233"),
    ("11223344", "0511223344"),
    ("11000000", "0211010101"),
])
def test_cobs_known_vectors(raw, encoded):
    assert f.cobs_encode(bytes.fromhex(raw)) == bytes.fromhex(encoded)
    assert f.cobs_decode(bytes.fromhex(encoded)) == bytes.fromhex(raw)


def test_cobs_long_run_without_zero():
    data = bytes(range(1, 256))  # 255 non-zero bytes: needs a second block
    enc = f.cobs_encode(data)
    assert enc[0] == 0xFF and b"\x00" not in enc
    assert f.cobs_decode(enc) == data


@pytest.mark.parametrize("bad", ["05", "0311", "0200", "ff" + "01" * 10])
def test_cobs_decode_rejects_malformed(bad):
    with pytest.raises(ValueError):
        f.cobs_decode(bytes.fromhex(bad))


@given(st.binary(max_size=700))
def test_cobs_round_trip(data):
    enc = f.cobs_encode(data)
    assert b"\x00" not in enc
    assert f.cobs_decode(enc) == data


# ---- frames ---------------------------------------------------------------
def test_known_frames_byte_exact():
    assert f.encode_frame(bytes.fromhex("01010100")) == bytes.fromhex("04010101 03f675 00")
    assert f.encode_frame(b"") == bytes.fromhex("03ffff00")


def test_decoder_resyncs_and_counts():
    d = f.FrameDecoder()
    good = f.encode_frame(b"abc")
    bad_crc = bytearray(good)
    bad_crc[2] ^= 0x01
    stream = b"\x07\x01" + b"\x00" + bytes(bad_crc) + b"\x00\x00" + good + b"\x05\x00" + good
    assert d.feed(stream) == [b"abc", b"abc"]
    assert d.frames == 2
    assert d.bad_cobs == 2  # leading garbage, '05' runs past the end
    assert d.bad_crc == 1
    assert d.errors == 3


def test_decoder_byte_at_a_time():
    d = f.FrameDecoder()
    stream = f.encode_frame(b"\x00\x01\x00") + f.encode_frame(b"x" * 300)
    out = []
    for b in stream:
        out += d.feed(bytes([b]))
    assert out == [b"\x00\x01\x00", b"x" * 300]
    assert d.errors == 0


def test_decoder_too_long_dropped_then_recovers():
    d = f.FrameDecoder(max_payload=16)
    assert d.feed(b"\x01" * 100) == []
    assert d.feed(b"\x00" + f.encode_frame(b"ok")) == [b"ok"]
    assert d.too_long == 1 and d.errors == 1
    with pytest.raises(ValueError):
        f.encode_frame(b"x" * (f.MAX_PAYLOAD + 1))


def test_decoder_too_long_payload_in_short_body():
    d = f.FrameDecoder(max_payload=4)
    assert d.feed(f.encode_frame(b"12345")) == []
    assert d.too_long == 1


@settings(max_examples=200, deadline=500)
@given(payloads=st.lists(st.binary(max_size=80), max_size=6), garbage=st.binary(max_size=60),
       cuts=st.lists(st.integers(min_value=0, max_value=1000), max_size=8))
def test_decoder_garbage_then_frames_in_any_chunks(payloads, garbage, cuts):
    stream = garbage + b"\x00" + b"".join(f.encode_frame(p) for p in payloads)
    d = f.FrameDecoder()
    out = []
    prev = 0
    for cut in sorted(min(x, len(stream)) for x in cuts) + [len(stream)]:
        out += d.feed(stream[prev:cut])
        prev = cut
    assert out[len(out) - len(payloads):] == payloads
    assert d.frames == len(out)


@settings(max_examples=300, deadline=500)
@given(payloads=st.lists(st.binary(min_size=1, max_size=40), min_size=1, max_size=5),
       edits=st.lists(st.tuples(st.integers(min_value=0), st.integers(0, 255), st.sampled_from("xid")),
                      min_size=1, max_size=6))
def test_decoder_mutated_streams_never_raise(payloads, edits):
    stream = bytearray(b"".join(f.encode_frame(p) for p in payloads))
    for pos, value, op in edits:
        i = pos % (len(stream) + 1)
        if op == "x" and i < len(stream):
            stream[i] ^= value or 1
        elif op == "i":
            stream.insert(i, value)
        elif op == "d" and i < len(stream):
            del stream[i]
    d = f.FrameDecoder()
    out = d.feed(bytes(stream))
    assert len(out) + d.errors <= stream.count(0) + 1
    assert d.frames == len(out)
    assert all(len(p) <= d.max_payload for p in out)


# ---- messages ---------------------------------------------------------------
def test_message_layout_byte_exact():
    assert c.encode(c.HELLO, 1) == bytes.fromhex("01010100")
    assert c.encode(c.CONFIGURE_LINES, 5, lines_mask=3, pulse_us=100) == bytes.fromhex("01020500 0300 64000000")
    assert c.encode(c.FIRE, 3) == bytes.fromhex("01070300 0100")
    assert c.encode(c.HELLO_REPLY, 1, protocol=1, firmware="0.1.0", build="abc") == \
        bytes.fromhex("01820100 01 05302e312e30 03616263")
    ev = c.encode(c.TRIGGER_EVENT, 0, trigger_id=1, controller_us=123456, strobe_delay_us=50,
                  strobe_width_us=0, lines_mask=3)
    assert ev == bytes.fromhex("01c00000 01000000 40e2010000000000 32000000 00000000 0300")


def test_every_message_round_trips():
    sample = {"B": 200, "H": 60000, "I": 4_000_000_000, "Q": 2**63 + 5, c.STR: "héllo"}
    for msg_type, (_, layout) in c.SCHEMAS.items():
        fields = {name: sample[code] for name, code in layout}
        msg = c.decode(c.encode(msg_type, 65535, **fields))
        assert (msg.type, msg.seq, msg.fields) == (msg_type, 65535, fields)


@pytest.mark.parametrize("payload,kind", [
    (b"\x01\x01\x00", "short"),
    (b"\x01\x99\x00\x00", "unknown_type"),
    (b"\x02\x05\x00\x00", "version"),
    (b"\x01\x05\x00\x00\x00", "length"),  # ARM with a trailing byte
    (b"\x01\x07\x00\x00\x01", "length"),  # FIRE with half a count
    (b"\x01\xc1\x00\x00\x01\x00\x05ab", "length"),  # FAULT text shorter than its length
    (b"\x01\xc1\x00\x00\x01\x00\x02\xff\xfe", "string"),  # not UTF-8
])
def test_decode_errors_are_classified(payload, kind):
    with pytest.raises(c.DecodeError) as e:
        c.decode(payload)
    assert e.value.kind == kind
    d = c.MessageDecoder()
    assert d.decode(payload) is None
    assert d.by_kind == {kind: 1} and d.errors == 1


def test_hello_is_readable_in_any_version():
    msg = c.decode(c.encode(c.HELLO_REPLY, 9, version=7, protocol=7, firmware="9.0", build="x"))
    assert msg.version == 7 and msg["protocol"] == 7


@pytest.mark.parametrize("fields", [{"channel": 256, "level": 0}, {"channel": 0, "level": 65536},
                                    {"channel": 0}, {"channel": 0, "level": 1, "extra": 2}])
def test_encode_rejects_bad_fields(fields):
    with pytest.raises(ValueError):
        c.encode(c.SET_DIMMING, 1, **fields)


@settings(max_examples=300, deadline=500)
@given(st.one_of(st.binary(max_size=40),
                 st.builds(lambda t, rest: bytes([1, t, 0, 0]) + rest,
                           st.sampled_from(sorted(c.SCHEMAS)), st.binary(max_size=30))))
def test_message_decoder_never_raises(payload):
    d = c.MessageDecoder()
    msg = d.decode(payload)
    assert (msg is None) == (d.errors == 1)


class _NullHw:
    def fire(self, *args):
        return None

    def set_pwm(self, channel, level):
        pass

    def safe_state(self):
        pass


@settings(max_examples=300, deadline=500)
@given(st.lists(st.one_of(st.binary(max_size=20),
                          st.builds(lambda t, rest: bytes([1, t, 0, 0]) + rest,
                                    st.sampled_from(sorted(c.SCHEMAS)), st.binary(max_size=12))),
                max_size=10))
def test_firmware_logic_survives_any_payload(payloads):
    clock = iter(range(0, 10**9, 1000))
    logic = ControllerLogic(_NullHw(), lambda: next(clock))
    for p in payloads:
        for reply in logic.handle(p) + logic.poll():
            c.decode(reply)  # every reply is itself a valid message
    assert logic.internal_errors == 0


# ---- MicroPython constraints (no interpreter here: check the source) --------
MICROPYTHON_MODULES = ["protocol/framing.py", "protocol/controller.py", "device/firmware/trigger_logic.py"]


@pytest.mark.parametrize("path", MICROPYTHON_MODULES)
def test_micropython_subset(path):
    tree = ast.parse((ROOT / path).read_text())
    for node in ast.walk(tree):
        assert not isinstance(node, (ast.JoinedStr, ast.AnnAssign)), f"{path}:{node.lineno}: f-string/annotation"
        if isinstance(node, ast.arg):
            assert node.annotation is None, f"{path}:{node.lineno}: annotation"
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            assert node.returns is None, f"{path}:{node.lineno}: return annotation"
        if isinstance(node, ast.Import):
            assert all(a.name == "struct" for a in node.names), f"{path}: import {[a.name for a in node.names]}"
        if isinstance(node, ast.ImportFrom):
            assert node.module == "protocol", f"{path}: from {node.module} import"
