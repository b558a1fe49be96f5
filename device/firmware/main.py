"""Pico entry point: the controller protocol over USB CDC (stdin/stdout), one loop.

Each pass reads whatever bytes the host sent, frames them (protocol/framing.py), lets
ControllerLogic answer, sends due events, and feeds the watchdog. Nothing here may
print: stdout is the binary link. Ctrl-C is disabled because frames contain 0x03.

MicroPython-compatible. ``Firmware`` takes its I/O as arguments so tests can drive it.
"""

FIRMWARE_VERSION = "0.1.0"
BUILD_ID = "dev"  # replaced by README's flash step with the git commit
N_LINES = 2  # camera trigger lines wired (up to 4: GP2..GP5)
N_PWM = 2
HOST_TIMEOUT_MS = 5000  # safe state + FAULT 2 when armed and the host is silent this long (0: off); the host driver sends a keepalive every second
WATCHDOG_MS = 2000  # the loop must feed it; a hung loop resets the board (safe state at boot)

try:
    from device.firmware import trigger_logic
except ImportError:  # on the board every module sits in the root
    import trigger_logic
from protocol import controller as c
from protocol import framing


class Firmware:
    """Bytes in -> framed replies/events out; ``step(data)`` is one loop pass."""

    def __init__(self, hw, clock_us, write, wdt=None, watchdog_reset=False,
                 host_timeout_ms=HOST_TIMEOUT_MS, build_id=BUILD_ID):
        self.write = write
        self.wdt = wdt
        self.decoder = framing.FrameDecoder()
        self.logic = trigger_logic.ControllerLogic(
            hw, clock_us, firmware_version=FIRMWARE_VERSION, build_id=build_id,
            n_lines=N_LINES, n_pwm=N_PWM, host_timeout_us=host_timeout_ms * 1000)
        if watchdog_reset:  # the last run hung: tell the host once, stay disarmed
            self.logic.raise_fault(c.FAULT_WATCHDOG, "reset by watchdog")

    def _send(self, payloads):
        for p in payloads:
            self.write(framing.encode_frame(p))

    def step(self, data):
        """Handle received bytes (may be empty), send replies and due events, feed the dog."""
        if data:
            for payload in self.decoder.feed(data):
                self._send(self.logic.handle(payload))
        self._send(self.logic.poll())
        if self.wdt is not None:
            self.wdt.feed()


def _read_available(poller, stdin):
    """All bytes the host has sent so far, without blocking."""
    buf = bytearray()
    while poller.poll(0) and len(buf) < 256:
        b = stdin.read(1)
        if not b:
            break
        buf.extend(b)
    return buf


def main():
    import machine
    import micropython
    import select
    import sys
    import time

    try:
        from device.firmware import hardware
    except ImportError:
        import hardware

    micropython.kbd_intr(-1)  # 0x03 in a frame must not raise KeyboardInterrupt
    clock = hardware.Clock64()
    hw = hardware.PicoHardware(clock)  # its constructor drives every output low first
    wdt = machine.WDT(timeout=WATCHDOG_MS)
    stdin = sys.stdin.buffer
    stdout = sys.stdout.buffer
    poller = select.poll()
    poller.register(sys.stdin, select.POLLIN)
    fw = Firmware(hw, clock, stdout.write, wdt=wdt,
                  watchdog_reset=machine.reset_cause() == machine.WDT_RESET)
    while True:
        try:
            fw.step(_read_available(poller, stdin))
        except Exception as ex:  # keep serving the host; outputs go to the safe state
            fw.logic.raise_fault(c.FAULT_INTERNAL, "loop: %s" % ex)
        if not fw.logic.armed:
            time.sleep_us(200)  # idle: nothing is timed, save power


if __name__ == "__main__":
    main()
