"""Simulated trigger/strobe controller: the firmware's own ControllerLogic behind a pty.

The driver opens ``twin.port`` with pyserial exactly as it opens the Pico's
/dev/ttyACM0; the bytes are framed and handled by device.firmware.trigger_logic,
so the twin cannot drift from the firmware. ``port`` is a stable symlink (like
/dev/serial/by-id/...): unplug() and replug() model the USB cable, and a replug
is a power cycle (disarmed, default settings, trigger ids from 1 again). The
inject_* methods make the faults the driver must survive. The simulated cameras expose only
when the twin fires: ``on_fire(trigger_id, t_us, lines_mask, strobe_delay_us,
strobe_width_us)`` is called at each trigger (keep it quick: it runs on the
twin's reader or poll thread, with the twin's lock held).
"""

import logging
import threading
import time

from device.firmware.trigger_logic import ControllerLogic
from hil_sim.pty_link import PtyLink, PtyTwin
from protocol import controller as c
from protocol import framing

log = logging.getLogger(__name__)

DEFAULT_CLOCK_OFFSET_US = 7_777_000_000  # the controller clock is not the host clock


class _TwinHardware:
    """The hw object ControllerLogic drives: records outputs, calls on_fire."""

    def __init__(self, twin):
        self._twin = twin

    def fire(self, trigger_id, lines_mask, pulse_us, strobe_delay_us, strobe_width_us):
        twin = self._twin
        t_us = twin.clock_us()
        twin.fired += 1
        twin.last_fire = (trigger_id, t_us, lines_mask, pulse_us, strobe_delay_us, strobe_width_us)
        if twin.on_fire is not None:
            try:
                twin.on_fire(trigger_id, t_us, lines_mask, strobe_delay_us, strobe_width_us)
            except Exception:
                twin.on_fire_errors += 1
                log.exception("trigger twin: on_fire callback failed")
        return t_us

    def set_pwm(self, channel, level):
        self._twin.pwm[channel] = level

    def safe_state(self):
        self._twin.safe_state_count += 1


class TriggerControllerTwin(PtyTwin):
    """A running twin; ``port`` is the device path to open. Call close() when done."""

    def __init__(self, on_fire=None, clock_offset_us=DEFAULT_CLOCK_OFFSET_US,
                 firmware_version="0.1.0", build_id="twin", n_lines=2, n_pwm=2):
        self.on_fire = on_fire
        self.fired = 0
        self.last_fire = None
        self.on_fire_errors = 0
        self.pwm = {}
        self.safe_state_count = 0
        self._offset_us = clock_offset_us
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._closed = False
        self._corrupt_next = 0
        self._bad_crc_next = 0
        self._drop_replies = 0
        self._logic_args = dict(firmware_version=firmware_version, build_id=build_id, n_lines=n_lines, n_pwm=n_pwm)
        self._power_on()
        self._link = PtyLink(self._on_bytes, name="trigger-controller")
        self._poller = threading.Thread(target=self._poll_loop, name="trigger-twin-poll", daemon=True)
        self._poller.start()

    @property
    def decoder_errors(self):
        """Corrupt frames the twin received from the driver."""
        return self._decoder.errors

    def clock_us(self):
        """The controller's microsecond clock: monotonic, offset from the host's."""
        return time.monotonic_ns() // 1000 + self._offset_us

    # ---- fault injection (tests) ---------------------------------------
    def inject_corrupt_next_frame(self, n=1):
        """Flip a byte in the next n frames the twin sends (the driver must count and drop them)."""
        with self._lock:
            self._corrupt_next += n

    def inject_bad_crc_next_frame(self, n=1):
        """Send the next n frames with valid COBS but a wrong CRC (only the CRC check can catch them)."""
        with self._lock:
            self._bad_crc_next += n

    def inject_unexpected_reply(self, seq=0, msg_type=c.ACK):
        """Send a reply nobody asked for: by default an ACK for seq 0, which the driver never uses."""
        with self._lock:
            self._send([c.encode(msg_type, seq)])

    def inject_drop_next_reply(self, n=1):
        """Handle the next n requests but send no reply (the driver must time out)."""
        with self._lock:
            self._drop_replies += n

    def inject_fault(self, code, text):
        """Latch a controller fault as the firmware would (FAULT event, disarmed)."""
        with self._lock:
            self.logic.raise_fault(code, text)
        self._wake.set()

    # ---- lifecycle -------------------------------------------------------
    def unplug(self):
        """Pull the USB cable: the pty closes, the port path disappears, the controller loses power."""
        self._link.unplug()  # not under self._lock: the link joins its reader, which takes the lock
        with self._lock:
            self._power_on()  # what the controller will be when power returns

    def replug(self):
        """Plug the cable back in: a new pty behind the same port path, the controller freshly booted."""
        with self._lock:
            self._power_on()
        self._link.replug()
        self._wake.set()

    def close(self):
        """Stop the twin; the driver sees the device disappear."""
        self._closed = True
        self._wake.set()
        self._link.close()
        if threading.current_thread() is not self._poller:
            self._poller.join(timeout=2.0)

    # ---- internals -------------------------------------------------------
    def _power_on(self):
        """Boot state: fresh firmware logic (disarmed, defaults, ids from 1), outputs off, no pending faults."""
        self.logic = ControllerLogic(_TwinHardware(self), self.clock_us, **self._logic_args)
        self._decoder = framing.FrameDecoder()
        self.pwm = {}

    def _send(self, payloads):
        """Frame and write payloads; caller holds the lock so frames keep their order."""
        for p in payloads:
            frame = framing.encode_frame(p)
            if self._bad_crc_next > 0:
                self._bad_crc_next -= 1
                crc = framing.crc16(p) ^ 0x0001
                frame = framing.cobs_encode(p + bytes([crc >> 8, crc & 0xFF])) + b"\x00"
            elif self._corrupt_next > 0:
                self._corrupt_next -= 1
                b = bytearray(frame)
                i = len(b) // 2
                b[i] ^= 0x55 if b[i] != 0x55 else 0xAA
                frame = bytes(b)
            self._link.write(frame)

    def _on_bytes(self, data):
        for payload in self._decoder.feed(data):
            with self._lock:
                replies = self.logic.handle(payload)
                if self._drop_replies > 0 and replies:
                    self._drop_replies -= 1
                    replies = replies[1:]  # lose the reply, keep any event
                self._send(replies)
            self._wake.set()

    def _poll_loop(self):
        while not self._closed:
            with self._lock:
                events = self.logic.poll()
                self._send(events)
                due = self.logic.next_due_us()
                now = self.clock_us()
            wait = 0.05 if due is None else min(max(due - now, 0) / 1e6, 0.05)
            if wait > 0:
                self._wake.wait(wait)
                self._wake.clear()
