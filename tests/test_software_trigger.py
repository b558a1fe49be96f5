"""The software trigger: the controller's calls on the host, each trigger asking every camera for a frame."""

from __future__ import annotations

import time

import pytest

from device.drivers.errors import DeviceError, DeviceTimeout, LinkClosed
from device.drivers.software_trigger import SoftwareTrigger


class Camera:
    def __init__(self, fail_at=None):
        self.asked: list[int] = []
        self.fail_at = fail_at

    def software_trigger(self):
        self.asked.append(time.monotonic_ns())
        if len(self.asked) == self.fail_at:
            raise RuntimeError("no frame")


def test_each_fire_asks_every_camera_and_queues_one_event_in_order():
    cams = {"left": Camera(), "right": Camera()}
    with SoftwareTrigger() as trig:
        trig.bind_cameras(cams)
        assert trig.status()["next_trigger_id"] == 1
        with pytest.raises(DeviceError, match="software trigger: fire while disarmed; arm\\(\\) first"):
            trig.fire()
        trig.configure_lines(0b11, 100)
        trig.set_strobe(0, 1500)
        trig.arm()
        trig.fire(3)
        events = trig.events()
        assert [e.trigger_id for e in events] == [1, 2, 3]
        assert all(len(c.asked) == 3 for c in cams.values())
        assert all(e.controller_us * 1000 <= min(cams["left"].asked[i], cams["right"].asked[i]) + 1000
                   for i, e in enumerate(events))  # stamped when fired, before the cameras were asked
        assert (events[0].strobe_width_us, events[0].lines_mask) == (1500, 0b11)
        assert trig.status()["next_trigger_id"] == 4 and trig.counters == {"fired": 3, "camera_errors": 0,
                                                                          "reconnects": 0}
        with pytest.raises(DeviceTimeout, match="no trigger event within 0.05 s"):
            trig.wait_event(0.05)
    with pytest.raises(LinkClosed, match="not open"):
        trig.arm()


def test_a_camera_that_takes_no_frame_still_gets_its_trigger_counted():
    cams = {"left": Camera(fail_at=2), "right": Camera()}
    with SoftwareTrigger() as trig:
        trig.bind_cameras(cams)
        trig.arm()
        trig.fire(3)
        assert [e.trigger_id for e in trig.events()] == [1, 2, 3]  # the pair of trigger 2 becomes a drop
        assert trig.counters["camera_errors"] == 1


def test_free_run_fires_at_the_rate_until_stopped_or_disarmed():
    cams = {"left": Camera(), "right": Camera()}
    with SoftwareTrigger() as trig:
        trig.bind_cameras(cams)
        trig.arm()
        trig.start_rate(50.0)
        assert trig.status()["running"]
        time.sleep(0.3)
        trig.stop()
        n = len(trig.events(0.05))
        assert 3 <= n <= 17 and not trig.status()["running"]  # about 15; never early
        time.sleep(0.1)
        assert trig.events() == []  # nothing after stop
        trig.start_rate(50.0)
        trig.disarm()
        time.sleep(0.1)
        trig.events()
        assert trig.events(0.1) == []
