"""Driver for a stepper turntable on a GRBL 1.1 controller (X axis in degrees, $100 = steps/deg).

Send-response flow control: one line at a time, each waits for its ``ok`` /
``error:N``. GRBL answers ``ok`` when a move is queued, not when it ends, so
``wait_settled`` polls ``?`` until GRBL reports Idle at the target. Works the
same against a real GRBL board or hil_sim.grbl_twin behind a pty.

Robustness: before each command or status request the driver drains what GRBL
sent unasked (a stray ``ok``, a late status report, an alarm, line noise), so a
stray ``ok`` cannot be taken for the next command's; lines that are no GRBL
output at all are counted (``counters``) and ignored. Every wait has a timeout.
When the link goes away (USB unplugged) the waiting call fails at once with
LinkClosed, and so does every later one until reconnect() reopens the same path
with backoff and redoes the open handshake (banner, settings check, unlock or
homing). GRBL loses its planner on a power cycle: re-send the move after a reconnect.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time

import serial

from .base import Driver
from .errors import DeviceError, DeviceTimeout, DeviceUnavailable, LinkClosed

log = logging.getLogger(__name__)

GRBL_ERRORS = {
    1: "G-code words consist of a letter and a value. Letter was not found.",
    2: "Numeric value format is not valid or missing an expected value.",
    3: "Grbl '$' system command was not recognized or supported.",
    4: "Negative value received for an expected positive value.",
    5: "Homing cycle is not enabled via settings.",
    6: "Minimum step pulse time must be greater than 3usec.",
    7: "EEPROM read failed. Reset and restored to default values.",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE.",
    9: "G-code locked out during alarm or jog state (unlock with $X or home with $H).",
    10: "Soft limits cannot be enabled without homing also enabled.",
    11: "Max characters per line exceeded.",
    12: "Grbl '$' setting value exceeds the maximum step rate supported.",
    13: "Safety door detected as opened and door state initiated.",
    14: "Build info or startup line exceeded EEPROM line length limit.",
    15: "Jog target exceeds machine travel.",
    16: "Jog command with no '=' or contains prohibited g-code.",
    17: "Laser mode requires PWM output.",
    20: "Unsupported or invalid g-code command found in block.",
    21: "More than one g-code command from same modal group found in block.",
    22: "Feed rate has not yet been set or is undefined.",
    23: "G-code command in block requires an integer value.",
    24: "Two G-code commands that both require the use of the XYZ axis words were detected in the block.",
    25: "A G-code word was repeated in the block.",
    26: "A G-code command implicitly or explicitly requires XYZ axis words in the block, but none were detected.",
    27: "N line number value is not within the valid range of 1 - 9,999,999.",
    28: "A G-code command was sent, but is missing some required P or L value words in the line.",
    29: "Grbl supports six work coordinate systems G54-G59. G59.1, G59.2, and G59.3 are not supported.",
    30: "The G53 G-code command requires either a G0 seek or G1 feed motion mode to be active.",
    31: "There are unused axis words in the block and G80 motion mode cancel is active.",
    32: "A G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane to trace the arc.",
    33: "The motion command has an invalid target.",
    34: "Arc radius value is invalid.",
    35: "A G2 or G3 arc, traced with the offset definition, is missing the IJK offset word in the selected plane.",
    36: "There are unused, leftover G-code words that aren't used by any command in the block.",
    37: "The G43.1 dynamic tool length offset command cannot apply an offset to an axis other than its configured axis.",
    38: "Tool number greater than max supported value.",
}

GRBL_ALARMS = {
    1: "Hard limit triggered. Machine position is likely lost due to sudden and immediate halt. Re-homing is highly recommended.",
    2: "G-code motion target exceeds machine travel. Machine position safely retained. Alarm may be unlocked.",
    3: "Reset while in motion. Grbl cannot guarantee position. Lost steps are likely. Re-homing is highly recommended.",
    4: "Probe fail. The probe is not in the expected initial state before starting probe cycle.",
    5: "Probe fail. Probe did not contact the workpiece within the programmed travel.",
    6: "Homing fail. Reset during active homing cycle.",
    7: "Homing fail. Safety door was opened during active homing cycle.",
    8: "Homing fail. Cycle failed to clear limit switch when pulling off.",
    9: "Homing fail. Could not find limit switch within search distance.",
    10: "Homing fail. On dual axis machines, could not find the second limit switch for self-squaring.",
}

_STATUS_RE = re.compile(r"^<([A-Za-z]+)(?::(\d+))?\|(.*)>$")
# every line GRBL 1.1 prints: ok, error:N, ALARM:N, <status>, [feedback], $N=value / $Nn=line, >startup:ok, banner
_GRBL_LINE_RE = re.compile(r"^(ok|error:\d+|ALARM:\d+|<[^<>]*>|\[[^\[\]]*\]|\$[0-9A-Z]+=.*|>.*|Grbl \d.*)$")


def is_grbl_line(line: str) -> bool:
    """True if line (CR/LF stripped) has the form of some GRBL 1.1 output; False for line noise."""
    return all(" " <= ch <= "~" for ch in line) and _GRBL_LINE_RE.match(line) is not None


class GrblError(DeviceError):
    """GRBL rejected a line with error:N."""

    def __init__(self, message, code):
        super().__init__(message)
        self.code = code


class GrblAlarm(DeviceError):
    """GRBL is in (or just entered) alarm; code is the ALARM:N number if known."""

    def __init__(self, message, code=None):
        super().__init__(message)
        self.code = code


def parse_status(line: str) -> tuple[str, dict[str, list[float] | str]]:
    """'<Run|MPos:1.000,0.000,0.000|FS:500,0>' -> ('Run', {'MPos': [1.0, 0.0, 0.0], 'FS': [500.0, 0.0]})."""
    m = _STATUS_RE.match(line)
    if not m:
        raise ValueError(f"not a GRBL status report: {line!r}")
    fields: dict[str, list[float] | str] = {}
    for part in m.group(3).split("|"):
        key, _, value = part.partition(":")
        try:
            fields[key] = [float(v) for v in value.split(",")]
        except ValueError:
            fields[key] = value  # e.g. Pn:XYZ
    return m.group(1), fields


class GrblTurntable(Driver):
    """reconnect() reopens the same path with backoff and redoes the open handshake; a move that was
    running when the link went away is lost: send it again."""

    def __init__(self, port: str, steps_per_degree: float | None = None, timeout_s: float = 2.0,
                 home_on_open: bool = False, unlock_on_open: bool = True, banner_wait_s: float = 0.25,
                 poll_s: float = 0.02, name: str = "turntable", baudrate: int = 115200,
                 serial_factory=None):
        """steps_per_degree: if set and GRBL's $100 differs, $100 is rewritten on open.
        home_on_open: run $H at open (homing-required rigs); else unlock_on_open sends $X
        if GRBL starts in alarm. serial_factory(port, baudrate) lets tests pass a fake."""
        super().__init__(name)
        self.port = port
        self.timeout_s = timeout_s
        self.home_on_open = home_on_open
        self.unlock_on_open = unlock_on_open
        self.banner_wait_s = banner_wait_s
        self.poll_s = poll_s
        self._wanted_steps = steps_per_degree
        self.steps_per_degree: float | None = steps_per_degree
        self._baudrate = baudrate
        self._factory = serial_factory or (lambda p, b: serial.serial_for_url(
            p, baudrate=b, timeout=0.05, write_timeout=timeout_s))
        self._ser = None
        self._buf = bytearray()
        self._lock = threading.RLock()
        self._wco = [0.0, 0.0, 0.0]
        self.last_alarm: int | None = None
        self.messages: list[str] = []  # [MSG:...] feedback seen
        self.resets_seen = 0
        self.garbage_lines = 0  # line noise: not any GRBL output
        self.bad_status_reports = 0  # '<...>' that does not parse
        self.unexpected_replies = 0  # ok / error:N answering no command
        self.stray_reports = 0  # status reports nobody asked for (e.g. late answers)

    # ---- lifecycle ------------------------------------------------------
    def open(self) -> "GrblTurntable":
        try:
            self._ser = self._factory(self.port, self._baudrate)
        except (serial.SerialException, OSError) as e:
            raise DeviceUnavailable(f"{self._who()}: cannot open: {e}") from e
        self._link_error = None
        self._buf = bytearray()
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def _start(self) -> None:
        with self._lock:
            # pyserial flushes input on open, so a power-up banner may be gone: soft-reset then.
            if not self._wait_banner(self.banner_wait_s):
                self._write(b"\x18")
                if not self._wait_banner(self.timeout_s):
                    raise DeviceTimeout(f"{self._who()}: no GRBL banner within {self.timeout_s:g} s "
                                        f"(even after Ctrl-X); is this a GRBL controller?")
            steps = self.settings().get(100)
            if self._wanted_steps is not None and (steps is None or abs(steps - self._wanted_steps) > 1e-6):
                self.command(f"$100={self._wanted_steps:.3f}")
                steps = self._wanted_steps
            self.steps_per_degree = steps
            state, _ = self.status()
            if self.home_on_open:
                self.home()
            elif state == "Alarm" and self.unlock_on_open:
                self.unlock()

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:
                pass
        self._ser = None

    def _link_open(self) -> bool:
        return self._ser is not None

    def _link_counters(self) -> dict[str, int]:
        """Noise and unexpected lines dropped, resets seen."""
        return {"garbage_lines": self.garbage_lines, "bad_status_reports": self.bad_status_reports,
                "unexpected_replies": self.unexpected_replies, "stray_reports": self.stray_reports,
                "resets_seen": self.resets_seen}

    # ---- commands -------------------------------------------------------
    def move_to(self, angle_deg: float, feed_deg_min: float | None = None) -> None:
        """Queue an absolute move (G90 G0, or G1 at feed_deg_min); returns when GRBL accepts it."""
        if not math.isfinite(angle_deg):
            raise ValueError(f"{self._who()}: target angle {angle_deg!r} is not finite")
        if feed_deg_min is None:
            self.command(f"G90 G0 X{angle_deg:.3f}")
        else:
            self.command(f"G90 G1 X{angle_deg:.3f} F{feed_deg_min:.1f}")

    def status(self, timeout_s: float | None = None) -> tuple[str, float]:
        """(state, machine position in degrees) from a realtime '?' report."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        with self._lock:
            self._drain()
            self._write(b"?")
            deadline = time.monotonic() + timeout_s
            while True:
                line = self._read_line(deadline, "status report ('?')", timeout_s)
                if line.startswith("<") and is_grbl_line(line):
                    try:
                        return self._parse_position(line)
                    except DeviceError as e:
                        self.bad_status_reports += 1
                        log.debug("%s", e)
                        continue
                self._note_async(line)

    def wait_settled(self, target_deg: float, tol_deg: float | None = None,
                     timeout_s: float | None = None) -> float:
        """Poll until GRBL is Idle within tol_deg of target_deg; returns the position."""
        if tol_deg is None:
            tol_deg = 0.5 / self.steps_per_degree + 1e-6 if self.steps_per_degree else 0.01
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        last_pos, moved_at = None, time.monotonic()
        while True:
            state, pos = self.status(max(0.05, min(self.timeout_s, deadline - time.monotonic())))
            now = time.monotonic()
            if pos != last_pos:
                last_pos, moved_at = pos, now
            if state == "Alarm":
                raise GrblAlarm(f"{self._who()}: in alarm at {pos:.3f} deg while moving to {target_deg:.3f} deg"
                                + self._alarm_text(self.last_alarm), self.last_alarm)
            if state == "Idle" and abs(pos - target_deg) <= tol_deg:
                return pos
            if now >= deadline:
                still = now - moved_at
                why = ""
                if state != "Idle" and still >= 2 * self.poll_s:
                    why = f"; no movement for {still:.2f} s: stalled?"
                elif state == "Idle":
                    why = "; GRBL is idle elsewhere: was the move lost?"
                raise DeviceTimeout(f"{self._who()}: not settled at {target_deg:.3f} deg within {timeout_s:g} s "
                                    f"(state {state}, at {pos:.3f} deg{why})")
            time.sleep(self.poll_s)

    def home(self, timeout_s: float = 60.0) -> None:
        """$H: GRBL answers ok only when the homing cycle has finished (position 0)."""
        self.command("$H", timeout_s=timeout_s)

    def unlock(self) -> None:
        self.command("$X")

    def settings(self) -> dict[int, float]:
        out = {}
        for line in self.command("$$"):
            m = re.match(r"^\$(\d+)=([-+0-9.]+)", line)
            if m:
                out[int(m.group(1))] = float(m.group(2))
        return out

    def command(self, line: str, timeout_s: float | None = None) -> list[str]:
        """Send one line, wait for ok; return the lines GRBL sent before it. error:N -> GrblError."""
        if "\n" in line or "\r" in line:
            raise ValueError(f"{self._who()}: one line at a time, got {line!r}")
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        with self._lock:
            self._drain()
            self._write(line.encode("ascii") + b"\n")
            deadline = time.monotonic() + timeout_s
            collected = []
            while True:
                reply = self._read_line(deadline, repr(line), timeout_s)
                if not is_grbl_line(reply):
                    self.garbage_lines += 1
                    log.debug("%s: line noise %r ignored", self._who(), reply)
                    continue
                if reply == "ok":
                    return collected
                if reply.startswith("error:"):
                    code = int(reply[6:]) if reply[6:].isdigit() else -1
                    meaning = GRBL_ERRORS.get(code, "unknown error code")
                    raise GrblError(f"{self._who()}: {line!r} rejected with error:{code}: {meaning}", code)
                if reply.startswith("ALARM:"):
                    self._note_async(reply)
                    raise GrblAlarm(f"{self._who()}: alarm while running {line!r}"
                                    + self._alarm_text(self.last_alarm), self.last_alarm)
                if reply.startswith("Grbl "):
                    self.resets_seen += 1
                    raise DeviceError(f"{self._who()}: controller reset while running {line!r}")
                if reply.startswith("<"):
                    continue  # a stray status report
                if reply.startswith("[MSG:"):
                    self.messages.append(reply)
                collected.append(reply)

    # ---- internals ------------------------------------------------------
    def _who(self) -> str:
        return f"{self.name} ({self.port})"

    @staticmethod
    def _alarm_text(code: int | None) -> str:
        if code is None:
            return ""
        return f": ALARM:{code}: {GRBL_ALARMS.get(code, 'unknown alarm code')}"

    def _note_async(self, line: str) -> None:
        """Lines outside a command's reply: alarms, banners after a reset, messages; the rest is counted."""
        if not is_grbl_line(line):
            self.garbage_lines += 1
            log.debug("%s: line noise %r ignored", self._who(), line)
        elif line == "ok" or line.startswith("error:"):
            self.unexpected_replies += 1
            log.debug("%s: unexpected %r ignored", self._who(), line)
        elif line.startswith("<"):
            self.stray_reports += 1
        elif line.startswith("ALARM:"):
            code = line[6:]
            self.last_alarm = int(code) if code.isdigit() else None
            log.warning("%s: %s", self._who(), line + self._alarm_text(self.last_alarm))
        elif line.startswith("Grbl "):
            self.resets_seen += 1
        elif line.startswith("[MSG:"):
            self.messages.append(line)

    def _parse_position(self, line: str) -> tuple[str, float]:
        try:
            state, fields = parse_status(line)
        except ValueError as e:
            raise DeviceError(f"{self._who()}: {e}") from None
        if isinstance(fields.get("WCO"), list):
            self._wco = fields["WCO"]
        if isinstance(fields.get("MPos"), list):
            return state, fields["MPos"][0]
        if isinstance(fields.get("WPos"), list):
            return state, fields["WPos"][0] + self._wco[0]
        raise DeviceError(f"{self._who()}: status report without a position: {line!r}")

    def _wait_banner(self, wait_s: float) -> bool:
        deadline = time.monotonic() + wait_s
        try:
            while True:
                line = self._read_line(deadline, "banner")
                if line.startswith("Grbl "):
                    return True
        except DeviceTimeout:
            return False

    def _drain(self) -> None:
        """Handle what GRBL sent unasked before a new request, so it cannot pass for that request's reply."""
        if self._ser is None or self._link_error is not None:
            return  # _write reports it
        try:
            while waiting := self._ser.in_waiting:
                self._buf.extend(self._ser.read(waiting))
        except (serial.SerialException, OSError) as e:
            self._lost(f"lost (unplugged? {e})", "before a request")
        while (nl := self._buf.find(b"\n")) >= 0:
            line = bytes(self._buf[:nl]).decode("ascii", "replace").strip()
            del self._buf[:nl + 1]
            if line:
                self._note_async(line)

    def _lost(self, why: str, doing: str):
        """Remember that the link died (later calls fail at once) and raise LinkClosed."""
        self._link_error = why
        raise LinkClosed(f"{self._who()}: link {why} {doing}; reconnect() when it is back")

    def _write(self, data: bytes) -> None:
        if self._ser is None:
            raise LinkClosed(f"{self._who()}: not open")
        if self._link_error is not None:
            raise LinkClosed(f"{self._who()}: link {self._link_error}; reconnect() when it is back")
        try:
            self._ser.write(data)
        except serial.SerialTimeoutException as e:
            raise DeviceTimeout(f"{self._who()}: write not accepted within {self.timeout_s:g} s "
                                f"(the device is not reading)") from e
        except (serial.SerialException, OSError) as e:
            self._lost(f"failed on write (unplugged? {e})", f"sending {data!r}")

    def _read_line(self, deadline: float, request: str, timeout_s: float | None = None) -> str:
        """Next non-empty line (without CR/LF) before deadline, else DeviceTimeout naming the request."""
        while True:
            nl = self._buf.find(b"\n")
            if nl >= 0:
                raw = bytes(self._buf[:nl])
                del self._buf[:nl + 1]
                line = raw.decode("ascii", "replace").strip()
                if line:
                    return line
                continue
            if time.monotonic() >= deadline:
                t = f" within {timeout_s:g} s" if timeout_s is not None else ""
                raise DeviceTimeout(f"{self._who()}: no reply to {request}{t}")
            if self._ser is None:
                raise LinkClosed(f"{self._who()}: not open, waiting for {request}")
            try:
                chunk = self._ser.read(self._ser.in_waiting or 1)
            except (serial.SerialException, OSError) as e:
                self._lost(f"lost (unplugged? {e})", f"waiting for {request}")
            self._buf.extend(chunk)
