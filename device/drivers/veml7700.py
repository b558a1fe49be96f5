"""Driver for the Vishay VEML7700 ambient light sensor on I2C (smbus2).

Registers are 16-bit little-endian, read and written with SMBus word
transactions (what ``read_word_data`` / ``write_word_data`` do, LSB first).
Register map and bit fields: Vishay datasheet doc 84286; they match Adafruit's
Arduino driver (adafruit/Adafruit_VEML7700, Adafruit_VEML7700.h: gain codes
x1=0, x2=1, x1/8=2, x1/4=3; IT codes 25 ms=0xC, 50 ms=0x8, 100 ms=0, 200 ms=1,
400 ms=2, 800 ms=3; gain at bit 11, IT at bit 6, INT_EN bit 1, SD bit 0).

Lux = correct(resolution * counts). The resolution scales with 1/gain and
1/integration time from MAX_RESOLUTION_LX at gain x2, 800 ms. The correction is
the non-linearity polynomial of Vishay's application note 84323 ("Designing the
VEML7700 into an application"), as Adafruit_VEML7700.cpp computeLux() applies it.

After a configuration change the ALS register still holds a sample taken with
the old settings, so ``read_lux`` waits ``settle_factor`` x the integration time
(Adafruit found 1x, the datasheet minimum, is not always enough and uses 2x).
Every wait is bounded (at most 2 x 800 ms) and goes through the injectable
``sleep``. Works the same against a real sensor or hil_sim.veml7700_twin.

A failed transaction (OSError: a NACK, or the adapter gone) is LinkClosed: the
project treats an I2C NACK as the link going away, and later calls refuse at
once until ``reconnect()`` reopens the bus, checks the ID and rewrites the
configuration (a sensor that lost power is back at its power-on defaults).
"""

from __future__ import annotations

import logging
import time

import smbus2

from .base import Driver
from .errors import DeviceError, DeviceUnavailable, LinkClosed

log = logging.getLogger(__name__)

ADDRESS = 0x10
REG_ALS_CONF = 0x00
REG_ALS_WH = 0x01  # high threshold
REG_ALS_WL = 0x02  # low threshold
REG_POWER_SAVING = 0x03
REG_ALS = 0x04
REG_WHITE = 0x05
REG_ALS_INT = 0x06
REG_ID = 0x07
DEVICE_ID = 0x81  # low byte of REG_ID

GAIN_CODES = {1.0: 0b00, 2.0: 0b01, 0.125: 0b10, 0.25: 0b11}  # ALS_GAIN, bits 12:11
IT_CODES = {25: 0b1100, 50: 0b1000, 100: 0b0000, 200: 0b0001, 400: 0b0010, 800: 0b0011}  # ALS_IT, bits 9:6
GAIN_SHIFT, IT_SHIFT, SD_BIT = 11, 6, 0x0001

# lx/count at gain x2, 800 ms. Datasheet revisions differ: Adafruit_VEML7700.h (MAX_RES) and
# Zephyr's veml7700.c (LX_STEP_10K 36) use 0.0036, which gives the 0.0576 lx/count at x1 / 100 ms
# of the application note's table. Some newer datasheet revisions print 0.0042 (-> 0.0672 at
# x1 / 100 ms); pass max_resolution_lx=0.0042 if the part's datasheet says so.
MAX_RESOLUTION_LX = 0.0036
# Application note 84323: lux_corrected = a x^4 + b x^3 + c x^2 + d x, x = linear lux.
CORRECTION = (6.0135e-13, -9.3924e-9, 8.1488e-5, 1.0023)

SATURATED = 0xFFFF
LOW_COUNTS = 100     # below this, quantisation and offset errors dominate: more sensitivity
HIGH_COUNTS = 10000  # above this, the application note's flow chart shortens the integration
# Auto-range ladder, least to most sensitive (the application note's order: gain first, then time).
AUTO_LADDER = ((0.125, 25), (0.125, 50), (0.125, 100), (0.25, 100), (1.0, 100), (2.0, 100),
               (2.0, 200), (2.0, 400), (2.0, 800))
AUTO_START = 2  # gain x1/8, 100 ms, as the application note starts


class SensorSaturated(DeviceError):
    """The ALS count is at full scale (65535): the light is above this setting's range."""


def _check_setting(gain: float, integration_ms: int) -> None:
    if gain not in GAIN_CODES:
        raise ValueError(f"VEML7700 gain {gain!r} not one of {sorted(GAIN_CODES)}")
    if integration_ms not in IT_CODES:
        raise ValueError(f"VEML7700 integration time {integration_ms!r} ms not one of {sorted(IT_CODES)}")


