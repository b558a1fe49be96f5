"""GRBL turntable: the driver's exact bytes, and driver + GrblTwin through a real pty."""

import re
import time

import pytest

from device.drivers.grbl_turntable import GrblAlarm, GrblError, GrblTurntable, parse_status
from device.drivers.errors import DeviceTimeout
from hil_sim.grbl_twin import GrblTwin
from tests.scripted_serial import ScriptedSerial


BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
OPEN_SCRIPT = [
    (b"$$\n", b"$0=10\r\n$22=0\r\n$100=80.000\r\n$110=21600.000\r\n$120=720.000\r\nok\r\n"),
    (b"?", b"<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:1.000,0.000,0.000>\r\n"),
]


def scripted(script, initial=BANNER, **kw):
    fake = ScriptedSerial(OPEN_SCRIPT + script, initial)
    tt = GrblTurntable("fake://grbl", timeout_s=0.3, serial_factory=lambda p, b: fake, **kw)
    return tt, fake


def test_exact_bytes_move_and_status():
    tt, fake = scripted([
        (b"G90 G0 X45.000\n", b"ok\r\n"),
        (b"?", b"<Run|MPos:12.500,0.000,0.000|FS:21600,0>\r\n"),
        (b"?", b"<Idle|WPos:44.000,0.000,0.000|FS:0,0>\r\n"),  # WPos + the WCO seen at open
        (b"G90 G1 X-10.000 F600.0\n", b"ok\r\n"),
    ])
    with tt:
        assert tt.steps_per_degree == 80.0
        tt.move_to(45)
        assert tt.status() == ("Run", 12.5)
        assert tt.wait_settled(45.0) == 45.0
        tt.move_to(-10, feed_deg_min=600)
    assert fake.script == []


def test_steps_per_degree_is_written_when_it_differs():
    tt, fake = scripted([], steps_per_degree=160.0)
    fake.script.insert(1, (b"$100=160.000\n", b"ok\r\n"))
    with tt:
        assert tt.steps_per_degree == 160.0
    assert fake.script == []


def test_soft_reset_when_banner_was_missed():
    tt, fake = scripted([], initial=b"", banner_wait_s=0.05)
    fake.script.insert(0, (b"\x18", BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"))
    fake.script[-1] = (b"?", b"<Alarm|MPos:0.000,0.000,0.000|FS:0,0>\r\n")
    fake.script.append((b"$X\n", b"[MSG:Caution: Unlocked]\r\nok\r\n"))
    with tt:
        assert "[MSG:Caution: Unlocked]" in tt.messages
    assert fake.script == []


def test_error_code_is_named():
    tt, _ = scripted([(b"G90 G0 X10.000\n", b"error:9\r\n")])
    with tt, pytest.raises(GrblError, match=r"turntable \(fake://grbl\): 'G90 G0 X10.000' rejected with "
                                            r"error:9: G-code locked out during alarm") as e:
        tt.move_to(10)
    assert e.value.code == 9


def test_alarm_during_wait_is_named():
    tt, _ = scripted([(b"?", b"ALARM:1\r\n<Alarm|MPos:3.000,0.000,0.000|FS:0,0>\r\n")])
    with tt, pytest.raises(GrblAlarm, match=r"ALARM:1: Hard limit triggered") as e:
        tt.wait_settled(45.0)
    assert e.value.code == 1


def test_silent_device_times_out():
    fake = ScriptedSerial([(b"\x18", b"")])
    tt = GrblTurntable("fake://grbl", timeout_s=0.1, banner_wait_s=0.05, serial_factory=lambda p, b: fake)
    with pytest.raises(DeviceTimeout, match=r"turntable \(fake://grbl\): no GRBL banner"):
        tt.open()


def test_parse_status_fields():
    state, f = parse_status("<Hold:0|MPos:1.500,2.000,0.000|Bf:15,128|FS:0,0|Pn:X>")
    assert state == "Hold" and f["MPos"] == [1.5, 2.0, 0.0] and f["Bf"] == [15, 128] and f["Pn"] == "X"
    with pytest.raises(ValueError):
        parse_status("ok")


# ---- driver + twin through a real pty ----------------------------------------------
FAST = dict(steps_per_unit=80.0, max_rate_deg_s=360.0, accel_deg_s2=720.0)


@pytest.fixture
def turntable():
    twin = GrblTwin(**FAST)
    tt = GrblTurntable(twin.port, timeout_s=1.0, banner_wait_s=0.1).open()
    yield twin, tt
    tt.close()
    twin.close()


def test_move_to_45_takes_the_profile_time(turntable):
    twin, tt = turntable
    assert tt.steps_per_degree == 80.0
    t0 = time.monotonic()
    tt.move_to(45.0)
    time.sleep(0.25)  # mid-move: a triangle profile, 2*sqrt(45/720) = 0.5 s long
    state, pos = tt.status()
    assert state == "Run" and 5.0 < pos < 40.0  # 22.5 deg at 0.25 s
    tt.wait_settled(45.0, tol_deg=0.01, timeout_s=2.0)
    elapsed = time.monotonic() - t0
    assert 0.48 <= elapsed <= 0.8
    assert tt.status() == ("Idle", 45.0)
    assert twin.position_deg == 45.0


def test_feed_move_is_trapezoidal_and_quantised(turntable):
    twin, tt = turntable
    t0 = time.monotonic()
    tt.move_to(20.003, feed_deg_min=3600)  # 60 deg/s cruise: 20/60 + 60/720 = 0.417 s
    tt.wait_settled(20.003, timeout_s=2.0)
    elapsed = time.monotonic() - t0
    assert 0.40 <= elapsed <= 0.7
    assert twin.position_deg == 20.0  # 1600.24 steps -> 1600 whole steps
    assert tt.status() == ("Idle", 20.0)


def test_bad_command_raises_grbl_error(turntable):
    twin, tt = turntable
    with pytest.raises(GrblError, match=re.escape(f"turntable ({twin.port}): 'G5 X1' rejected with error:20: Unsupported")):
        tt.command("G5 X1")
    with pytest.raises(GrblError, match="error:2"):
        tt.command("G0 X")
    with pytest.raises(GrblError, match="error:22"):
        tt.command("G1 X5")  # no feed rate yet
    assert tt.status() == ("Idle", 0.0)


def test_homing_required_starts_in_alarm():
    twin = GrblTwin(homing_enabled=True, initial_deg=10.0, **FAST)
    try:
        with GrblTurntable(twin.port, timeout_s=1.0, banner_wait_s=0.1, unlock_on_open=False) as tt:
            assert tt.status() == ("Alarm", 10.0)
            with pytest.raises(GrblError, match="error:9"):
                tt.move_to(5.0)
            t0 = time.monotonic()
            tt.home(timeout_s=2.0)
            assert time.monotonic() - t0 >= 0.2  # seek (0.24 s) + pull-off
            assert tt.status() == ("Idle", 0.0)
            tt.move_to(5.0)
            tt.wait_settled(5.0)
    finally:
        twin.close()


def test_alarm_mid_move_stops_the_table(turntable):
    twin, tt = turntable
    tt.move_to(90.0)
    time.sleep(0.1)
    twin.inject_alarm(1)
    with pytest.raises(GrblAlarm, match="ALARM:1"):
        tt.wait_settled(90.0)
    stopped = twin.position_deg
    time.sleep(0.05)
    assert 0.0 < stopped < 90.0 and twin.position_deg == stopped
