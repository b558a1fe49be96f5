"""Serial fault handling of the trigger controller and GRBL drivers, against the twins through real ptys.

Each test injects one fault the real rig meets (USB unplug and replug, line noise,
a bad CRC, a reply nobody asked for, a controller fault, a stalled move) and checks
that the driver reports it clearly and promptly, counts it, and keeps working.
"""

import os
import re
import threading
import time

import pytest

from device.drivers.errors import DeviceTimeout, LinkClosed
from device.drivers.grbl_turntable import GrblError, GrblTurntable
from device.drivers.reconnect import retry_with_backoff
from device.drivers.trigger_controller import ControllerFault, TriggerController
from hil_sim.grbl_twin import GrblTwin
from hil_sim.trigger_twin import TriggerControllerTwin
from protocol import controller as c
from protocol.framing import encode_frame
from tests.scripted_serial import ScriptedSerial

PROMPT_S = 0.2  # how soon a waiting call must notice the unplug


def fails_after(action, call, delay_s=0.1):
    """Run call() in a thread, run action() delay_s later; return (exception, seconds from action to failure)."""
    out = {}

    def run():
        try:
            call()
        except Exception as e:
            out["error"], out["t"] = e, time.monotonic()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    time.sleep(delay_s)
    t_action = time.monotonic()
    action()
    th.join(timeout=5.0)
    assert not th.is_alive(), "the waiting call hung after the fault"
    assert "error" in out, "the waiting call returned instead of failing"
    return out["error"], out["t"] - t_action


def pty_delivered():
    """The kernel moves pty bytes asynchronously: give an injected line time to reach the driver's side."""
    time.sleep(0.05)


def wait_for(predicate, timeout_s=1.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


# ---- the backoff helper -----------------------------------------------------------
def test_backoff_doubles_up_to_the_cap_and_stops_at_the_deadline():
    now = [0.0]
    sleeps = []

    def sleep(s):
        sleeps.append(s)
        now[0] += s

    def attempt():
        raise LinkClosed("gone")

    with pytest.raises(DeviceTimeout, match=r"dev \(x\): did not come back within 3 s \(6 attempts; last: gone\)"):
        retry_with_backoff(attempt, "dev (x)", 3.0, (0.25, 1.0), clock=lambda: now[0], sleep=sleep)
    assert sleeps == [0.25, 0.5, 1.0, 1.0, 0.25]  # the last wait is cut to the deadline


def test_backoff_does_not_retry_a_permanent_error():
    calls = []

    def attempt():
        calls.append(1)
        raise ValueError("wrong firmware")

    with pytest.raises(ValueError):
        retry_with_backoff(attempt, "dev", 5.0)
    assert calls == [1]


# ---- trigger controller -----------------------------------------------------------
@pytest.fixture
def controller():
    twin = TriggerControllerTwin()
    tc = TriggerController(twin.port, timeout_s=0.5).open()
    tc.hello()
    yield twin, tc
    tc.close()
    twin.close()


def test_twin_port_is_a_stable_symlink_across_replug(controller):
    twin, _ = controller
    first = os.path.realpath(twin.port)
    assert first.startswith("/dev/pts/")
    twin.unplug()
    assert not os.path.exists(twin.port)  # the cable is out: nothing to open
    twin.replug()
    assert os.path.realpath(twin.port).startswith("/dev/pts/") and twin.port != first


def test_unplug_during_a_request_fails_it_at_once(controller):
    twin, tc = controller
    tc.timeout_s = 3.0
    twin.inject_drop_next_reply()  # the request would otherwise wait its full timeout
    err, after = fails_after(twin.unplug, tc.status)
    assert isinstance(err, LinkClosed) and after < PROMPT_S
    assert re.search(re.escape(f"trigger controller ({twin.port})") + r".*GET_STATUS", str(err))
    assert not tc.connected
    with pytest.raises(LinkClosed, match="cannot send ARM"):
        tc.arm()


def test_unplug_while_waiting_for_an_event_fails_at_once(controller):
    twin, tc = controller
    tc.arm()
    err, after = fails_after(twin.unplug, lambda: tc.wait_event(3.0))
    assert isinstance(err, LinkClosed) and after < PROMPT_S
    assert twin.port in str(err) and "trigger event" in str(err)


def test_replug_then_reconnect_restores_configuration_and_fires_again(controller):
    twin, tc = controller
    tc.configure_lines(0b01, 300)
    tc.set_strobe(100, 1500)
    tc.set_dimming(1, 40000)
    tc.arm()
    tc.fire()
    assert tc.wait_event(1.0).trigger_id == 1
    twin.unplug()
    twin.replug()  # a power cycle: defaults, disarmed, ids from 1
    assert (twin.logic.lines_mask, twin.logic.pulse_us, twin.pwm) == (0b11, 100, {})
    info = tc.reconnect(timeout_s=2.0)
    assert info["protocol"] == c.PROTOCOL_VERSION
    assert tc.connected and tc.reconnects == 1 and tc.counters["reconnects"] == 1
    assert (twin.logic.lines_mask, twin.logic.pulse_us) == (0b01, 300)
    assert (twin.logic.strobe_delay_us, twin.logic.strobe_width_us) == (100, 1500)
    assert twin.pwm == {1: 40000}
    assert not tc.status()["armed"]  # the caller re-arms: the driver does not fire by itself
    tc.arm()
    tc.fire()
    ev = tc.wait_event(1.0)
    assert (ev.trigger_id, ev.lines_mask, ev.strobe_delay_us, ev.strobe_width_us) == (1, 0b01, 100, 1500)
    assert tc.counters["event_seq_gaps"] == 0  # the restarted event counter is not a gap


def test_reconnect_waits_with_backoff_until_the_device_returns(controller):
    twin, tc = controller
    twin.unplug()
    threading.Timer(0.3, twin.replug).start()
    t0 = time.monotonic()
    tc.reconnect(timeout_s=3.0, backoff=(0.05, 0.2))
    assert 0.3 <= time.monotonic() - t0 < 1.0
    assert tc.status()["fault"] == 0


def test_reconnect_while_the_device_stays_away_times_out(controller):
    twin, tc = controller
    twin.unplug()
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=re.escape(f"trigger controller ({twin.port}): did not come back "
                                                      f"within 0.4 s")):
        tc.reconnect(timeout_s=0.4, backoff=(0.05, 0.1))
    assert 0.4 <= time.monotonic() - t0 < 0.7
    assert not tc.connected and tc.reconnects == 0


