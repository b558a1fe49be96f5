"""VEML7700 driver against the datasheet's register map, byte for byte on the I2C bus (no twin).

Vishay VEML7700 datasheet (doc 84286): 7-bit address 0x10; 16-bit registers sent
low byte first; ALS_CONF 0x00 (ALS_GAIN bits 12:11: x1 00, x2 01, x1/8 10, x1/4 11;
ALS_IT bits 9:6: 25 ms 1100, 50 ms 1000, 100 ms 0000, 200 ms 0001, 400 ms 0010,
800 ms 0011; ALS_SD bit 0), power saving 0x03, ALS 0x04, WHITE 0x05, ID 0x07
(device id code 0x81 in the low byte, address option code 0xC4 in the high byte).
Application note 84323: resolution 0.4608 lx/count at x1/8, 100 ms and 0.2304 at
x1/4, 100 ms; lux above the linear range is corrected by its fourth-order polynomial.
"""

import pytest

from device.drivers.errors import DeviceError, LinkClosed
from device.drivers.veml7700 import SensorSaturated, Veml7700
from tests.expected_protocol import ExpectedI2C, ProtocolMismatch, expected_protocol, i2c_read, i2c_write

A = 0x10
ID_REPLY = bytes([0x81, 0xC4])
OPEN = [
    i2c_read(A, 0x07, ID_REPLY),                 # ID
    i2c_write(A, 0x03, bytes([0x00, 0x00])),     # power saving off
    i2c_write(A, 0x00, bytes([0x00, 0x10])),     # ALS_CONF: gain x1/8 (10 at bits 12:11), 100 ms, powered on
]


class Clock:
    def __init__(self):
        self.t = 100.0
        self.slept = []

    def clock(self):
        return self.t

    def sleep(self, s):
        self.slept.append(round(s, 6))
        self.t += s


def corrected(x):
    """Application note 84323's non-linearity correction of a linear lux value."""
    return 6.0135e-13 * x ** 4 - 9.3924e-9 * x ** 3 + 8.1488e-5 * x ** 2 + 1.0023 * x


def sensor(bus, **kw):
    clock = Clock()
    return Veml7700(bus, sleep=clock.sleep, clock=clock.clock, **kw), clock


def test_open_then_one_reading_at_x1_8_100ms():
    with expected_protocol(ExpectedI2C(OPEN + [i2c_read(A, 0x04, bytes([0xE8, 0x03]))])) as bus:  # 1000 counts
        drv, clock = sensor(bus)
        drv.open()
        assert drv.read_lux() == pytest.approx(corrected(1000 * 0.4608), rel=1e-9)
        assert clock.slept == [0.2]  # twice the 100 ms integration time before the first sample is used


def test_shutdown_sets_als_sd_and_the_next_read_powers_up_again():
    with expected_protocol(ExpectedI2C(OPEN + [
        i2c_write(A, 0x00, bytes([0x01, 0x10])),   # same setting, ALS_SD = 1
        i2c_write(A, 0x00, bytes([0x00, 0x10])),   # read_lux: powered on again
        i2c_read(A, 0x04, bytes([0x10, 0x00])),
    ])) as bus:
        drv, _ = sensor(bus)
        drv.open()
        drv.shutdown()
        assert drv.read_raw() == 0x0010


@pytest.mark.parametrize("gain, it_ms, conf", [
    (2.0, 800, bytes([0xC0, 0x08])),    # gain 01 << 11 | IT 0011 << 6
    (0.25, 25, bytes([0x00, 0x1B])),    # 11 << 11 | 1100 << 6
    (1.0, 50, bytes([0x00, 0x02])),     # 00 | 1000 << 6
    (0.125, 400, bytes([0x80, 0x10])),  # 10 << 11 | 0010 << 6
])
def test_configure_writes_the_datasheet_bit_fields(gain, it_ms, conf):
    with expected_protocol(ExpectedI2C(OPEN + [i2c_write(A, 0x00, conf)])) as bus:
        drv, _ = sensor(bus)
        drv.open()
        drv.configure(gain, it_ms)


def test_auto_range_steps_the_gain_up_in_dim_light():
    with expected_protocol(ExpectedI2C(OPEN + [
        i2c_write(A, 0x00, bytes([0x00, 0x10])), i2c_read(A, 0x04, bytes([50, 0])),    # x1/8 100 ms: too few
        i2c_write(A, 0x00, bytes([0x00, 0x18])), i2c_read(A, 0x04, bytes([200, 0])),   # x1/4 100 ms: enough
    ])) as bus:
        drv, _ = sensor(bus)
        drv.open()
        assert drv.read_lux(auto=True) == pytest.approx(corrected(200 * 0.2304), rel=1e-9)
        assert (drv.gain, drv.integration_ms) == (0.25, 100)


def test_full_scale_count_is_saturation():
    with expected_protocol(ExpectedI2C(OPEN + [i2c_read(A, 0x04, bytes([0xFF, 0xFF]))])) as bus:
        drv, _ = sensor(bus)
        drv.open()
        with pytest.raises(SensorSaturated, match="65535"):
            drv.read_lux()


def test_another_device_at_the_address_is_refused_by_its_id():
    with expected_protocol(ExpectedI2C([i2c_read(A, 0x07, bytes([0x50, 0x00]))])) as bus:
        drv, _ = sensor(bus)
        with pytest.raises(DeviceError, match="ID register reads 0x0050"):
            drv.open()


def test_a_nack_closes_the_link_and_reconnect_rewrites_the_setting():
    bus = ExpectedI2C(OPEN + [i2c_write(A, 0x00, bytes([0x00, 0x18])),           # x1/4, 100 ms
                              i2c_read(A, 0x04, OSError(121, "Remote I/O error")),  # the sensor lost power
                              i2c_read(A, 0x07, ID_REPLY),                          # reconnect on a new bus
                              i2c_write(A, 0x03, bytes([0x00, 0x00])),
                              i2c_write(A, 0x00, bytes([0x00, 0x18])),
                              i2c_read(A, 0x04, bytes([0x34, 0x12]))])
    opened = []
    with expected_protocol(bus):
        drv, _ = sensor(1, bus_factory=lambda n: opened.append(n) or bus.reopened())
        drv.open()
        drv.configure(0.25, 100)
        with pytest.raises(LinkClosed, match="register 0x04"):
            drv.read_raw()
        with pytest.raises(LinkClosed):
            drv.read_raw()  # refused at once: nothing more on the bus
        assert not drv.connected and "register 0x04" in drv.link_fault
        drv.reconnect(timeout_s=1.0)
        assert drv.read_raw() == 0x1234
        assert drv.connected and drv.counters == {"reconnects": 1}
    assert opened == [1, 1]


def test_the_fake_bus_catches_a_driver_that_skips_the_id_check():
    bus = ExpectedI2C(OPEN)
    with pytest.raises(ProtocolMismatch, match="write of 00 00 to register 0x03"):
        bus.write_word_data(A, 0x03, 0)
