"""Serial framing for the trigger controller: COBS + CRC-16/CCITT-FALSE, 0x00 delimits.

A frame on the wire is ``COBS(payload + crc16(payload).to_bytes(2, "big")) + b"\\x00"``.
COBS removes every zero byte from the body, so 0x00 only ever appears as the
delimiter and a receiver can resynchronise at the next 0x00 after any garbage.

This module runs unchanged under MicroPython (the Pico firmware) and CPython:
only bytes/bytearray and plain classes, no typing, dataclasses or numpy.
"""

DELIMITER = 0
MAX_PAYLOAD = 512  # bytes; longer frames are dropped and counted as too_long


def _make_crc_table():
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            if c & 0x8000:
                c = ((c << 1) ^ 0x1021) & 0xFFFF
            else:
                c = (c << 1) & 0xFFFF
        table.append(c)
    return table


_CRC_TABLE = _make_crc_table()


def crc16(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

    Check value: crc16(b"123456789") == 0x29B1.
    """
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


def cobs_encode(data):
    """COBS-encode ``data`` (no trailing delimiter); the result holds no 0x00."""
    out = bytearray(b"\x01")
    code_idx = 0
    code = 1
    for b in data:
        if b == 0:
            out[code_idx] = code
            code_idx = len(out)
            out.append(1)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_idx] = code
                code_idx = len(out)
                out.append(1)
                code = 1
    out[code_idx] = code
    return bytes(out)


def cobs_decode(data):
    """Inverse of cobs_encode (input without delimiter); raises ValueError if malformed."""
    data = bytes(data)
    if data.find(b"\x00") >= 0:
        raise ValueError("zero byte inside COBS frame")
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        end = i + code
        if end > n:
            raise ValueError("COBS block runs past end of frame")
        out.extend(data[i + 1:end])
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def encode_frame(payload):
    """One complete wire frame for ``payload``, delimiter included."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError("payload of %d bytes exceeds MAX_PAYLOAD %d" % (len(payload), MAX_PAYLOAD))
    crc = crc16(payload)
    body = bytes(payload) + bytes((crc >> 8, crc & 0xFF))
    return cobs_encode(body) + b"\x00"


def max_encoded_size(max_payload):
    """Longest COBS body (without delimiter) a payload of max_payload bytes can produce."""
    n = max_payload + 2
    return n + n // 254 + 1


class FrameDecoder:
    """Streaming decoder: feed() arbitrary chunks, get back the complete, valid payloads.

    It never raises on bad input: a frame with bad COBS, a bad CRC (or too short to
    hold one), or longer than max_payload is dropped, counted, and decoding resumes
    after the next delimiter. Empty frames (0x00 0x00) are ignored silently: a
    sender may send a lone delimiter to resynchronise the receiver.

    Counters: frames (good), errors (all bad), bad_cobs, bad_crc, too_long.
    """

    def __init__(self, max_payload=MAX_PAYLOAD):
        self.max_payload = max_payload
        self._max_body = max_encoded_size(max_payload)
        self._buf = bytearray()
        self._overflow = False
        self.frames = 0
        self.errors = 0
        self.bad_cobs = 0
        self.bad_crc = 0
        self.too_long = 0

    def feed(self, data):
        """Consume a chunk of bytes; return a list of the payloads it completed."""
        out = []
        data = bytes(data)
        start = 0
        n = len(data)
        while start < n:
            idx = data.find(b"\x00", start)
            if idx < 0:
                self._append(data[start:])
                break
            self._append(data[start:idx])
            payload = self._end_frame()
            if payload is not None:
                out.append(payload)
            start = idx + 1
        return out

    def reset(self):
        """Forget a partial frame (e.g. after the link was reopened)."""
        self._buf = bytearray()
        self._overflow = False

    def counters(self):
        return {
            "frames": self.frames,
            "errors": self.errors,
            "bad_cobs": self.bad_cobs,
            "bad_crc": self.bad_crc,
            "too_long": self.too_long,
        }

    def _append(self, piece):
        if self._overflow or not piece:
            return
        if len(self._buf) + len(piece) > self._max_body:
            self._overflow = True
            self._buf = bytearray()
            return
        self._buf.extend(piece)

    def _end_frame(self):
        if self._overflow:
            self._overflow = False
            self.errors += 1
            self.too_long += 1
            return None
        if not self._buf:
            return None
        body = self._buf
        self._buf = bytearray()
        try:
            raw = cobs_decode(body)
        except ValueError:
            self.errors += 1
            self.bad_cobs += 1
            return None
        if len(raw) < 2:
            self.errors += 1
            self.bad_crc += 1
            return None
        payload = raw[:-2]
        if len(payload) > self.max_payload:
            self.errors += 1
            self.too_long += 1
            return None
        if crc16(payload) != ((raw[-2] << 8) | raw[-1]):
            self.errors += 1
            self.bad_crc += 1
            return None
        self.frames += 1
        return payload