def conf_word(gain: float, integration_ms: int, shutdown: bool = False) -> int:
    """ALS_CONF value: gain and integration time, persistence 1, interrupt off, SD bit."""
    _check_setting(gain, integration_ms)
    word = (GAIN_CODES[gain] << GAIN_SHIFT) | (IT_CODES[integration_ms] << IT_SHIFT)
    return word | (SD_BIT if shutdown else 0)


def resolution(gain: float, integration_ms: int, max_resolution_lx: float = MAX_RESOLUTION_LX) -> float:
    """lx per count for a setting (linear in 1/gain and 1/integration time)."""
    _check_setting(gain, integration_ms)
    return max_resolution_lx * (2.0 / gain) * (800.0 / integration_ms)


def correct(linear_lux: float) -> float:
    """Vishay's non-linearity correction. Applied at every level, not only above ~1000 lx: it is
    within 1 % of identity below ~100 lx, and a threshold would put a 7 % step at the threshold."""
    a, b, c, d = CORRECTION
    x = linear_lux
    return (((a * x + b) * x + c) * x + d) * x


def counts_to_lux(raw: int, gain: float, integration_ms: int,
                  max_resolution_lx: float = MAX_RESOLUTION_LX) -> float:
    """Corrected lux for a raw ALS count at a setting."""
    if not 0 <= raw <= 0xFFFF:
        raise ValueError(f"VEML7700 count {raw!r} is not a 16-bit value")
    return correct(raw * resolution(gain, integration_ms, max_resolution_lx))


