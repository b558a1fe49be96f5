"""Message set of the trigger/strobe controller (protocol version 1).

Every payload (carried in a framing.py frame) starts with a 4-byte header
``<BBH``: protocol version, message type, sequence number (little endian).
Replies echo the sequence number of their request; asynchronous messages
(TRIGGER_EVENT, FAULT) number themselves with the controller's own counter so
the host can see a lost event as a gap. Layouts are in protocol/CONTROLLER.md.

Runs unchanged under MicroPython and CPython: struct only, plain classes,
no typing, dataclasses, f-strings or numpy.
"""

import struct

PROTOCOL_VERSION = 1
HEADER_FORMAT = "<BBH"
HEADER_SIZE = 4

# Requests (host -> controller)
HELLO = 0x01
CONFIGURE_LINES = 0x02
SET_STROBE = 0x03
SET_DIMMING = 0x04
ARM = 0x05
DISARM = 0x06
FIRE = 0x07
START_RATE = 0x08
STOP = 0x09
GET_STATUS = 0x0A
# Replies (controller -> host, same seq as the request)
ACK = 0x80
NACK = 0x81
HELLO_REPLY = 0x82
STATUS = 0x83
# Asynchronous (controller -> host, own seq counter)
TRIGGER_EVENT = 0xC0
FAULT = 0xC1

REQUESTS = (HELLO, CONFIGURE_LINES, SET_STROBE, SET_DIMMING, ARM, DISARM, FIRE,
            START_RATE, STOP, GET_STATUS)
REPLIES = (ACK, NACK, HELLO_REPLY, STATUS)
ASYNC = (TRIGGER_EVENT, FAULT)

# Field layouts: (name, code); code is a struct code or "str" (u8 length + UTF-8).
STR = "str"
SCHEMAS = {
    HELLO: ("HELLO", ()),
    CONFIGURE_LINES: ("CONFIGURE_LINES", (("lines_mask", "H"), ("pulse_us", "I"))),
    SET_STROBE: ("SET_STROBE", (("delay_us", "I"), ("width_us", "I"))),
    SET_DIMMING: ("SET_DIMMING", (("channel", "B"), ("level", "H"))),
    ARM: ("ARM", ()),
    DISARM: ("DISARM", ()),
    FIRE: ("FIRE", (("count", "H"),)),
    START_RATE: ("START_RATE", (("rate_mhz", "I"),)),
    STOP: ("STOP", ()),
    GET_STATUS: ("GET_STATUS", ()),
    ACK: ("ACK", ()),
    NACK: ("NACK", (("reason", "B"), ("request_type", "B"))),
    HELLO_REPLY: ("HELLO_REPLY", (("protocol", "B"), ("firmware", STR), ("build", STR))),
    STATUS: ("STATUS", (("armed", "B"), ("running", "B"), ("next_trigger_id", "I"),
                        ("controller_us", "Q"), ("fault", "H"))),
    TRIGGER_EVENT: ("TRIGGER_EVENT", (("trigger_id", "I"), ("controller_us", "Q"),
                                      ("strobe_delay_us", "I"), ("strobe_width_us", "I"),
                                      ("lines_mask", "H"))),
    FAULT: ("FAULT", (("code", "H"), ("text", STR))),
}
DEFAULTS = {FIRE: {"count": 1}}
# HELLO and HELLO_REPLY keep this layout in every protocol version, so a host can
# always learn which version and firmware the far end speaks.
FROZEN = (HELLO, HELLO_REPLY)

_LIMITS = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF, "Q": 0xFFFFFFFFFFFFFFFF}

# NACK reasons
NACK_UNKNOWN_TYPE = 1
NACK_BAD_LENGTH = 2
NACK_BAD_VERSION = 3
NACK_BAD_ARGUMENT = 4
NACK_NOT_ARMED = 5
NACK_BUSY = 6
NACK_FAULTED = 7
NACK_INTERNAL = 8
NACK_REASONS = {
    NACK_UNKNOWN_TYPE: "unknown message type",
    NACK_BAD_LENGTH: "malformed message (wrong length or bad string)",
    NACK_BAD_VERSION: "unsupported protocol version",
    NACK_BAD_ARGUMENT: "argument out of range",
    NACK_NOT_ARMED: "not armed",
    NACK_BUSY: "busy (free-run or burst in progress)",
    NACK_FAULTED: "controller is faulted (DISARM clears the fault)",
    NACK_INTERNAL: "internal firmware error",
}

# Fault codes (STATUS.fault, FAULT.code)
FAULT_NONE = 0
FAULT_HARDWARE = 1
FAULT_WATCHDOG = 2
FAULT_INTERNAL = 3
FAULT_NAMES = {
    FAULT_NONE: "none",
    FAULT_HARDWARE: "hardware fault",
    FAULT_WATCHDOG: "watchdog",
    FAULT_INTERNAL: "internal firmware error",
}


def type_name(msg_type):
    s = SCHEMAS.get(msg_type)
    if s is None:
        return "0x%02X" % msg_type
    return s[0]


