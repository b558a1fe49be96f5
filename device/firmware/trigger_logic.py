"""The trigger/strobe controller's state machine, as pure logic (no hardware, no I/O).

The Pico firmware wraps it with its PIO/PWM hardware and the USB CDC link; the
simulated twin (hil_sim/trigger_twin.py) wraps the very same code with a pty, so
the host talks to one implementation of the protocol, real or simulated.

``hw`` provides:
  fire(trigger_id, lines_mask, pulse_us, strobe_delay_us, strobe_width_us) -> int or None
      pulse the enabled camera lines together and the strobe after its delay;
      returns the controller-clock microsecond of the edge (None: logic uses clock_us()).
  set_pwm(channel, level)    LED dimming, level 0..65535
  safe_state()               trigger lines and strobe low (called on DISARM and on faults)
``clock_us()`` returns the controller's monotonic microsecond clock (u64; on the
RP2040 read the 64-bit timer, not ticks_us, which wraps).

MicroPython-compatible: no typing, dataclasses, f-strings or numpy.
"""

from protocol import controller as c

MAX_PULSE_US = 100000
MAX_STROBE_DELAY_US = 1000000
MAX_STROBE_WIDTH_US = 100000
MAX_RATE_MHZ = 1000000  # 1 kHz
MAX_BURST = 1000
MIN_GAP_US = 100  # idle time between the end of one trigger and the next


