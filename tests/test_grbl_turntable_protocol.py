"""GRBL turntable driver against GRBL 1.1's serial interface, byte for byte on a scripted port (no twin).

GRBL 1.1 (gnea/grbl wiki, "Grbl v1.1 Interface"): a reset prints the banner
``Grbl 1.1h ['$' for help]``; every line sent is answered ``ok`` or ``error:N``;
``$$`` prints ``$N=value`` lines then ``ok``; ``$I`` prints ``[VER:...]`` and
``[OPT:...]`` then ``ok``; the realtime ``?`` (no newline, no ``ok``) is answered
with one status report ``<State|MPos:x,y,z|FS:feed,speed>`` (or ``WPos`` with a
``WCO`` offset field now and then); ``ALARM:N`` comes unasked; Ctrl-X (0x18) resets.
Lines end in CR LF.
"""

import pytest

from device.drivers.errors import DeviceTimeout
from device.drivers.grbl_turntable import GrblAlarm, GrblError, GrblTurntable
from tests.expected_protocol import ExpectedSerial, ProtocolMismatch, expected_protocol

BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
SETTINGS = b"$0=10\r\n$1=25\r\n$100=80.000\r\n$110=500.000\r\n$120=10.000\r\nok\r\n"
IDLE_0 = b"<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n"
OPEN = [(b"$$\n", SETTINGS), (b"?", IDLE_0)]


def turntable(port, **kw):
    kw.setdefault("steps_per_degree", 80.0)
    return GrblTurntable("/dev/ttyUSB0", serial_factory=lambda p, b: port, timeout_s=0.5, banner_wait_s=0.2,
                         poll_s=0.0, **kw)


def test_open_reads_the_settings_and_the_state():
    with expected_protocol(ExpectedSerial(OPEN, initial=BANNER)) as port:
        tt = turntable(port).open()
        assert tt.steps_per_degree == 80.0


def test_move_then_wait_until_idle_at_the_target():
    with expected_protocol(ExpectedSerial(OPEN + [
        (b"G90 G0 X45.000\n", b"ok\r\n"),
        (b"?", b"<Run|MPos:20.125,0.000,0.000|FS:500,0>\r\n"),
        (b"?", b"<Idle|MPos:45.000,0.000,0.000|FS:0,0>\r\n"),
    ], initial=BANNER)) as port:
        tt = turntable(port).open()
        tt.move_to(45.0)
        assert tt.wait_settled(45.0) == 45.0


def test_a_feed_move_is_g1_with_f():
    with expected_protocol(ExpectedSerial(OPEN + [(b"G90 G1 X-90.000 F1200.0\n", b"ok\r\n")],
                                          initial=BANNER)) as port:
        turntable(port).open().move_to(-90.0, feed_deg_min=1200.0)


def test_error_n_is_raised_with_its_meaning():
    with expected_protocol(ExpectedSerial(OPEN + [(b"G5 X1\n", b"error:20\r\n")], initial=BANNER)) as port:
        tt = turntable(port).open()
        with pytest.raises(GrblError, match="error:20: Unsupported or invalid g-code") as e:
            tt.command("G5 X1")
        assert e.value.code == 20


def test_build_info_lines_come_back_before_ok():
    with expected_protocol(ExpectedSerial(OPEN + [(b"$I\n", b"[VER:1.1h.20190825:]\r\n[OPT:V,15,128]\r\nok\r\n")],
                                          initial=BANNER)) as port:
        assert turntable(port).open().command("$I") == ["[VER:1.1h.20190825:]", "[OPT:V,15,128]"]


def test_a_different_steps_per_degree_is_written_to_100():
    with expected_protocol(ExpectedSerial([(b"$$\n", b"$100=250.000\r\nok\r\n"), (b"$100=80.000\n", b"ok\r\n"),
                                           (b"?", IDLE_0)], initial=BANNER)) as port:
        assert turntable(port).open().steps_per_degree == 80.0


def test_an_alarm_at_power_up_is_unlocked_with_x():
    with expected_protocol(ExpectedSerial([(b"$$\n", SETTINGS),
                                           (b"?", b"<Alarm|MPos:0.000,0.000,0.000|FS:0,0>\r\n"),
                                           (b"$X\n", b"[MSG:Caution: Unlocked]\r\nok\r\n")],
                                          initial=BANNER)) as port:
        tt = turntable(port).open()
        assert tt.messages == ["[MSG:Caution: Unlocked]"]


def test_no_banner_gets_a_soft_reset():
    with expected_protocol(ExpectedSerial([(b"\x18", BANNER)] + OPEN)) as port:
        turntable(port).open()


def test_work_position_plus_the_work_offset_is_the_machine_position():
    with expected_protocol(ExpectedSerial(OPEN + [
        (b"?", b"<Idle|WPos:10.000,0.000,0.000|FS:0,0|WCO:5.000,0.000,0.000>\r\n"),
        (b"?", b"<Idle|WPos:12.500,0.000,0.000|FS:0,0>\r\n"),          # WCO is sent only now and then
    ], initial=BANNER)) as port:
        tt = turntable(port).open()
        assert tt.status() == ("Idle", 15.0)
        assert tt.status() == ("Idle", 17.5)


def test_an_alarm_while_moving_names_its_code():
    with expected_protocol(ExpectedSerial(OPEN + [
        (b"G90 G0 X90.000\n", b"ok\r\n"),
        (b"?", b"ALARM:1\r\n<Alarm|MPos:12.000,0.000,0.000|FS:0,0>\r\n"),
    ], initial=BANNER)) as port:
        tt = turntable(port).open()
        tt.move_to(90.0)
        with pytest.raises(GrblAlarm, match="ALARM:1: Hard limit") as e:
            tt.wait_settled(90.0)
        assert e.value.code == 1


def test_no_ok_is_a_timeout_naming_the_line():
    with expected_protocol(ExpectedSerial(OPEN + [(b"$H\n", b"")], initial=BANNER)) as port:
        tt = turntable(port).open()
        with pytest.raises(DeviceTimeout, match=r"no reply to '\$H'"):
            tt.home(timeout_s=0.1)


def test_the_fake_port_catches_a_wrong_line():
    port = ExpectedSerial(OPEN)
    with pytest.raises(ProtocolMismatch, match=r"wrote .*'\?'.* expected .*'\$\$\\n'"):
        port.write(b"?")
