"""VEML7700: the driver's exact I2C transactions, lux against the twin, saturation and faults."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device.drivers.errors import DeviceError, DeviceTimeout, LinkClosed
from device.drivers.veml7700 import (AUTO_LADDER, GAIN_CODES, IT_CODES, SensorSaturated, Veml7700,
                                     conf_word, counts_to_lux, resolution)
from hil_sim.veml7700_twin import Veml7700Twin, linear_lux


class FakeClock:
    """clock() and sleep() for the driver: sleeping advances time at once and is logged."""

    def __init__(self, log=None):
        self.t = 1000.0
        self.log = log if log is not None else []

    def clock(self):
        return self.t

    def sleep(self, s):
        self.log.append(("sleep", round(s, 6)))
        self.t += s


def make(lux=100.0, noise=0.002, **kw):
    twin = Veml7700Twin(lambda: lux, noise=noise)
    clock = FakeClock(twin.log)  # sleeps land in the twin's transaction log, in order
    return Veml7700(twin, sleep=clock.sleep, clock=clock.clock, **kw), twin, clock


@pytest.mark.parametrize("gain, it, word", [
    (1.0, 100, 0x0000), (0.125, 100, 0x1000), (2.0, 800, 0x08C0), (0.25, 25, 0x1B00), (2.0, 50, 0x0A00),
])
def test_conf_word_bit_fields(gain, it, word):
    # hand-computed from the datasheet: gain bits 12:11, IT bits 9:6
    assert conf_word(gain, it) == word
    assert conf_word(gain, it, shutdown=True) == word | 1


def test_resolution_table():
    assert resolution(2.0, 800) == pytest.approx(0.0036)
    assert resolution(1.0, 100) == pytest.approx(0.0576)  # application note's table
    assert resolution(0.125, 25) == pytest.approx(1.8432)
    assert resolution(2.0, 800, max_resolution_lx=0.0042) == pytest.approx(0.0042)
    with pytest.raises(ValueError, match="gain"):
        resolution(3.0, 100)
    with pytest.raises(ValueError, match="integration"):
        conf_word(1.0, 150)


def test_exact_transactions_open_configure_read():
    drv, twin, _ = make(lux=100.0, noise=0.0)
    drv.open()
    drv.configure(1.0, 100)
    lux = drv.read_lux()
    expected_raw = round(linear_lux(100.0) / 0.0576)
    assert twin.log == [
        ("read_word", 0x10, 0x07, 0xC481),    # ID check
        ("write_word", 0x10, 0x03, 0x0000),   # power saving off
        ("write_word", 0x10, 0x00, 0x1000),   # open's default: x1/8, 100 ms, powered on
        ("write_word", 0x10, 0x00, 0x0000),   # configure(x1, 100 ms)
        ("sleep", 0.2),                       # 2 x the integration time before the first read
        ("read_word", 0x10, 0x04, expected_raw),
    ]
    assert 1700 < expected_raw < 1740
    assert lux == pytest.approx(100.0, rel=1e-3)
    # a second read of the same setting does not wait again
    drv.read_lux()
    assert twin.log[-1][:3] == ("read_word", 0x10, 0x04) and twin.log[-2][0] == "read_word"


@pytest.mark.parametrize("true_lux", [10.0, 500.0, 30_000.0, 100_000.0])
def test_auto_range_lux_against_twin(true_lux):
    drv, _twin, clock = make(lux=true_lux)
    with drv:
        lux = drv.read_lux(auto=True)
    assert lux == pytest.approx(true_lux, rel=0.02)
    assert 100 <= drv.last_raw < 65535
    assert (drv.gain, drv.integration_ms) in AUTO_LADDER
    sleeps = [entry[1] for entry in clock.log if entry[0] == "sleep"]
    assert sleeps and max(sleeps) <= 1.6  # bounded: 2 x the longest integration time


def test_auto_range_picks_sensitive_setting_in_dim_light():
    drv, twin, _ = make(lux=10.0)
    with drv:
        drv.auto_range()
    assert (drv.gain, drv.integration_ms) == (1.0, 100)  # 1/8 -> 1/4 -> x1 at 100 ms: ~170 counts
    assert twin.registers[0x00] == 0x0000


def test_fixed_setting_saturates_in_sun_then_auto_recovers():
    drv, _, _ = make(lux=30_000.0)
    with drv:
        drv.configure(2.0, 800)
        with pytest.raises(SensorSaturated, match=r"saturated.*x2, 800 ms"):
            drv.read_lux()
        assert drv.last_raw == 65535
        assert drv.read_lux(auto=True) == pytest.approx(30_000.0, rel=0.02)


def test_auto_range_steps_down_from_saturation():
    drv, twin, _ = make(lux=1e6)  # saturates x1/8 at 100 ms; needs 25 ms
    with drv:
        assert drv.read_lux(auto=True) == pytest.approx(1e6, rel=0.02)
    als = [entry[3] for entry in twin.log if entry[:3] == ("read_word", 0x10, 0x04)]
    assert als[0] == 65535 and als[-1] < 65535
    assert drv.integration_ms == 25


def test_auto_range_beyond_range_raises():
    drv, _, _ = make(lux=1e12)
    with drv, pytest.raises(SensorSaturated, match="even at"):
        drv.read_lux(auto=True)


def test_darkness_reads_zero_at_most_sensitive():
    drv, _, _ = make(lux=0.0)
    with drv:
        assert drv.read_lux(auto=True) == 0.0
    assert (drv.gain, drv.integration_ms) == AUTO_LADDER[-1]


def test_unplugged_sensor_is_a_clear_error():
    drv, twin, _ = make()
    drv.open()
    twin.unplug()
    with pytest.raises(LinkClosed, match=r"VEML7700, I2C bus Veml7700Twin, address 0x10\).*ALS.*Remote I/O"):
        drv.read_lux()
    with pytest.raises(LinkClosed, match="unplugged"):
        drv.configure(1.0, 100)


def test_unplugged_at_open_and_wrong_address():
    drv, twin, _ = make()
    twin.unplug()
    with pytest.raises(LinkClosed, match=r"address 0x10.*ID"):
        drv.open()
    twin.replug()
    other = Veml7700(twin, address=0x11, sleep=lambda s: None)
    with pytest.raises(LinkClosed, match="address 0x11"):
        other.open()


def test_wrong_id_is_a_clear_error():
    drv, twin, _ = make()
    twin.set_id(0x0060)
    with pytest.raises(DeviceError, match=r"address 0x10.*ID register reads 0x0060"):
        drv.open()
    assert [e[2] for e in twin.log] == [0x07]  # nothing written to a device that is not a VEML7700


def test_bus_number_opens_and_closes_own_bus():
    twin = Veml7700Twin(lambda: 500.0)
    opened = []
    drv = Veml7700(1, bus_factory=lambda n: opened.append(n) or twin, sleep=lambda s: None)
    with drv:
        assert drv.read_lux() == pytest.approx(500.0, rel=0.02)
    assert opened == [1] and twin.closed

    def missing(n):
        raise FileNotFoundError(2, "No such file or directory", f"/dev/i2c-{n}")
    with pytest.raises(DeviceError, match=r"I2C bus 7, address 0x10\): cannot open"):
        Veml7700(7, bus_factory=missing).open()


def test_caller_owned_bus_is_not_closed_and_closed_driver_refuses():
    drv, twin, _ = make()
    drv.open()
    drv.close()
    assert not twin.closed
    with pytest.raises(LinkClosed, match="not open"):
        drv.read_lux()


def test_shutdown_then_read_wakes_and_waits():
    drv, twin, _ = make(lux=500.0)
    with drv:
        drv.read_lux()
        drv.shutdown()
        assert twin.registers[0x00] == 0x1001 and twin.counts() == 0
        n = len(twin.log)
        assert drv.read_lux() == pytest.approx(500.0, rel=0.02)
        assert twin.log[n:n + 2] == [("write_word", 0x10, 0x00, 0x1000), ("sleep", 0.2)]


SETTINGS = st.tuples(st.sampled_from(sorted(GAIN_CODES)), st.sampled_from(sorted(IT_CODES)))


@settings(max_examples=300, deadline=None)
@given(raw=st.integers(0, 0xFFFE), setting=SETTINGS)
def test_conversion_monotonic_and_finite(raw, setting):
    lo = counts_to_lux(raw, *setting)
    hi = counts_to_lux(raw + 1, *setting)
    assert math.isfinite(lo) and math.isfinite(hi)
    assert 0.0 <= lo < hi


@settings(max_examples=100, deadline=None)
@given(true_lux=st.floats(0.5, 150_000), setting=SETTINGS)
def test_twin_and_driver_agree(true_lux, setting):
    twin = Veml7700Twin(lambda: true_lux, noise=0.0)
    twin.registers[0x00] = conf_word(*setting)
    raw = twin.counts()
    if raw < 100 or raw >= 0xFFFF:
        return  # outside the range auto_range accepts
    # one count of quantisation at >= 100 counts, amplified a little by the correction's slope
    assert counts_to_lux(raw, *setting) == pytest.approx(true_lux, rel=0.03)


# ---- link loss and reconnect ----------------------------------------------
def test_unplug_then_replug_and_reconnect_rewrites_the_configuration():
    drv, twin, _ = make(lux=500.0, noise=0.0)
    drv.open()
    drv.configure(2.0, 200)
    drv.read_lux()
    assert drv.connected and drv.reconnects == 0
    twin.unplug()
    with pytest.raises(LinkClosed, match=r"light sensor \(VEML7700.*address 0x10\).*ALS"):
        drv.read_lux()
    assert not drv.connected
    n = len(twin.log)
    with pytest.raises(LinkClosed, match=r"light sensor \(VEML7700.*reconnect"):
        drv.read_lux()  # refused at once: the sensor may have lost its setting
    twin.replug()
    assert twin.registers[0x00] == 0x0001  # powered up shut down at x1, 100 ms
    drv.reconnect(timeout_s=1.0, backoff=(0.01, 0.05))
    assert twin.log[n:n + 3] == [
        ("read_word", 0x10, 0x07, 0xC481),    # ID check
        ("write_word", 0x10, 0x03, 0x0000),   # power saving off
        ("write_word", 0x10, 0x00, 0x0840),   # x2, 200 ms again, powered on
    ]
    assert drv.connected and drv.reconnects == 1
    assert (twin.gain, twin.integration_ms) == (2.0, 200)
    assert drv.read_lux() == pytest.approx(500.0, rel=1e-3)


def test_one_nack_while_the_sensor_stays_is_link_closed_and_reconnect_resumes():
    drv, twin, clock = make(lux=200.0, noise=0.0)
    drv.open()
    drv.configure(1.0, 100)
    drv.read_lux()
    twin.nack_next(1)
    with pytest.raises(LinkClosed, match="address 0x10.*Remote I/O"):
        drv.read_lux()
    assert not drv.connected and twin.power_ups == 1  # the sensor itself never went away
    t0 = clock.t
    drv.reconnect(timeout_s=1.0, backoff=(0.01, 0.05))
    assert clock.t == t0  # the first attempt answered: no backoff wait
    assert drv.read_lux() == pytest.approx(200.0, rel=1e-3)
    assert twin.registers[0x00] == 0x0000


def test_sensor_that_stays_away_is_a_device_timeout_after_the_bounded_time():
    drv, twin, clock = make()
    drv.open()
    twin.unplug()
    start = clock.t
    with pytest.raises(DeviceTimeout, match=r"light sensor \(VEML7700.*address 0x10\).*within 1 s"):
        drv.reconnect(timeout_s=1.0, backoff=(0.1, 0.4))
    assert clock.t - start == pytest.approx(1.0)  # never sleeps past the deadline
    sleeps = [e[1] for e in clock.log if e[0] == "sleep"]
    assert sleeps[:4] == [0.1, 0.2, 0.4, 0.3]  # doubling, capped at 0.4, the last one cut to the deadline
    assert not drv.connected and drv.reconnects == 0


def test_reconnect_to_a_wrong_device_fails_at_once():
    drv, twin, clock = make()
    drv.open()
    twin.unplug()
    twin.set_id(0x0060)
    twin.replug()
    start = clock.t
    with pytest.raises(DeviceError, match="ID register reads 0x0060") as info:
        drv.reconnect(timeout_s=5.0, backoff=(0.1, 0.4))
    assert not isinstance(info.value, DeviceTimeout) and clock.t == start


def test_reconnect_reopens_an_own_bus_that_was_gone_and_keeps_a_shutdown():
    twin = Veml7700Twin(lambda: 500.0)
    clock = FakeClock()
    available = []

    def factory(n):
        if not available:
            raise FileNotFoundError(2, "No such file or directory", f"/dev/i2c-{n}")
        twin.closed = False  # a fresh handle on /dev/i2c-1
        return twin
    available.append(True)
    drv = Veml7700(1, bus_factory=factory, sleep=clock.sleep, clock=clock.clock)
    drv.open()
    drv.shutdown()
    twin.unplug()
    available.clear()
    with pytest.raises(LinkClosed):
        drv.configure(1.0, 100)
    assert drv.gain == 0.125  # the failed configure did not take

    def sleep_then_back(s):
        clock.sleep(s)
        if not available:  # back during the first backoff wait
            available.append(True)
            twin.replug()
    drv._sleep = sleep_then_back
    drv.reconnect(timeout_s=2.0, backoff=(0.1, 0.4))
    assert drv.reconnects == 1 and twin.registers[0x00] == 0x1001  # rewritten, and left shut down as asked
    assert drv.read_lux() == pytest.approx(500.0, rel=0.02)
