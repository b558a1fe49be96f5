"""Simulated GRBL 1.1 turntable controller behind a pty (byte-compatible with the real one).

What it models: the banner, line commands answered ``ok`` / ``error:N``, realtime
``?`` status reports (answered at once, position interpolated along a trapezoidal
profile), Ctrl-X soft reset, a 15-block planner (``ok`` as soon as a move is
queued, like GRBL), ``$$`` / ``$N=value`` settings that drive the motion model
($100 steps/deg, $110 max rate deg/min, $120 accel deg/s^2, $22 homing enable),
``$H`` homing (blocks until done, ends at 0), ``$X`` unlock, and the alarm lock at
power-up when homing is enabled. The X axis is the turntable in degrees.

G-code subset: G0 G1 G21 G90 G91 G94, F, N, X (Y/Z accepted and ignored), M2 M5
M30 as no-ops; anything else gets error:20. Not modelled yet: feed hold/resume
(! ~), jogging ($J=), G4 dwell, junction blending (each block stops at its end),
soft/hard limits (inject_alarm() stands in for them).

``position_deg`` is the physical angle now, quantised to whole steps: the scene
model reads it at the trigger instant.

``port`` is a stable symlink (like /dev/serial/by-id/...): unplug() and replug()
model the USB cable, and a replug is a power cycle (planner and parser state
lost, the banner again, the homing lock again if $22=1; settings are kept as in
EEPROM). Simplification: machine and physical angle are one number here, so the
twin keeps its angle across a power cycle where a real GRBL restarts at MPos 0.
The inject_* methods make the faults the driver must survive.
"""

import math
import queue
import threading
import time

from hil_sim.pty_link import PtyLink, PtyTwin

BANNER = "Grbl 1.1h ['$' for help]"
PLANNER_BLOCKS = 15
LINE_BUFFER = 80

_INT_SETTINGS = (0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 30, 31, 32)


def trapezoid_time(distance, v_max, accel):
    """Seconds to move distance from rest to rest with max speed v_max and acceleration accel."""
    d = abs(distance)
    if d == 0:
        return 0.0
    if d >= v_max * v_max / accel:
        return d / v_max + v_max / accel
    return 2.0 * math.sqrt(d / accel)


class _Block:
    """One planned move from x0 to x1 starting at t0 (monotonic s), rest to rest."""

    def __init__(self, t0, x0, x1, v_max, accel, extra_s=0.0, homing=False):
        self.t0, self.x0, self.x1 = t0, x0, x1
        d = abs(x1 - x0)
        self.dir = 1.0 if x1 >= x0 else -1.0
        self.accel = accel
        if d >= v_max * v_max / accel:
            self.v_peak = v_max
        else:
            self.v_peak = math.sqrt(d * accel)
        self.t_acc = self.v_peak / accel if accel > 0 else 0.0
        self.t_move = trapezoid_time(d, v_max, accel)
        self.t1 = t0 + self.t_move + extra_s
        self.homing = homing
        self.stall_tau = None

    def stall(self, fraction):
        """The motor stalls at fraction of the move and the block never completes (stays Run)."""
        self.stall_tau = max(0.0, min(1.0, fraction)) * self.t_move
        self.t1 = math.inf

    def state_at(self, t):
        """(position, speed) at time t."""
        if t <= self.t0:
            return self.x0, 0.0
        tau = t - self.t0
        stalled = self.stall_tau is not None and tau >= self.stall_tau
        if stalled:
            tau = self.stall_tau
        if tau >= self.t_move:
            return self.x1, 0.0
        a, vp, ta, T = self.accel, self.v_peak, self.t_acc, self.t_move
        if tau < ta:
            s, v = 0.5 * a * tau * tau, a * tau
        elif tau <= T - ta:
            s, v = 0.5 * a * ta * ta + vp * (tau - ta), vp
        else:
            r = T - tau
            s, v = abs(self.x1 - self.x0) - 0.5 * a * r * r, a * r
        return self.x0 + self.dir * s, 0.0 if stalled else v


