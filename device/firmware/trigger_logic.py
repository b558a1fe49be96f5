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
optional (the Pico's hardware.py has them, the twin's hw does not):
  fire_at(trigger_id, lines_mask, pulse_us, strobe_delay_us, strobe_width_us, due_us) -> int or None
      queue a trigger whose edge is at due_us (the PIO counts the period, not this loop);
      returns the edge time, or None if it cannot be queued yet (asked again next poll)
  lead_us                    how long before due_us fire_at may be called
  fault() -> (code, text) or None    a hardware fault input; latched as a FAULT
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

    def __init__(self, hw, clock_us, firmware_version="0.1.0", build_id="dev", n_lines=2, n_pwm=2,
                 host_timeout_us=0):
        self.hw = hw
        self.clock_us = clock_us
        self.host_timeout_us = host_timeout_us  # 0: off; else armed + silent that long -> FAULT 2
        self._fire_at = getattr(hw, "fire_at", None)
        self._lead_us = getattr(hw, "lead_us", 0)
        self._hw_fault = getattr(hw, "fault", None)
        self._scheduled = []  # (edge_us, trigger_id) handed to fire_at, reported once the edge passed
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
        self._last_rx = clock_us()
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
        self._last_rx = self.clock_us()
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
        now = self.clock_us()
        self._check_faults(now)
        out = self._pending
        self._pending = []
        if self._scheduled:
            self._release(now, out)
        if not self.armed:
            return out
        if self._fire_at is not None:
            self._poll_queued(now, out)
            return out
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
        due = None
        if self.armed and self.running:
            due = self._due(self._k) - self._lead_us
        elif self.armed and self._burst_left > 0:
            due = self._burst_due - self._lead_us
        if self._scheduled and (due is None or self._scheduled[0][0] < due):
            due = self._scheduled[0][0]
        return due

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
        if self._scheduled:  # report what already fired; the rest never will, reuse their ids
            now = self.clock_us()
            self._release(now, self._pending)
            if self._scheduled:
                self.next_trigger_id = self._scheduled[0][1]
                self._scheduled = []

    def _check_faults(self, now):
        """Host silence while armed, or the hardware's fault input, latch a fault."""
        if self.fault != c.FAULT_NONE:
            return
        if self.host_timeout_us and self.armed and now - self._last_rx > self.host_timeout_us:
            self.raise_fault(c.FAULT_WATCHDOG, "host silent for %d ms" % ((now - self._last_rx) // 1000))
        elif self._hw_fault is not None:
            f = self._hw_fault()
            if f is not None:
                self.raise_fault(f[0], f[1])

    def _release(self, now, out):
        """Move events of queued triggers whose edge has passed to ``out``, in order."""
        while self._scheduled and self._scheduled[0][0] <= now:
            edge, tid = self._scheduled.pop(0)
            out.append(self._event(tid, edge))

    def _poll_queued(self, now, out):
        """Hand the next free-run slot or burst shot to hw.fire_at ahead of time."""
        if self.running:
            due = self._due(self._k)
        elif self._burst_left > 0:
            due = self._burst_due
        else:
            return
        if now < due - self._lead_us:
            return
        tid = self.next_trigger_id
        edge = self._fire_at(tid, self.lines_mask, self.pulse_us, self.strobe_delay_us,
                             self.strobe_width_us, due)
        if edge is None:
            return  # FIFO full or too far ahead: next poll
        self._take_id()
        self._scheduled.append((edge, tid))
        if self.running:
            k_next = ((edge - self._t0) * self.rate_mhz) // 1000000000 + 1
            if k_next < self._k + 1:
                k_next = self._k + 1
            self.overruns += k_next - self._k - 1
            self._k = k_next
        else:
            self._burst_left -= 1
            self._burst_due = edge + self.min_period_us()
        self._release(now, out)

    def _next_event_seq(self):
        seq = self._event_seq
        self._event_seq = (seq + 1) & 0xFFFF
        return seq

    def _ack(self, msg):
        return c.encode(c.ACK, msg.seq)

    def _nack(self, seq, reason, request_type):
        return c.encode(c.NACK, seq, reason=reason, request_type=request_type & 0xFF)

    def _take_id(self):
        tid = self.next_trigger_id
        self.next_trigger_id = tid + 1 if tid < 0xFFFFFFFF else 1
        return tid

    def _event(self, tid, t):
        return c.encode(c.TRIGGER_EVENT, self._next_event_seq(), trigger_id=tid, controller_us=t,
                        strobe_delay_us=self.strobe_delay_us, strobe_width_us=self.strobe_width_us,
                        lines_mask=self.lines_mask)

    def _trigger(self, now):
        tid = self._take_id()
        t = self.hw.fire(tid, self.lines_mask, self.pulse_us, self.strobe_delay_us, self.strobe_width_us)
        if t is None:
            t = now
        self._last_edge = t
        return self._event(tid, t)

    def _busy(self):
        return self.running or self._burst_left > 0 or len(self._scheduled) > 0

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
        event = self._trigger(now)  # at once, even with fire_at: ACK and event come back together
        self._burst_left = count - 1
        self._burst_due = (self._last_edge if self._fire_at is not None else now) + self.min_period_us()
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
