"""PIO program text and the FIFO words it consumes; shared by the board and the tests.

Decision: the program is plain pioasm text (``WAVEFORM``). The tests assemble it with
``adafruit_pioasm.assemble`` and run it in ``rp2040-pio-emulator``; on the board
``asm_pio_source()`` rewrites the same text, line by line, into MicroPython's
``@rp2.asm_pio`` DSL (hardware.py execs it), so one text is what is verified and
what is loaded. Only the handful of instructions used here are translated.

One state machine drives every camera line and the strobe with a single ``out pins``:
each 32-bit FIFO word is a segment ``hold << 5 | pattern`` (pattern bit i = line i,
bit 4 = strobe). All pins change on the same PIO cycle, the hold loop times the
segment, so the waveform never depends on the interpreter. A trigger is a few
segments: a low "lead" wait, then one segment per distinct edge, ending all low.
When the FIFO runs dry the machine stalls at ``pull`` with every pin low.

MicroPython-compatible: plain functions, no typing or f-strings.
"""

PIO_FREQ = 5000000  # 125 MHz / 25: an integer divider, so no fractional jitter; 0.2 us per cycle
PATTERN_BITS = 5  # lines 0..3 on consecutive GPIOs, then the strobe
STROBE_BIT = 4
HOLD_BITS = 32 - PATTERN_BITS
MAX_HOLD = (1 << HOLD_BITS) - 1
SEGMENT_OVERHEAD = 4  # cycles a segment costs beyond its hold count (out, out, jmp exit, pull)
MIN_SEGMENT = SEGMENT_OVERHEAD  # shortest segment: edges closer than this are spread apart
MAX_SEGMENT = MAX_HOLD + SEGMENT_OVERHEAD
FIFO_DEPTH = 8  # TX FIFO joined (FJOIN_TX): the machine never pushes back to the CPU

WAVEFORM = """
.program trigger_waveform
.wrap_target
    pull block
    out pins, 5
    out x, 27
hold:
    jmp x-- hold
.wrap
"""

def us_to_cycles(us, freq=PIO_FREQ):
    """Whole PIO cycles in ``us`` microseconds (exact at 5 MHz: 5 per us)."""
    return (us * freq + 500000) // 1000000


def cycles_to_us(cycles, freq=PIO_FREQ):
    return (cycles * 1000000) // freq


def segment_word(pattern, cycles):
    """FIFO word for one segment lasting ``cycles`` PIO cycles (MIN_SEGMENT..MAX_SEGMENT)."""
    if cycles < MIN_SEGMENT or cycles > MAX_SEGMENT:
        raise ValueError("segment of %d cycles out of range" % cycles)
    return ((cycles - SEGMENT_OVERHEAD) << PATTERN_BITS) | (pattern & 0x1F)


def trigger_segments(lines_mask, pulse_cycles, strobe_delay_cycles, strobe_width_cycles,
                     tail_cycles=MIN_SEGMENT):
    """[(pattern, cycles)] of one trigger from its rising edge; the last is all low for
    ``tail_cycles`` (a longer tail gives the CPU more time to queue the next trigger).

    Edges closer together than MIN_SEGMENT cycles are pushed later to MIN_SEGMENT apart.
    """
    strobe_on = strobe_width_cycles > 0
    times = [0, pulse_cycles]
    if strobe_on:
        times.append(strobe_delay_cycles)
        times.append(strobe_delay_cycles + strobe_width_cycles)
    times = sorted(set(times))
    segments = []
    placed = []
    for t in times:
        if placed and t < placed[-1] + MIN_SEGMENT:
            t = placed[-1] + MIN_SEGMENT
        placed.append(t)
    for i in range(len(times)):
        t = times[i]  # pattern is that of the nominal time, its start the placed one
        pattern = 0
        if t < pulse_cycles:
            pattern |= lines_mask & 0x0F
        if strobe_on and strobe_delay_cycles <= t < strobe_delay_cycles + strobe_width_cycles:
            pattern |= 1 << STROBE_BIT
        if i + 1 < len(times):
            cycles = placed[i + 1] - placed[i]
        else:
            cycles = max(tail_cycles, MIN_SEGMENT)
        segments.append((pattern, cycles))
    return segments


def trigger_words(lead_cycles, lines_mask, pulse_cycles, strobe_delay_cycles, strobe_width_cycles,
                  tail_cycles=MIN_SEGMENT):
    """(words, total_cycles) for one trigger whose rising edge comes ``lead_cycles`` after
    the previous trigger's words run out (or after the pull, when the machine was idle)."""
    if lead_cycles < MIN_SEGMENT:
        lead_cycles = MIN_SEGMENT
    words = [segment_word(0, lead_cycles)]
    total = lead_cycles
    for pattern, cycles in trigger_segments(lines_mask, pulse_cycles, strobe_delay_cycles,
                                            strobe_width_cycles, tail_cycles):
        words.append(segment_word(pattern, cycles))
        total += cycles
    return words, total


_ARG_MAP = {"block": "block", "noblock": "noblock", "pins": "pins", "x": "x", "y": "y",
            "null": "null", "osr": "osr", "isr": "isr", "x--": "x_dec", "y--": "y_dec",
            "!x": "not_x", "!y": "not_y"}


def asm_pio_source(text=WAVEFORM, name="program", decorator_args=""):
    """Python source of an ``@rp2.asm_pio`` function equivalent to ``text``.

    Translates the subset used here: labels, .wrap_target/.wrap, pull, out, jmp, set, mov.
    """
    body = []
    for raw in text.split("\n"):
        line = raw.split(";")[0].strip()
        if not line or line.startswith(".program"):
            continue
        if line == ".wrap_target":
            body.append("wrap_target()")
        elif line == ".wrap":
            body.append("wrap()")
        elif line.endswith(":"):
            body.append("label(%r)" % line[:-1])
        else:
            parts = line.replace(",", " ").split()
            op, args = parts[0], parts[1:]
            if op == "jmp":
                if len(args) == 1:
                    out = [repr(args[0])]
                else:
                    out = [_ARG_MAP[args[0]], repr(args[1])]
            else:
                out = [_ARG_MAP[a] if a in _ARG_MAP else a for a in args]
            body.append("%s(%s)" % (op, ", ".join(out)))
    lines = ["@rp2.asm_pio(%s)" % decorator_args, "def %s():" % name]
    for b in body:
        lines.append("    " + b)
    return "\n".join(lines) + "\n"