class GrblTwin(PtyTwin):
    """A running GRBL twin; ``port`` is the device path. Call close() when done."""

    def __init__(self, steps_per_unit=80.0, max_rate_deg_s=90.0, accel_deg_s2=180.0,
                 homing_enabled=False, homing_extra_s=0.1, initial_deg=0.0):
        self._lock = threading.RLock()
        self.settings = {
            0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002, 13: 0,
            20: 0, 21: 0, 22: 1 if homing_enabled else 0, 23: 0, 24: 25.0, 25: 500.0, 26: 250,
            27: 1.0, 30: 1000, 31: 0, 32: 0,
            100: float(steps_per_unit), 101: 250.0, 102: 250.0,
            110: max_rate_deg_s * 60.0, 111: 500.0, 112: 500.0,
            120: float(accel_deg_s2), 121: 10.0, 122: 10.0,
            130: 360.0, 131: 200.0, 132: 200.0,
        }
        self.homing_extra_s = homing_extra_s
        self._x_rest = self._quantise(initial_deg)
        self._blocks = []
        self._alarm = bool(homing_enabled)  # power-up homing lock
        self._gen = 0  # bumped by each soft reset: stale lines and replies are dropped
        self._line = bytearray()
        self._in_comment = False
        self._overflow = False
        self._lines = queue.Queue()
        self._reset_parser()
        self._reports = 0
        self.commands = []  # every line received, for tests
        self._closed = False
        self._error_next = []  # error codes for the next line commands
        self._stall_next = None  # fraction of the next move at which it stalls
        self._link = PtyLink(self._on_bytes, name="grbl")
        self._worker = threading.Thread(target=self._line_loop, name="grbl-twin-parser", daemon=True)
        self._worker.start()
        self._write_banner()

    # ---- public ---------------------------------------------------------
    @property
    def position_deg(self):
        """Physical turntable angle now, in degrees, quantised to whole steps."""
        with self._lock:
            x, _ = self._state_now(time.monotonic())
            return self._quantise(x)

    @property
    def state(self):
        with self._lock:
            return self._state_name(time.monotonic())

    def move_time_s(self, distance_deg, rate_deg_s=None):
        """Duration of one rest-to-rest move under the current settings."""
        v = self.settings[110] / 60.0 if rate_deg_s is None else min(rate_deg_s, self.settings[110] / 60.0)
        return trapezoid_time(distance_deg, v, self.settings[120])

    def inject_alarm(self, code=1):
        """Stop dead and enter ALARM:code (1 = hard limit), as a limit switch would."""
        with self._lock:
            self._freeze(time.monotonic())
            self._alarm = True
            self._send_line("ALARM:%d" % code)

    def inject_garbage_line(self, data=b"\xfe\xa9\x13G7rb%g\xe9 n0ise\r\n"):
        """Send a line of line noise, as a bad cable or a bootloader would."""
        self._link.write(data)

    def inject_unexpected_ok(self):
        """Send an 'ok' that answers no command (the driver must not take it for the next one's)."""
        with self._lock:
            self._send_line("ok")

    def inject_error_next_command(self, code=20):
        """Answer the next line command with error:code instead of running it."""
        with self._lock:
            self._error_next.append(int(code))

    def inject_stall_next_move(self, fraction=0.5):
        """The next move stalls at fraction of its way and never reaches its target (state stays Run)."""
        with self._lock:
            self._stall_next = fraction

    def unplug(self):
        """Pull the USB cable: the pty closes, the port path disappears, GRBL loses power."""
        self._link.unplug()  # not under self._lock: the link joins its reader, which takes the lock
        with self._lock:
            self._power_cycle()

    def replug(self):
        """Plug the cable back in: a new pty behind the same port path, GRBL boots and prints its banner."""
        with self._lock:
            self._power_cycle()
        self._link.replug()
        with self._lock:
            self._write_banner()

    def close(self):
        self._closed = True
        self._lines.put(None)
        self._link.close()
        if threading.current_thread() is not self._worker:
            self._worker.join(timeout=2.0)

    # ---- motion model -------------------------------------------------
    def _quantise(self, x):
        spu = self.settings[100]
        return round(x * spu) / spu

    def _prune(self, now):
        while self._blocks and self._blocks[0].t1 <= now:
            self._x_rest = self._blocks.pop(0).x1

    def _state_now(self, now):
        self._prune(now)
        if self._blocks and self._blocks[0].t0 <= now:
            return self._blocks[0].state_at(now)
        return self._x_rest, 0.0

    def _state_name(self, now):
        self._prune(now)
        if self._alarm:
            return "Alarm"
        if self._blocks:
            return "Home" if self._blocks[0].homing else "Run"
        return "Idle"

    def _freeze(self, now):
        """Stop all motion where it is now (reset or alarm)."""
        x, _ = self._state_now(now)
        self._x_rest = self._quantise(x)
        self._blocks = []

    def _planned_end(self):
        return self._blocks[-1].x1 if self._blocks else self._x_rest

    # ---- byte stream ----------------------------------------------------
    def _send_line(self, text):
        self._link.write(text.encode("ascii") + b"\r\n")

    def _write_banner(self):
        self._link.write(b"\r\n" + BANNER.encode("ascii") + b"\r\n")
        if self._alarm:
            self._send_line("[MSG:'$H'|'$X' to unlock]")

    def _on_bytes(self, data):
        for b in data:
            if b == 0x3F:  # '?': realtime status, answered at once
                self._status_report()
            elif b == 0x18:  # Ctrl-X soft reset
                self._soft_reset()
            elif b in (0x21, 0x7E) or b >= 0x80:  # feed hold/resume, overrides: not modelled
                continue
            elif b in (0x0A, 0x0D):
                with self._lock:
                    line = self._line.decode("ascii", "replace")
                    item = (self._gen, "\x00OVERFLOW" if self._overflow else line)
                    self._line = bytearray()
                    self._in_comment = False
                    self._overflow = False
                self._lines.put(item)
            else:
                self._collect(b)

    def _collect(self, b):
        """GRBL's line filter: drop whitespace/control chars and comments, upper-case."""
        if self._in_comment:
            if b == 0x29 and self._in_comment == "(":
                self._in_comment = False
            return
        if b <= 0x20:
            return
        if b == 0x28:  # '(' comment to ')'
            self._in_comment = "("
            return
        if b == 0x3B:  # ';' comment to end of line
            self._in_comment = ";"
            return
        if len(self._line) >= LINE_BUFFER - 1:
            self._overflow = True
            return
        if 0x61 <= b <= 0x7A:
            b -= 0x20
        self._line.append(b)

    def _status_report(self):
        with self._lock:
            now = time.monotonic()
            name = self._state_name(now)
            x, v = self._state_now(now)
            x = self._quantise(x)
            self._reports += 1
            text = "<%s|MPos:%.3f,0.000,0.000|FS:%d,0" % (name, x, round(v * 60.0))
            if self._reports % 10 == 1:
                text += "|WCO:0.000,0.000,0.000"
            self._send_line(text + ">")

    def _soft_reset(self):
        with self._lock:
            now = time.monotonic()
            moving = self._state_name(now)
            self._gen += 1
            self._line = bytearray()
            self._in_comment = False
            self._overflow = False
            if moving in ("Run", "Home"):
                self._freeze(now)
                self._alarm = True
                self._send_line("ALARM:%d" % (6 if moving == "Home" else 3))
            self._reset_parser()
            self._write_banner()

    def _power_cycle(self):
        """Boot state: motion stopped where it is, queued lines dropped, parser reset, homing lock if enabled."""
        self._freeze(time.monotonic())
        self._gen += 1
        self._line = bytearray()
        self._in_comment = False
        self._overflow = False
        self._alarm = bool(self.settings[22])
        self._error_next = []
        self._stall_next = None
        self._reset_parser()

    def _reset_parser(self):
        self._absolute = True
        self._motion = 0
        self._feed = 0.0

    # ---- line execution (parser thread) ---------------------------------
    def _line_loop(self):
        while True:
            item = self._lines.get()
            if item is None or self._closed:
                return
            gen, line = item
            if gen != self._gen:
                continue  # received before a reset
            self.commands.append(line)
            with self._lock:
                injected = self._error_next.pop(0) if self._error_next and line else None
            result = (injected, []) if injected is not None else self._execute(line, gen)
            with self._lock:
                if gen != self._gen or result is None:
                    continue
                for extra in result[1]:
                    self._send_line(extra)
                self._send_line("ok" if result[0] == 0 else "error:%d" % result[0])

    def _execute(self, line, gen):
        """Run one line; return (status code, extra lines) or None if a reset aborted it."""
        if line == "\x00OVERFLOW":
            return 11, []
        if line == "":
            return 0, []
        if line[0] == "$":
            return self._system(line, gen)
        with self._lock:
            if self._alarm:
                return 9, []
        return self._gcode(line, gen)

    def _system(self, line, gen):
        cmd = line[1:]
        with self._lock:
            state = self._state_name(time.monotonic())
            busy = state in ("Run", "Home")
            if cmd == "":
                return 0, ["[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]"]
            if cmd == "$":
                if busy:
                    return 8, []
                return 0, ["$%d=%s" % (k, self._fmt_setting(k)) for k in sorted(self.settings)]
            if cmd == "G":
                mode = "G0" if self._motion == 0 else "G1"
                dist = "G90" if self._absolute else "G91"
                return 0, ["[GC:%s G54 G17 G21 %s G94 M5 M9 T0 F%g S0]" % (mode, dist, self._feed)]
            if cmd == "I":
                return 0, ["[VER:1.1h.20190825:]", "[OPT:V,15,128]"]
            if cmd == "X":
                if self._alarm:
                    self._alarm = False
                    return 0, ["[MSG:Caution: Unlocked]"]
                return 0, []
            if cmd == "H":
                if not self.settings[22]:
                    return 5, []
                if busy:
                    return 8, []
                now = time.monotonic()
                x, _ = self._state_now(now)
                block = _Block(now, x, 0.0, self.settings[110] / 60.0, self.settings[120],
                               extra_s=self.homing_extra_s, homing=True)
                self._blocks = [block]
                self._alarm = False  # reported as Home while homing; a reset re-alarms
            elif "=" in cmd:
                key, _, value = cmd.partition("=")
                if not key.isdigit():
                    return 3, []
                if int(key) not in self.settings:
                    return 3, []
                try:
                    v = float(value)
                except ValueError:
                    return 2, []
                if v < 0:
                    return 4, []
                if busy:
                    return 8, []
                k = int(key)
                self.settings[k] = int(v) if k in _INT_SETTINGS else v
                return 0, []
            else:
                return 3, []
        # homing: blocks this parser (like GRBL) until done; '?' keeps answering meanwhile
        while True:
            with self._lock:
                if gen != self._gen:
                    return None
                if time.monotonic() >= block.t1:
                    self._prune(time.monotonic())
                    self._x_rest = 0.0
                    self._alarm = False
                    return 0, []
            time.sleep(0.005)

    def _fmt_setting(self, k):
        v = self.settings[k]
        return "%d" % v if k in _INT_SETTINGS else "%.3f" % v

    def _gcode(self, line, gen):
        words = []
        i, n = 0, len(line)
        while i < n:
            letter = line[i]
            if not "A" <= letter <= "Z":
                return 1, []
            j = i + 1
            if j < n and line[j] in "+-":
                j += 1
            k = j
            while k < n and (line[k].isdigit() or line[k] == "."):
                k += 1
            try:
                value = float(line[i + 1:k])
            except ValueError:
                return 2, []
            words.append((letter, value))
            i = k
        motion = None
        absolute = None
        feed = None
        axes = {}
        for letter, value in words:
            if letter == "G":
                if value in (0, 1):
                    if motion is not None:
                        return 21, []
                    motion = int(value)
                elif value in (90, 91):
                    if absolute is not None:
                        return 21, []
                    absolute = value == 90
                elif value in (21, 94):
                    pass
                else:
                    return 20, []
            elif letter == "M":
                if value not in (2, 5, 30):
                    return 20, []
            elif letter == "F":
                if feed is not None:
                    return 25, []
                if value < 0:
                    return 4, []
                feed = value
            elif letter in "XYZ":
                if letter in axes:
                    return 25, []
                axes[letter] = value
            elif letter in "NS":
                pass
            else:
                return 20, []
        with self._lock:
            if absolute is not None:
                self._absolute = absolute
            if feed is not None:
                self._feed = feed
            if motion is not None:
                self._motion = motion
            if "X" not in axes:
                return 0, []
            if self._motion == 1 and self._feed <= 0:
                return 22, []
        # wait for planner space (GRBL holds the 'ok' until the block fits)
        while True:
            with self._lock:
                if gen != self._gen:
                    return None
                now = time.monotonic()
                self._prune(now)
                if len(self._blocks) < PLANNER_BLOCKS:
                    start = self._planned_end()
                    target = axes["X"] if self._absolute else start + axes["X"]
                    target = self._quantise(target)
                    v_max = self.settings[110] / 60.0
                    if self._motion == 1:
                        v_max = min(v_max, self._feed / 60.0)
                    if target != start:
                        t0 = max(now, self._blocks[-1].t1) if self._blocks else now
                        block = _Block(t0, start, target, v_max, self.settings[120])
                        if self._stall_next is not None:
                            block.stall(self._stall_next)
                            self._stall_next = None
                        self._blocks.append(block)
                    return 0, []
            time.sleep(0.005)