def test_bad_crc_is_counted_and_the_next_request_succeeds(controller):
    twin, tc = controller
    tc.timeout_s = 0.2
    twin.inject_bad_crc_next_frame()
    with pytest.raises(DeviceTimeout, match="no reply to GET_STATUS"):
        tc.status()
    counters = tc.counters
    assert (counters["bad_crc"], counters["bad_cobs"], counters["corrupt_frames"]) == (1, 0, 1)
    assert tc.status()["fault"] == 0


@pytest.mark.parametrize("seq", [0, 1], ids=["never-used-seq", "old-request-seq"])
def test_unexpected_reply_is_counted_and_dropped(controller, seq):
    twin, tc = controller  # HELLO used seq 1 and has been answered
    twin.inject_unexpected_reply(seq=seq)
    assert wait_for(lambda: tc.counters["unmatched_replies"] == 1)
    tc.arm()
    assert tc.status()["armed"]
    assert tc.counters["unmatched_replies"] == 1


def test_reply_of_the_wrong_type_does_not_answer_the_request():
    """An ACK under GET_STATUS's seq must not be taken for the STATUS (it has no fields to read)."""
    status = c.encode(c.STATUS, 1, armed=1, running=0, next_trigger_id=7, controller_us=5, fault=0)
    fake = ScriptedSerial([(b"\x00", b""),
                           (encode_frame(c.encode(c.GET_STATUS, 1)), encode_frame(c.encode(c.ACK, 1)) +
                            encode_frame(status))])
    with TriggerController("fake://trigger", timeout_s=0.5, serial_factory=lambda p, b: fake) as tc:
        assert tc.status()["next_trigger_id"] == 7
        assert tc.counters["mismatched_replies"] == 1


def test_fault_while_waiting_for_an_event_is_raised_at_once(controller):
    twin, tc = controller
    tc.arm()
    err, after = fails_after(lambda: twin.inject_fault(c.FAULT_HARDWARE, "strobe over-temperature"),
                             lambda: tc.wait_event(3.0))
    assert isinstance(err, ControllerFault) and after < PROMPT_S
    assert err.code == c.FAULT_HARDWARE and "strobe over-temperature" in str(err)
    assert tc.counters["faults"] == 1
    tc.disarm()
    tc.arm()
    tc.fire()
    assert tc.wait_event(1.0).trigger_id == 1


