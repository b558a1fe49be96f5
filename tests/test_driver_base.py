"""The drivers' shared life cycle: connected, the link fault, reconnect with backoff, counters, `with`."""

import pytest

from device.drivers.base import Driver
from device.drivers.errors import DeviceError, DeviceTimeout, DeviceUnavailable


class Port(Driver):
    """A driver whose device comes back after `away` failed opens."""

    def __init__(self, away=0, permanent=False):
        self.t, self.slept = 0.0, []
        super().__init__("port", clock=lambda: self.t, sleep=self._sleep_for)
        self.handle, self.away, self.permanent, self.opens = None, away, permanent, 0

    def _sleep_for(self, s):
        self.slept.append(s)
        self.t += s

    def open(self):
        self.opens += 1
        if self.permanent:
            raise DeviceError("port: wrong firmware")
        if self.away > 0:
            self.away -= 1
            raise DeviceUnavailable("port: not there")
        self.handle, self._link_error = object(), None
        return self

    def close(self):
        self.handle = None

    def _link_open(self):
        return self.handle is not None

    def _link_counters(self):
        return {"noise": 2}


def test_connected_follows_the_handle_and_the_first_link_fault():
    port = Port()
    assert not port.connected
    with port:
        assert port.connected and port.link_fault is None
        assert port._link_lost("port: unplugged") is True
        assert port._link_lost("port: write failed") is False
        assert not port.connected and port.link_fault == "port: unplugged"
    assert port.handle is None


def test_reconnect_backs_off_until_the_device_is_back_and_counts_it():
    port = Port().open()
    port._link_lost("port: unplugged")
    port.away = 3
    port.reconnect(timeout_s=10.0, backoff=(0.1, 0.3))
    assert port.slept == [0.1, 0.2, 0.3]
    assert port.connected and port.link_fault is None
    assert port.counters == {"noise": 2, "reconnects": 1}


def test_reconnect_gives_up_at_the_deadline_and_a_permanent_error_at_once():
    port = Port(away=100)
    with pytest.raises(DeviceTimeout, match="port: did not come back within 1 s"):
        port.reconnect(timeout_s=1.0, backoff=(0.25, 0.25))
    assert port.reconnects == 0
    broken = Port(permanent=True)
    with pytest.raises(DeviceError, match="wrong firmware"):
        broken.reconnect(timeout_s=10.0)
    assert broken.opens == 1


def test_the_five_link_drivers_share_the_life_cycle():
    from device.drivers.can_odometry import CanOdometry
    from device.drivers.grbl_turntable import GrblTurntable
    from device.drivers.hid_relay import HidRelay
    from device.drivers.trigger_controller import TriggerController
    from device.drivers.veml7700 import Veml7700

    for cls in (CanOdometry, GrblTurntable, HidRelay, TriggerController, Veml7700):
        assert issubclass(cls, Driver), cls
        own = {"connected", "link_fault", "counters", "__enter__", "__exit__"} & set(vars(cls))
        assert not own, f"{cls.__name__} repeats {own}"