class Veml7700(Driver):
    def __init__(self, bus, address: int = ADDRESS, bus_factory=smbus2.SMBus, gain: float = 0.125,
                 integration_ms: int = 100, name: str = "light sensor", sleep=time.sleep,
                 clock=time.monotonic, settle_factor: float = 2.0,
                 max_resolution_lx: float = MAX_RESOLUTION_LX):
        """bus: I2C bus number (opened with bus_factory(bus), closed by close()) or an object with
        smbus2.SMBus's calls (e.g. the twin; the caller keeps ownership). gain/integration_ms: the
        setting written at open(). sleep/clock are injectable so tests need not wait."""
        _check_setting(gain, integration_ms)
        super().__init__(name, clock=clock, sleep=sleep)
        self.bus = bus
        self.address = address
        self.gain = gain
        self.integration_ms = integration_ms
        self.settle_factor = settle_factor
        self.max_resolution_lx = max_resolution_lx
        self._factory = bus_factory
        self._smbus = None
        self._owns_bus = False
        self._shut_down = True  # the sensor powers up with ALS_SD = 1
        self._shutdown_requested = False  # shutdown() was the last command: reconnect() keeps it off
        self._keep_off = False
        self._ready_at = 0.0    # clock time when the ALS register holds a sample of the current setting
        self.last_raw: int | None = None

    # ---- lifecycle ------------------------------------------------------
    def open(self) -> Veml7700:
        """Open the bus, check the ID register, turn power saving off and write the setting."""
        self._link_error = None
        if isinstance(self.bus, int):
            try:
                self._smbus = self._factory(self.bus)
            except OSError as e:  # /dev/i2c-N missing (USB adapter unplugged): reconnect() retries it
                raise DeviceUnavailable(f"{self._who()}: cannot open the I2C bus: {e}") from e
            self._owns_bus = True
        else:
            self._smbus = self.bus
            self._owns_bus = False
        try:
            ident = self._read(REG_ID, "ID")
            if ident & 0xFF != DEVICE_ID:
                raise DeviceError(f"{self._who()}: ID register reads 0x{ident:04X}, a VEML7700 answers "
                                  f"0x{DEVICE_ID:02X} in the low byte; wrong device at this address?")
            # Power saving mode lengthens the refresh time beyond the integration time the waits assume.
            self._write(REG_POWER_SAVING, 0x0000, "power saving")
            self.configure(self.gain, self.integration_ms)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        if self._smbus is not None and self._owns_bus:
            try:
                self._smbus.close()
            except OSError:
                pass  # closing a bus whose adapter is gone: nothing left to release
        self._smbus = None

    def _link_open(self) -> bool:
        return self._smbus is not None

    def reconnect(self, timeout_s: float = 10.0, backoff: tuple[float, float] = (0.1, 2.0)) -> Veml7700:
        """Reopen (exponential backoff), check the ID, rewrite power saving and gain / integration time.

        The sensor powers up shut down at x1, 100 ms, so without the rewrite lux would be computed
        for the wrong setting; a sensor shut down by the last command is shut down again. DeviceTimeout
        naming the sensor if it does not answer within timeout_s; a wrong ID fails at once.
        """
        self._keep_off = self._shutdown_requested  # open() clears it: read it once, before any attempt
        return super().reconnect(timeout_s, backoff)

    def _reconnect_attempt(self) -> None:
        self.open()  # closes again itself if any step fails
        if self._keep_off:
            self.shutdown()

    # ---- commands -------------------------------------------------------
    def configure(self, gain: float, integration_ms: int) -> None:
        """Write gain and integration time (powering the sensor on); the next read waits for a fresh sample."""
        word = conf_word(gain, integration_ms)
        self._write(REG_ALS_CONF, word, "ALS_CONF")
        self.gain, self.integration_ms = gain, integration_ms
        self._shut_down = False
        self._shutdown_requested = False
        self._ready_at = self._clock() + self.settle_factor * integration_ms / 1000.0

    def shutdown(self) -> None:
        """Set ALS_SD (about 0.5 uA); the next read_lux powers the sensor up again."""
        self._write(REG_ALS_CONF, conf_word(self.gain, self.integration_ms, shutdown=True), "ALS_CONF")
        self._shut_down = True
        self._shutdown_requested = True

    def read_raw(self) -> int:
        """ALS count at the current setting, after waiting for a sample taken with it."""
        if self._shut_down:
            self.configure(self.gain, self.integration_ms)
        wait = self._ready_at - self._clock()
        if wait > 0:
            self._sleep(min(wait, self.settle_factor * 0.8))  # bounded: never more than the longest IT
        self.last_raw = self._read(REG_ALS, "ALS")
        return self.last_raw

    def read_lux(self, auto: bool = False) -> float:
        """Corrected lux at the current setting (SensorSaturated at full scale); auto=True: auto_range()."""
        if auto:
            return self.auto_range()
        raw = self.read_raw()
        if raw >= SATURATED:
            raise SensorSaturated(f"{self._who()}: ALS saturated (65535 counts) at gain x{self.gain:g}, "
                                  f"{self.integration_ms} ms; use read_lux(auto=True) or a lower gain")
        return counts_to_lux(raw, self.gain, self.integration_ms, self.max_resolution_lx)

    def auto_range(self) -> float:
        """Pick the setting that keeps the count between LOW_COUNTS and HIGH_COUNTS and return lux.

        Starts at x1/8, 100 ms; dim light steps up the ladder (gain, then time), bright light or
        saturation steps down (shorter time). Each step changes the count at most 4x, so it never
        overshoots from too low to too high; at most len(AUTO_LADDER) reads. The sensor is left at
        the chosen setting."""
        i = AUTO_START
        self.configure(*AUTO_LADDER[i])
        raw = self.read_raw()
        step = +1 if raw < LOW_COUNTS else -1
        while 0 <= i + step < len(AUTO_LADDER):
            if step > 0 and raw >= LOW_COUNTS:
                break
            if step < 0 and raw <= HIGH_COUNTS:
                break
            i += step
            self.configure(*AUTO_LADDER[i])
            raw = self.read_raw()
        if raw >= SATURATED:
            raise SensorSaturated(f"{self._who()}: ALS saturated even at gain x{self.gain:g}, "
                                  f"{self.integration_ms} ms (above the sensor's range)")
        return counts_to_lux(raw, self.gain, self.integration_ms, self.max_resolution_lx)

    # ---- internals ------------------------------------------------------
    def _who(self) -> str:
        bus = self.bus if isinstance(self.bus, int) else type(self.bus).__name__
        return f"{self.name} (VEML7700, I2C bus {bus}, address 0x{self.address:02X})"

    def _link(self):
        if self._link_error is not None:
            raise LinkClosed(f"{self._link_error}; reconnect() when it is back")
        if self._smbus is None:
            raise LinkClosed(f"{self._who()}: not open")
        return self._smbus

    def _lost(self, e: LinkClosed) -> LinkClosed:
        """Remember the failure: the sensor may have lost power (and its setting), so later calls
        refuse until reconnect() has rewritten it, rather than read counts of an unknown setting."""
        if self._link_lost(str(e)):
            log.error("%s", e)
        return e

    def _read(self, reg: int, what: str) -> int:
        bus = self._link()
        try:
            return bus.read_word_data(self.address, reg) & 0xFFFF
        except OSError as e:
            raise self._lost(LinkClosed(f"{self._who()}: reading {what} (register 0x{reg:02X}) failed: {e} "
                                        f"(sensor unplugged, unpowered or at another address?)")) from e

    def _write(self, reg: int, value: int, what: str) -> None:
        bus = self._link()
        try:
            bus.write_word_data(self.address, reg, value)
        except OSError as e:
            raise self._lost(LinkClosed(f"{self._who()}: writing {what} (register 0x{reg:02X}) failed: {e} "
                                        f"(sensor unplugged, unpowered or at another address?)")) from e
