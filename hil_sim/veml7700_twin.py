"""Simulated VEML7700 ambient light sensor with the smbus2.SMBus calls the driver uses.

Pass the twin where the driver takes a bus: ``Veml7700(Veml7700Twin(lambda: 500.0))``.
It models the register file (datasheet doc 84286): ALS_CONF, thresholds and power
saving are stored; ALS and WHITE are counts computed from ``lux_source()`` at read
time through the configured gain and integration time (the inverse of the
application note's resolution and non-linearity correction), with seeded noise,
saturating at 65535, and 0 while ALS_SD is set; ID reads ``id_value``.

The constants are written out here rather than imported from the driver so the
twin is an independent statement of the datasheet (hil_sim does not import
device.drivers), and a driver mistake shows up as a wrong lux in the tests.

Faults: ``unplug()`` / ``replug()`` (the sensor loses power with the cable, so
it comes back with the power-on registers: shut down, gain x1, 100 ms; whatever
the driver configured is gone), ``nack_next(count)`` (transactions NACKed while
the sensor stays powered, as a marginal bus does), ``set_id()``.

Not modelled: timing (a read returns a sample of the current setting at once;
tests check the driver's waits through its injected sleep), the threshold
interrupt (ALS_INT reads 0), power saving's longer refresh, the WHITE channel's
different spectral response (WHITE = ALS counts).
"""

import errno
import os
import random

DEFAULT_ADDRESS = 0x10
DEFAULT_ID = 0xC481  # low byte 0x81 is the VEML7700 device ID
MAX_RESOLUTION_LX = 0.0036  # lx/count at gain x2, 800 ms (see device/drivers/veml7700.py)
CORRECTION = (6.0135e-13, -9.3924e-9, 8.1488e-5, 1.0023)  # Vishay application note 84323
GAINS = {0b00: 1.0, 0b01: 2.0, 0b10: 0.125, 0b11: 0.25}
INTEGRATION_MS = {0b1100: 25, 0b1000: 50, 0b0000: 100, 0b0001: 200, 0b0010: 400, 0b0011: 800}


def _corrected(x):
    a, b, c, d = CORRECTION
    return (((a * x + b) * x + c) * x + d) * x


def linear_lux(lux):
    """The linear (uncorrected) lux the sensor reports for a true lux: inverse of the correction.

    The polynomial is increasing and >= x for x >= 0, so the answer lies in [0, lux]: bisection."""
    if lux <= 0:
        return 0.0
    lo, hi = 0.0, float(lux)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if _corrected(mid) < lux:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class Veml7700Twin:
    def __init__(self, lux_source, address=DEFAULT_ADDRESS, noise=0.002, seed=0,
                 max_resolution_lx=MAX_RESOLUTION_LX):
        """lux_source(): the scene's illuminance now (lx). noise: relative 1-sigma count noise."""
        self.lux_source = lux_source
        self.address = address
        self.noise = noise
        self.max_resolution_lx = max_resolution_lx
        self._rng = random.Random(seed)
        self.id_value = DEFAULT_ID
        self.registers = {}
        self._power_on()
        self.log = []  # (op, address, register, value) for every call that reached the bus
        self.unplugged = False
        self.closed = False
        self._nacks = 0
        self.power_ups = 1

    # ---- fault injection ------------------------------------------------
    def unplug(self):
        """Every later call fails as a NACK does (OSError 121, Remote I/O error)."""
        self.unplugged = True

    def replug(self):
        """Plugged in again: powered up afresh, so every register holds its power-on value."""
        self.unplugged = False
        self._power_on()
        self.power_ups += 1

    def nack_next(self, count=1):
        """The next `count` transactions fail with a NACK; the sensor keeps power and registers."""
        self._nacks = count

    def set_id(self, value):
        self.id_value = value & 0xFFFF
        self.registers[0x07] = self.id_value

    def _power_on(self):
        # Power-on values (datasheet): gain x1, 100 ms, shut down (ALS_SD = 1); thresholds and PSM 0.
        self.registers = {0x00: 0x0001, 0x01: 0x0000, 0x02: 0x0000, 0x03: 0x0000, 0x06: 0x0000,
                          0x07: self.id_value}

    # ---- model ----------------------------------------------------------
    @property
    def gain(self):
        return GAINS[(self.registers[0x00] >> 11) & 0b11]

    @property
    def integration_ms(self):
        """None for the IT codes the datasheet leaves undefined."""
        return INTEGRATION_MS.get((self.registers[0x00] >> 6) & 0b1111)

    def counts(self):
        """ALS count for the scene's lux now at the configured setting."""
        if self.registers[0x00] & 0x0001 or self.integration_ms is None:
            return 0
        res = self.max_resolution_lx * (2.0 / self.gain) * (800.0 / self.integration_ms)
        ideal = linear_lux(float(self.lux_source())) / res
        noisy = ideal * (1.0 + self._rng.gauss(0.0, self.noise)) if self.noise else ideal
        return max(0, min(0xFFFF, round(noisy)))

    # ---- smbus2.SMBus calls ---------------------------------------------
    def read_word_data(self, i2c_addr, register, force=None):
        self._check(i2c_addr)
        if register in (0x04, 0x05):
            value = self.counts()
        else:
            value = self.registers.get(register, 0)
        self.log.append(("read_word", i2c_addr, register, value))
        return value

    def write_word_data(self, i2c_addr, register, value, force=None):
        self._check(i2c_addr)
        if not 0 <= value <= 0xFFFF:
            raise ValueError(f"word value {value!r} out of range")
        self.log.append(("write_word", i2c_addr, register, value))
        if register in (0x00, 0x01, 0x02, 0x03):  # the output, status and ID registers are read-only
            self.registers[register] = value

    def close(self):
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _check(self, i2c_addr):
        if self.closed:
            raise OSError(errno.EBADF, os.strerror(errno.EBADF))
        if self.unplugged or i2c_addr != self.address:
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
        if self._nacks:
            self._nacks -= 1
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