def nack_reason(reason):
    return NACK_REASONS.get(reason, "reason %d" % reason)


class DecodeError(ValueError):
    """A payload that is not a valid message. kind is one of KINDS; msg_type/seq
    are set when the header could be read (so the receiver can NACK it)."""

    KINDS = ("short", "version", "unknown_type", "length", "string")

    def __init__(self, kind, detail, msg_type=None, seq=None):
        super().__init__(kind + ": " + detail)
        self.kind = kind
        self.detail = detail
        self.msg_type = msg_type
        self.seq = seq


class Message:
    """A decoded message: version, type, seq and a dict of named fields."""

    def __init__(self, msg_type, seq, fields, version=PROTOCOL_VERSION):
        self.version = version
        self.type = msg_type
        self.seq = seq
        self.fields = fields

    @property
    def name(self):
        return type_name(self.type)

    def __getitem__(self, key):
        return self.fields[key]

    def __eq__(self, other):
        return (isinstance(other, Message) and self.version == other.version
                and self.type == other.type and self.seq == other.seq
                and self.fields == other.fields)

    def __repr__(self):
        return "Message(%s, seq=%d, %r)" % (self.name, self.seq, self.fields)


def encode(msg_type, seq, version=PROTOCOL_VERSION, **fields):
    """Payload bytes of one message; raises ValueError on missing/extra/out-of-range fields."""
    schema = SCHEMAS.get(msg_type)
    if schema is None:
        raise ValueError("unknown message type 0x%02X" % msg_type)
    if not 0 <= seq <= 0xFFFF:
        raise ValueError("seq %d out of range" % seq)
    defaults = DEFAULTS.get(msg_type)
    if defaults:
        for k in defaults:
            if k not in fields:
                fields[k] = defaults[k]
    layout = schema[1]
    names = [f[0] for f in layout]
    for k in fields:
        if k not in names:
            raise ValueError("%s has no field %r" % (schema[0], k))
    out = bytearray(struct.pack(HEADER_FORMAT, version, msg_type, seq))
    for name, code in layout:
        if name not in fields:
            raise ValueError("%s needs field %r" % (schema[0], name))
        value = fields[name]
        if code == STR:
            raw = value.encode("utf-8") if isinstance(value, str) else bytes(value)
            if len(raw) > 255:
                raise ValueError("%s.%s longer than 255 bytes" % (schema[0], name))
            out.append(len(raw))
            out.extend(raw)
        else:
            value = int(value)
            if not 0 <= value <= _LIMITS[code]:
                raise ValueError("%s.%s=%d out of range" % (schema[0], name, value))
            out.extend(struct.pack("<" + code, value))
    return bytes(out)


def decode(payload):
    """Message from payload bytes; raises DecodeError (never anything else) if invalid."""
    n = len(payload)
    if n < HEADER_SIZE:
        raise DecodeError("short", "%d bytes, header needs %d" % (n, HEADER_SIZE))
    version, msg_type, seq = struct.unpack_from(HEADER_FORMAT, payload, 0)
    schema = SCHEMAS.get(msg_type)
    if schema is None:
        raise DecodeError("unknown_type", "type 0x%02X" % msg_type, msg_type, seq)
    if version != PROTOCOL_VERSION and msg_type not in FROZEN:
        raise DecodeError("version", "version %d, expected %d" % (version, PROTOCOL_VERSION),
                          msg_type, seq)
    fields = {}
    pos = HEADER_SIZE
    for name, code in schema[1]:
        if code == STR:
            if pos >= n:
                raise DecodeError("length", "%s truncated at %s" % (schema[0], name), msg_type, seq)
            ln = payload[pos]
            pos += 1
            if pos + ln > n:
                raise DecodeError("length", "%s truncated at %s" % (schema[0], name), msg_type, seq)
            try:
                fields[name] = bytes(payload[pos:pos + ln]).decode("utf-8")
            except Exception:
                raise DecodeError("string", "%s.%s is not UTF-8" % (schema[0], name), msg_type, seq)
            pos += ln
        else:
            size = struct.calcsize("<" + code)
            if pos + size > n:
                raise DecodeError("length", "%s truncated at %s" % (schema[0], name), msg_type, seq)
            fields[name] = struct.unpack_from("<" + code, payload, pos)[0]
            pos += size
    if pos != n:
        raise DecodeError("length", "%s has %d extra bytes" % (schema[0], n - pos), msg_type, seq)
    return Message(msg_type, seq, fields, version)


class MessageDecoder:
    """decode() that never raises: invalid payloads return None and are counted.

    errors: total; by_kind: {kind: count}; last_error: the latest DecodeError.
    """

    def __init__(self):
        self.messages = 0
        self.errors = 0
        self.by_kind = {}
        self.last_error = None

    def decode(self, payload):
        try:
            msg = decode(payload)
        except DecodeError as e:
            self.errors += 1
            self.by_kind[e.kind] = self.by_kind.get(e.kind, 0) + 1
            self.last_error = e
            return None
        self.messages += 1
        return msg