# ---- GRBL turntable ---------------------------------------------------------------
FAST = dict(steps_per_unit=80.0, max_rate_deg_s=360.0, accel_deg_s2=720.0)


@pytest.fixture
def turntable():
    twin = GrblTwin(homing_enabled=True, **FAST)  # starts locked: open() must unlock it
    tt = GrblTurntable(twin.port, timeout_s=0.5, banner_wait_s=0.1).open()
    yield twin, tt
    tt.close()
    twin.close()


def test_grbl_unplug_during_wait_settled_fails_at_once(turntable):
    twin, tt = turntable
    tt.move_to(90.0)  # 0.7 s
    err, after = fails_after(twin.unplug, lambda: tt.wait_settled(90.0, timeout_s=3.0))
    assert isinstance(err, LinkClosed) and after < PROMPT_S
    assert f"turntable ({twin.port})" in str(err)
    assert not tt.connected
    t0 = time.monotonic()
    with pytest.raises(LinkClosed, match="reconnect"):
        tt.status()
    assert time.monotonic() - t0 < 0.05  # no waiting on a dead port


def test_grbl_replug_then_reconnect_redoes_the_handshake(turntable):
    twin, tt = turntable
    tt.move_to(10.0)
    tt.wait_settled(10.0)
    twin.unplug()
    twin.replug()  # boots into the homing lock again
    assert twin.state == "Alarm"
    tt.reconnect(timeout_s=2.0)
    assert tt.connected and tt.reconnects == 1
    assert twin.commands.count("$X") == 2 and twin.commands.count("$$") == 2
    assert tt.status() == ("Idle", 10.0)
    tt.move_to(20.0)
    assert tt.wait_settled(20.0) == 20.0


def test_grbl_reconnect_while_the_device_stays_away_times_out(turntable):
    twin, tt = turntable
    twin.unplug()
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=re.escape(f"turntable ({twin.port}): did not come back within 0.3 s")):
        tt.reconnect(timeout_s=0.3, backoff=(0.05, 0.1))
    assert 0.3 <= time.monotonic() - t0 < 0.6
    assert not tt.connected


def test_grbl_garbage_line_is_counted_and_not_returned(turntable):
    twin, tt = turntable
    twin.inject_garbage_line()
    pty_delivered()
    assert [line[:4] for line in tt.command("$G")] == ["[GC:"]
    assert tt.counters["garbage_lines"] == 1
    assert tt.status() == ("Idle", 0.0)


def test_grbl_unexpected_ok_is_not_taken_for_the_next_command(turntable):
    twin, tt = turntable
    twin.inject_unexpected_ok()
    pty_delivered()
    with pytest.raises(GrblError, match="error:20"):  # the stray ok must not pass for G5's answer
        tt.command("G5 X1")
    assert tt.counters["unexpected_replies"] == 1
    assert [line[:4] for line in tt.command("$G")] == ["[GC:"]  # still in step


def test_grbl_injected_error_fails_one_command_only(turntable):
    twin, tt = turntable
    twin.inject_error_next_command(20)
    with pytest.raises(GrblError, match="'G90 G0 X10.000' rejected with error:20"):
        tt.move_to(10.0)
    assert twin.position_deg == 0.0
    tt.move_to(10.0)
    assert tt.wait_settled(10.0) == 10.0


def test_grbl_unparseable_status_report_is_counted_and_skipped():
    fake = ScriptedSerial([
        (b"$$\n", b"$100=80.000\r\nok\r\n"),
        (b"?", b"<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n"),
        (b"?", b"<Idle|FS:0,0>\r\n<Idle|MPos:5.000,0.000,0.000|FS:0,0>\r\n"),
    ], b"\r\nGrbl 1.1h ['$' for help]\r\n")
    with GrblTurntable("fake://grbl", timeout_s=0.3, serial_factory=lambda p, b: fake) as tt:
        assert tt.status() == ("Idle", 5.0)
        assert tt.counters["bad_status_reports"] == 1


def test_grbl_stalled_move_times_out_with_a_clear_message(turntable):
    twin, tt = turntable
    twin.inject_stall_next_move(0.5)
    tt.move_to(45.0)  # would take 0.5 s; stalls at 22.5 deg
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=r"not settled at 45.000 deg within 0.8 s \(state Run, at 22.5\d+ deg; "
                                            r"no movement for 0\.\d+ s: stalled\?\)"):
        tt.wait_settled(45.0, timeout_s=0.8)
    assert time.monotonic() - t0 < 1.0
    assert twin.state == "Run" and twin.position_deg == 22.5
