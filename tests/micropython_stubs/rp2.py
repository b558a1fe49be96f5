"""Stand-in for MicroPython's ``rp2`` module: a tiny asm_pio that encodes the DSL the
firmware generates, and a StateMachine that records put/exec/active instead of running.

The encoder is independent of adafruit_pioasm, so a test can check that the program
the board would load equals the words the emulator runs.
"""

from machine import LOG

block = 1
noblock = 0
pins = 0
x = 1
y = 2
null = 3
isr = 6
osr = 7
x_dec = 2
y_dec = 4
not_x = 1
not_y = 3


class PIO:
    OUT_LOW = 0
    OUT_HIGH = 1
    SHIFT_LEFT = 0
    SHIFT_RIGHT = 1
    JOIN_NONE = 0
    JOIN_TX = 1
    JOIN_RX = 2


class _Emit:
    def __init__(self):
        self.words = []
        self.labels = {}
        self.fixups = []
        self.wrap_target_at = 0
        self.wrap_at = None


def asm_pio(**kw):
    """Decorator: run the DSL function once and return its program (words, labels, wrap, kw)."""

    def dec(f):
        e = _Emit()

        def label(name):
            e.labels[name] = len(e.words)

        def wrap_target():
            e.wrap_target_at = len(e.words)

        def wrap():
            e.wrap_at = len(e.words) - 1

        def pull(blk=block):
            e.words.append(0x8080 | (blk << 5))

        def out(dest, n):
            e.words.append(0x6000 | (dest << 5) | (n & 31))

        def mov(dest, src):
            e.words.append(0xA000 | (dest << 5) | src)

        def jmp(a, b=None):
            cond, target = (0, a) if b is None else (a, b)
            e.fixups.append((len(e.words), target))
            e.words.append(cond << 5)

        g = f.__globals__
        saved = {}
        for name, fn in (("label", label), ("wrap_target", wrap_target), ("wrap", wrap),
                         ("pull", pull), ("out", out), ("mov", mov), ("jmp", jmp)):
            saved[name] = g.get(name)
            g[name] = fn
        for k, v in (("block", block), ("noblock", noblock), ("pins", pins), ("x", x),
                     ("y", y), ("null", null), ("isr", isr), ("osr", osr), ("x_dec", x_dec)):
            saved[k] = g.get(k)
            g[k] = v
        try:
            f()
        finally:
            for k in saved:
                g[k] = saved[k]
        for at, target in e.fixups:
            e.words[at] |= e.labels[target]
        return {"words": e.words, "wrap_target": e.wrap_target_at, "wrap": e.wrap_at, "kw": kw}

    return dec


class StateMachine:
    """Records actions; ``fifo`` holds the words put and not yet 'consumed' by a test."""

    def __init__(self, sm_id, program, freq=-1, out_base=None, **kw):
        self.id = sm_id
        self.program = program
        self.freq = freq
        self.out_base = out_base.id if out_base is not None else None
        self.fifo = []
        LOG.append(("sm_init", sm_id, freq, self.out_base))

    def active(self, v=None):
        if v is not None:
            LOG.append(("sm_active", self.id, v))

    def put(self, word):
        self.fifo.append(word)
        LOG.append(("sm_put", self.id, word))

    def tx_fifo(self):
        return len(self.fifo)

    def exec(self, instr):
        if instr == "pull(noblock)" and self.fifo:
            self.fifo.pop(0)
        LOG.append(("sm_exec", self.id, instr))

    def restart(self):
        LOG.append(("sm_restart", self.id))
