"""The Pico's ``hw`` object for ControllerLogic: one PIO state machine, PWM, 64-bit clock.

Pins (see README.md): GP2..GP5 camera trigger lines 0..3, GP6 strobe MOSFET gate,
GP14/GP15 LED PWM channels 0/1, GP16 optional fault input (active low). The trigger
lines and the strobe are consecutive so one ``out pins, 5`` changes them on one PIO
cycle (pio_programs.py). Waveforms are queued ahead (fire_at), so free-run and burst
periods are counted by the PIO, not by the interpreter.

MicroPython-compatible; on CPython it runs only against tests/micropython_stubs.
"""

import machine
import rp2
import time

from protocol import controller as c

try:
    from device.firmware import pio_programs as pp
except ImportError:  # on the board every module sits in the root
    import pio_programs as pp

TRIGGER_BASE_PIN = 2
PWM_PINS = (14, 15)
PWM_FREQ = 20000  # above hearing, well above camera exposure flicker
FAULT_PIN = 16
LEAD_US = 200000  # how far ahead ControllerLogic may hand us a scheduled trigger
IDLE_MARGIN_US = 50  # a chain ending sooner than this may already have run dry
TAIL_US = 80  # all-low tail of each trigger (< the 100 us MIN_GAP_US the period keeps free)
PUT_LATENCY_CYCLES = 2  # idle machine: pull + out after put() before the lead segment runs


class Clock64:
    """Monotonic 64-bit microseconds from ``time.ticks_us`` (which wraps at 2**30 on the Pico).

    Call it at least every 2**29 us (about 9 minutes); the firmware loop calls it constantly.
    """

    def __init__(self, ticks_us=None, ticks_diff=None):
        self._ticks_us = ticks_us or time.ticks_us
        self._ticks_diff = ticks_diff or time.ticks_diff
        self._last = self._ticks_us()
        self._total = self._last

    def __call__(self):
        t = self._ticks_us()
        self._total += self._ticks_diff(t, self._last)
        self._last = t
        return self._total


class PicoHardware:
    """fire / fire_at / set_pwm / safe_state / fault for trigger_logic.ControllerLogic."""

    lead_us = LEAD_US

    def __init__(self, clock, base_pin=TRIGGER_BASE_PIN, pwm_pins=PWM_PINS, fault_pin=FAULT_PIN,
                 sm_id=0, freq=pp.PIO_FREQ):
        self.clock = clock
        self.freq = freq
        # Safe state before anything else: every waveform pin a low output.
        self._pins = [machine.Pin(base_pin + i, machine.Pin.OUT, value=0)
                      for i in range(pp.PATTERN_BITS)]
        ns = {"rp2": rp2}
        exec(pp.asm_pio_source(name="trigger_waveform", decorator_args=(
            "out_init=(rp2.PIO.OUT_LOW,) * %d, out_shiftdir=rp2.PIO.SHIFT_RIGHT, "
            "fifo_join=rp2.PIO.JOIN_TX" % pp.PATTERN_BITS)), ns)
        self._program = ns["trigger_waveform"]
        self.sm = rp2.StateMachine(sm_id, self._program, freq=freq, out_base=self._pins[0])
        self.sm.active(1)
        self._free_c = 0  # controller time, in PIO cycles, at which the queued words run out
        self._pwm = []
        for p in pwm_pins:
            pwm = machine.PWM(machine.Pin(p))
            pwm.freq(PWM_FREQ)
            pwm.duty_u16(0)
            self._pwm.append(pwm)
        self._fault_pin = None
        if fault_pin is not None:
            self._fault_pin = machine.Pin(fault_pin, machine.Pin.IN, machine.Pin.PULL_UP)

    def _cycles(self, us):
        return pp.us_to_cycles(us, self.freq)

    def _words(self, lead_cycles, lines_mask, pulse_us, strobe_delay_us, strobe_width_us):
        return pp.trigger_words(lead_cycles, lines_mask, self._cycles(pulse_us),
                                self._cycles(strobe_delay_us), self._cycles(strobe_width_us),
                                self._cycles(TAIL_US))

    def _room(self):
        return pp.FIFO_DEPTH - self.sm.tx_fifo()

    def fire_at(self, trigger_id, lines_mask, pulse_us, strobe_delay_us, strobe_width_us, due_us):
        """Queue a trigger whose rising edge is at ``due_us``; return the edge time, or None
        when it cannot be queued yet (FIFO full, or due too far ahead): ask again later.

        Time is kept in PIO cycles, so chained triggers land on exact cycles."""
        now_c = self._cycles(self.clock())
        if self._free_c > now_c + self._cycles(IDLE_MARGIN_US):
            start_c = self._free_c  # chained after queued words: exact PIO timing
        else:
            start_c = now_c + PUT_LATENCY_CYCLES  # idle: counted from the put
        lead = self._cycles(due_us) - start_c
        if lead < pp.MIN_SEGMENT:
            lead = pp.MIN_SEGMENT
        if lead > pp.MAX_SEGMENT:
            return None
        words, total = self._words(lead, lines_mask, pulse_us, strobe_delay_us, strobe_width_us)
        if self._room() < len(words):
            return None
        for w in words:
            self.sm.put(w)
        self._free_c = start_c + total
        return pp.cycles_to_us(start_c + lead, self.freq)

    def fire(self, trigger_id, lines_mask, pulse_us, strobe_delay_us, strobe_width_us):
        """Trigger as soon as possible (waits for FIFO room); return the edge time."""
        while True:
            t = self.fire_at(trigger_id, lines_mask, pulse_us, strobe_delay_us, strobe_width_us, 0)
            if t is not None:
                return t

    def set_pwm(self, channel, level):
        self._pwm[channel].duty_u16(level)

    def safe_state(self):
        """Strobe off, trigger lines low, queued waveforms dropped; LEDs keep their dimming."""
        sm = self.sm
        sm.active(0)
        while sm.tx_fifo():
            sm.exec("pull(noblock)")
        sm.exec("mov(pins, null)")
        sm.restart()
        sm.active(1)
        self._free_c = 0

    def fault(self):
        """(code, text) of a hardware fault seen on the fault input, else None."""
        if self._fault_pin is not None and self._fault_pin.value() == 0:
            return (c.FAULT_HARDWARE, "fault input GP%d low (strobe driver)" % FAULT_PIN)
        return None
