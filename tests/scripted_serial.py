"""A byte-level fake serial port for driver tests, in the style of pymeasure's expected_protocol.

Each write must equal the next expected bytes; its scripted reply then becomes
readable, a few bytes per read so drivers are tested against split frames.
"""

import threading


class ScriptedSerial:
    """Each write must equal the next expected bytes; its scripted reply then becomes readable."""

    def __init__(self, script, initial=b"", chunk=3):
        self.script = list(script)
        self.written = []
        self._buf = bytearray(initial)
        self._cv = threading.Condition()
        self._chunk = chunk
        self.is_open = True

    def write(self, data):
        data = bytes(data)
        self.written.append(data)
        assert self.script, f"unexpected write {data.hex(' ')}"
        expected, reply = self.script.pop(0)
        assert data == expected, f"wrote {data.hex(' ')}, expected {expected.hex(' ')}"
        with self._cv:
            self._buf += reply
            self._cv.notify_all()
        return len(data)

    @property
    def in_waiting(self):
        return len(self._buf)

    def read(self, size=1):
        with self._cv:
            if not self._buf:
                self._cv.wait(0.05)
            n = min(size, self._chunk, len(self._buf))
            out = bytes(self._buf[:n])
            del self._buf[:n]
            return out

    def close(self):
        self.is_open = False