class ControllerLogic:
    """handle(payload) -> list of reply payloads; poll() -> list of async payloads.

    Not thread-safe: the caller serialises handle() and poll() (the firmware has
    one loop; the twin holds a lock).
    """

    def __init__(self, hw, clock_us, firmware_version="0.1.0", build_id="dev", n_lines=2, n_pwm=2):
        self.hw = hw
        self.clock_us = clock_us
        self.firmware_version = firmware_version
        self.build_id = build_id
        self.n_lines = n_lines
        self.n_pwm = n_pwm
        self.lines_mask = (1 << n_lines) - 1
        self.pulse_us = 100
        self.strobe_delay_us = 0
        self.strobe_width_us = 0
        self.armed = False
        self.running = False
        self.rate_mhz = 0
        self.fault = c.FAULT_NONE
        self.next_trigger_id = 1
        self.overruns = 0  # free-run slots skipped because poll() came too late
        self.internal_errors = 0
        self.decoder = c.MessageDecoder()
        self._event_seq = 0
        self._pending = []  # async payloads waiting for the next poll()
        self._t0 = 0  # free-run: slot k is due at t0 + k * 1e9 // rate_mhz
        self._k = 0
        self._burst_left = 0
        self._burst_due = 0
        self._handlers = {
            c.HELLO: self._hello,
            c.CONFIGURE_LINES: self._configure_lines,
            c.SET_STROBE: self._set_strobe,
            c.SET_DIMMING: self._set_dimming,
            c.ARM: self._arm,
            c.DISARM: self._disarm,
            c.FIRE: self._fire_cmd,
            c.START_RATE: self._start_rate,
            c.STOP: self._stop,
            c.GET_STATUS: self._status,
        }

    # ---- entry points -------------------------------------------------
    def handle(self, payload):
        """Process one request payload; return the reply payloads (and any event it caused)."""
        msg = self.decoder.decode(payload)
        if msg is None:
            e = self.decoder.last_error
            if e.seq is None:
                return []  # no readable header: nothing to answer
            reason = c.NACK_BAD_LENGTH
            if e.kind == "unknown_type":
                reason = c.NACK_UNKNOWN_TYPE
            elif e.kind == "version":
                reason = c.NACK_BAD_VERSION
            return [self._nack(e.seq, reason, e.msg_type)]
        handler = self._handlers.get(msg.type)
        if handler is None:  # a reply or event type sent to the controller
            return [self._nack(msg.seq, c.NACK_UNKNOWN_TYPE, msg.type)]
        try:
            return handler(msg)
        except Exception as ex:  # keep the firmware loop alive, report it
            self.internal_errors += 1
            self.raise_fault(c.FAULT_INTERNAL, "%s: %s" % (msg.name, ex))
            return [self._nack(msg.seq, c.NACK_INTERNAL, msg.type)]

    def poll(self):
        """Fire free-run/burst triggers that are due; return async payloads to send."""
        out = self._pending
        self._pending = []
        if not self.armed:
            return out
        now = self.clock_us()
        if self.running:
            if now >= self._due(self._k):
                out.append(self._trigger(now))
                # next slot strictly after now; slots we slept through are skipped
                k_next = ((now - self._t0) * self.rate_mhz) // 1000000000 + 1
                if k_next < self._k + 1:
                    k_next = self._k + 1
                self.overruns += k_next - self._k - 1
                self._k = k_next
        elif self._burst_left > 0 and now >= self._burst_due:
            out.append(self._trigger(now))
            self._burst_left -= 1
            self._burst_due = now + self.min_period_us()
        return out

    def next_due_us(self):
        """Controller time of the next scheduled trigger, or None (lets a loop sleep)."""
        if self._pending:
            return 0
        if not self.armed:
            return None
        if self.running:
            return self._due(self._k)
        if self._burst_left > 0:
            return self._burst_due
        return None

    def raise_fault(self, code, text):
        """Latch a fault: outputs to safe state, disarm, report FAULT on the next poll()."""
        self.fault = code
        self._halt()
        self._pending.append(c.encode(c.FAULT, self._next_event_seq(), code=code, text=text[:255]))

    def min_period_us(self):
        """Shortest trigger period the current pulse and strobe settings allow."""
        busy = self.pulse_us
        if self.strobe_width_us:
            busy = max(busy, self.strobe_delay_us + self.strobe_width_us)
        return busy + MIN_GAP_US

    # ---- helpers --------------------------------------------------------
    def _due(self, k):
        return self._t0 + (k * 1000000000) // self.rate_mhz

    def _halt(self):
        self.armed = False
        self.running = False
        self._burst_left = 0
        self.hw.safe_state()

    def _next_event_seq(self):
        seq = self._event_seq
        self._event_seq = (seq + 1) & 0xFFFF
        return seq

    def _ack(self, msg):
        return c.encode(c.ACK, msg.seq)

    def _nack(self, seq, reason, request_type):
        return c.encode(c.NACK, seq, reason=reason, request_type=request_type & 0xFF)

    def _trigger(self, now):
        tid = self.next_trigger_id
        self.next_trigger_id = tid + 1 if tid < 0xFFFFFFFF else 1
        t = self.hw.fire(tid, self.lines_mask, self.pulse_us, self.strobe_delay_us, self.strobe_width_us)
        if t is None:
            t = now
        return c.encode(c.TRIGGER_EVENT, self._next_event_seq(), trigger_id=tid, controller_us=t,
                        strobe_delay_us=self.strobe_delay_us, strobe_width_us=self.strobe_width_us,
                        lines_mask=self.lines_mask)

    def _busy(self):
        return self.running or self._burst_left > 0

    def _period_ok(self, min_period):
        """While free-running, new settings must still fit in the running period."""
        return not self.running or (1000000000 // self.rate_mhz) >= min_period

    # ---- request handlers ---------------------------------------------
    def _hello(self, msg):
        return [c.encode(c.HELLO_REPLY, msg.seq, protocol=c.PROTOCOL_VERSION,
                         firmware=self.firmware_version, build=self.build_id)]

    def _configure_lines(self, msg):
        mask = msg["lines_mask"]
        pulse = msg["pulse_us"]
        if mask >> self.n_lines or not 1 <= pulse <= MAX_PULSE_US:
            return [self._nack(msg.seq, c.NACK_BAD_ARGUMENT, msg.type)]
        old = (self.lines_mask, self.pulse_us)
        self.lines_mask, self.pulse_us = mask, pulse
        if not self._period_ok(self.min_period_us()):
            self.lines_mask, self.pulse_us = old
            return [self._nack(msg.seq, c.NACK_BAD_ARGUMENT, msg.type)]
        return [self._ack(msg)]

    def _set_strobe(self, msg):
        delay = msg["delay_us"]
        width = msg["width_us"]
        if delay > MAX_STROBE_DELAY_US or width > MAX_STROBE_WIDTH_US:
            return [self._nack(msg.seq, c.NACK_BAD_ARGUMENT, msg.type)]
        old = (self.strobe_delay_us, self.strobe_width_us)
        self.strobe_delay_us, self.strobe_width_us = delay, width
        if not self._period_ok(self.min_period_us()):
            self.strobe_delay_us, self.strobe_width_us = old
            return [self._nack(msg.seq, c.NACK_BAD_ARGUMENT, msg.type)]
        return [self._ack(msg)]

    def _set_dimming(self, msg):
        if msg["channel"] >= self.n_pwm:
            return [self._nack(msg.seq, c.NACK_BAD_ARGUMENT, msg.type)]
        self.hw.set_pwm(msg["channel"], msg["level"])
        return [self._ack(msg)]

    def _arm(self, msg):
        if self.fault != c.FAULT_NONE:
            return [self._nack(msg.seq, c.NACK_FAULTED, msg.type)]
        self.armed = True
        return [self._ack(msg)]

    def _disarm(self, msg):
        self.fault = c.FAULT_NONE
        self._halt()
        return [self._ack(msg)]

    def _fire_cmd(self, msg):
        if self.fault != c.FAULT_NONE:
            return [self._nack(msg.seq, c.NACK_FAULTED, msg.type)]
        if not self.armed:
            return [self._nack(msg.seq, c.NACK_NOT_ARMED, msg.type)]
        if self._busy():
            return [self._nack(msg.seq, c.NACK_BUSY, msg.type)]
        count = msg["count"]
        if not 1 <= count <= MAX_BURST:
            return [self._nack(msg.seq, c.NACK_BAD_ARGUMENT, msg.type)]
        now = self.clock_us()
        event = self._trigger(now)
        self._burst_left = count - 1
        self._burst_due = now + self.min_period_us()
        return [self._ack(msg), event]

    def _start_rate(self, msg):
        if self.fault != c.FAULT_NONE:
            return [self._nack(msg.seq, c.NACK_FAULTED, msg.type)]
        if not self.armed:
            return [self._nack(msg.seq, c.NACK_NOT_ARMED, msg.type)]
        if self._burst_left > 0:
            return [self._nack(msg.seq, c.NACK_BUSY, msg.type)]
        rate = msg["rate_mhz"]
        if not 1 <= rate <= MAX_RATE_MHZ or 1000000000 // rate < self.min_period_us():
            return [self._nack(msg.seq, c.NACK_BAD_ARGUMENT, msg.type)]
        self.rate_mhz = rate
        self.running = True
        self._t0 = self.clock_us()  # first trigger on the next poll()
        self._k = 0
        return [self._ack(msg)]

    def _stop(self, msg):
        self.running = False
        self._burst_left = 0
        return [self._ack(msg)]

    def _status(self, msg):
        return [c.encode(c.STATUS, msg.seq, armed=1 if self.armed else 0,
                         running=1 if self._busy() else 0,
                         next_trigger_id=self.next_trigger_id,
                         controller_us=self.clock_us(), fault=self.fault)]
