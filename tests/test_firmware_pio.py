"""The trigger waveform PIO program, assembled by adafruit_pioasm from pio_programs.WAVEFORM
and run cycle by cycle in rp2040-pio-emulator at the firmware's PIO clock (5 MHz: 0.2 us).

The FIFO words come from the firmware's own code (pio_programs / hardware.py over the
machine/rp2 stand-ins), so what is checked is what the board would be fed.
"""

import sys
from collections import deque
from pathlib import Path

import pytest

adafruit_pioasm = pytest.importorskip("adafruit_pioasm")
pioemu = pytest.importorskip("pioemu")

from device.firmware import pio_programs as pp  # noqa: E402

BASE = 2  # GP2..GP5 lines, GP6 strobe
LINE0, LINE1, STROBE = 1 << BASE, 1 << (BASE + 1), 1 << (BASE + pp.STROBE_BIT)
PROGRAM = adafruit_pioasm.Program(pp.WAVEFORM)


def edges(words, max_cycles):
    """{pin mask: [(cycle, level)]} for each pin change, plus the final pin values."""
    state = pioemu.State(transmit_fifo=deque(words))
    changes = []
    last = None
    for before, after in pioemu.emulate(
            list(PROGRAM.assembled), initial_state=state, out_base=BASE, out_count=pp.PATTERN_BITS,
            stop_when=lambda op, s: s.clock > max_cycles, shift_osr_right=True,
            wrap_target=PROGRAM.pio_kwargs["wrap_target"], wrap_top=PROGRAM.pio_kwargs["wrap"]):
        if after.pin_values != before.pin_values:
            changes.append((before.clock, before.pin_values, after.pin_values))
        last = after
    out = {}
    for pin in (LINE0, LINE1, STROBE):
        out[pin] = [(cyc, 1 if new & pin else 0) for cyc, old, new in changes if (old ^ new) & pin]
    return out, last


def us(n):
    return pp.us_to_cycles(n)


def test_both_lines_rise_and_fall_on_the_same_cycle_with_exact_pulse_width():
    words, _ = pp.trigger_words(us(10), 0b11, us(120), 0, 0)
    e, _ = edges(words, 2000)
    assert e[LINE0] == e[LINE1]
    (rise, hi), (fall, lo) = e[LINE0]
    assert (hi, lo) == (1, 0)
    assert fall - rise == us(120)  # exact; the spec allows one cycle
    assert e[STROBE] == []


def test_strobe_brackets_the_exposure_window_by_its_margins():
    camera_latency_us, exposure_us, margin_us = 40, 500, 15
    delay, width = camera_latency_us - margin_us, exposure_us + 2 * margin_us
    words, _ = pp.trigger_words(us(10), 0b11, us(100), us(delay), us(width))
    e, _ = edges(words, 10000)
    rise = e[LINE0][0][0]
    exposure_start, exposure_end = rise + us(camera_latency_us), rise + us(camera_latency_us + exposure_us)
    (s_on, _), (s_off, _) = e[STROBE]
    assert exposure_start - s_on == us(margin_us)
    assert s_off - exposure_end == us(margin_us)


def test_only_the_enabled_line_pulses():
    words, _ = pp.trigger_words(us(5), 0b10, us(50), 0, 0)
    e, _ = edges(words, 1000)
    assert e[LINE0] == [] and len(e[LINE1]) == 2


def test_empty_fifo_leaves_every_output_low():
    words, total = pp.trigger_words(us(5), 0b11, us(50), us(10), us(100))
    e, last = edges(words, total + 500)  # run far past the last word: the machine stalls at pull
    assert last.pin_values & (LINE0 | LINE1 | STROBE) == 0
    assert last.program_counter == 0  # waiting in `pull block`


@pytest.fixture()
def stub_hardware(monkeypatch):
    stubs = Path(__file__).parent / "micropython_stubs"
    monkeypatch.syspath_prepend(str(stubs))
    for name in ("machine", "rp2", "device.firmware.hardware"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    import time as _time
    monkeypatch.setattr(_time, "ticks_us", lambda: 0, raising=False)
    monkeypatch.setattr(_time, "ticks_diff", lambda a, b: a - b, raising=False)
    from device.firmware import hardware
    yield hardware
    for name in ("machine", "rp2", "device.firmware.hardware"):
        sys.modules.pop(name, None)


def test_free_run_rate_counted_by_the_pio(stub_hardware):
    """ControllerLogic + hardware.py queue a 1 kHz free-run; the PIO fed those exact words
    raises the lines every 5000 cycles and the reported edge times agree with the emulator."""
    from device.firmware.trigger_logic import ControllerLogic
    from protocol import controller as c
    clock = [1000]
    hw = stub_hardware.PicoHardware(lambda: clock[0])
    logic = ControllerLogic(hw, lambda: clock[0])
    for req in (c.encode(c.CONFIGURE_LINES, 1, lines_mask=3, pulse_us=200),
                c.encode(c.SET_STROBE, 2, delay_us=20, width_us=300), c.encode(c.ARM, 3),
                c.encode(c.START_RATE, 4, rate_mhz=1000000)):
        assert logic.handle(req)[0][1] == c.ACK
    fed, events = [], []
    for _ in range(40):  # the loop polls every 250 us; the PIO consumes the FIFO in between
        events += [c.decode(p) for p in logic.poll()]
        fed += hw.sm.fifo
        del hw.sm.fifo[:]
        clock[0] += 250
    e, _ = edges(fed, us(12000))
    rises = [cyc for cyc, level in e[LINE0] if level]
    assert len(rises) >= 9
    assert {b - a for a, b in zip(rises[1:], rises[2:])} == {us(1000)}  # the first starts from idle
    stamps = [ev["controller_us"] for ev in events]
    # emulator cycle 0 is the put of the first word at the START_RATE poll (clock 1000)
    assert [s - stamps[1] for s in stamps[1:6]] == [1000 * k for k in range(5)]
    assert [(r - rises[1]) // 5 for r in rises[1:6]] == [1000 * k for k in range(5)]
    assert logic.overruns == 0
    strobe = e[STROBE]
    assert strobe[0][0] - rises[0] == us(20) and strobe[1][0] - strobe[0][0] == us(300)
