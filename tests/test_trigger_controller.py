"""Trigger controller: firmware logic, the driver's exact bytes, and driver + twin over a real pty."""

import re
import statistics
import time

import pytest

from device.drivers.errors import DeviceTimeout, LinkClosed
from device.drivers.trigger_controller import DeviceNack, TriggerController
from device.firmware.trigger_logic import ControllerLogic
from hil_sim.trigger_twin import TriggerControllerTwin
from protocol import controller as c
from protocol import framing
from tests.scripted_serial import ScriptedSerial


def H(s):
    return bytes.fromhex(s)


HELLO_1 = H("04 01 01 01 03 f6 75 00")
HELLO_REPLY_1 = H("04 01 82 01 0e 01 05 30 2e 31 2e 30 03 61 62 63 51 01 00")  # 0.1.0 / abc
ARM_2 = H("04 01 05 02 03 7f e6 00")
ACK_2 = H("04 01 80 02 03 af 4c 00")
FIRE_3 = H("04 01 07 03 02 01 03 84 89 00")
ACK_3 = H("04 01 80 03 03 9c 7d 00")
EVENT_1 = H("03 01 c0 01 02 01 01 01 04 40 e2 01 01 01 01 01 02 32 01 01 01 01 01 01 02 03 03 a0 f4 00")
FIRE_4 = H("04 01 07 04 02 01 03 d5 a4 00")
NACK_4_NOT_ARMED = H("04 01 81 04 05 05 07 86 d2 00")


def scripted(script, timeout_s=0.5):
    fake = ScriptedSerial(script)
    tc = TriggerController("fake://trigger", timeout_s=timeout_s, serial_factory=lambda p, b: fake)
    return tc, fake


def test_exact_bytes_hello_arm_fire():
    tc, fake = scripted([(b"\x00", b""), (HELLO_1, HELLO_REPLY_1), (ARM_2, ACK_2),
                         (FIRE_3, ACK_3 + EVENT_1), (FIRE_4, b"\x13\x37\x00" + NACK_4_NOT_ARMED)])
    with tc:
        assert tc.hello() == {"protocol": 1, "firmware": "0.1.0", "build": "abc"}
        tc.arm()
        before = time.monotonic_ns()
        tc.fire()
        ev = tc.wait_event(0.5)
        assert (ev.trigger_id, ev.controller_us, ev.strobe_delay_us, ev.strobe_width_us, ev.lines_mask) == \
            (1, 123456, 50, 0, 3)
        assert before <= ev.host_ns <= time.monotonic_ns()
        with pytest.raises(DeviceNack, match=r"FIRE refused: not armed") as e:
            tc.fire()
        assert e.value.reason == c.NACK_NOT_ARMED
        assert tc.counters["corrupt_frames"] == 1  # the 13 37 garbage before the NACK
    assert fake.script == []


def test_reply_timeout_names_device_and_request():
    tc, _ = scripted([(b"\x00", b""), (HELLO_1, b"")], timeout_s=0.15)
    with tc, pytest.raises(DeviceTimeout, match=r"trigger controller \(fake://trigger\): no reply to HELLO"):
        tc.hello()


def test_protocol_version_mismatch_is_clear():
    reply = c.encode(c.HELLO_REPLY, 1, version=2, protocol=2, firmware="9.9", build="future")
    from protocol.framing import encode_frame
    tc, _ = scripted([(b"\x00", b""), (HELLO_1, encode_frame(reply))])
    with tc, pytest.raises(Exception, match="firmware speaks protocol 2, this driver speaks 1"):
        tc.hello()


# ---- firmware logic on a fake clock -------------------------------------------
class RecordingHw:
    def __init__(self):
        self.fired, self.pwm, self.safe = [], {}, 0

    def fire(self, trigger_id, lines_mask, pulse_us, strobe_delay_us, strobe_width_us):
        self.fired.append(trigger_id)
        return None

    def set_pwm(self, channel, level):
        self.pwm[channel] = level

    def safe_state(self):
        self.safe += 1


def req(msg_type, seq=1, **fields):
    return c.encode(msg_type, seq, **fields)


def test_logic_free_run_schedule_and_overruns():
    now = [1_000_000]
    hw = RecordingHw()
    logic = ControllerLogic(hw, lambda: now[0])
    logic.handle(req(c.ARM))
    assert c.decode(logic.handle(req(c.START_RATE, rate_mhz=20_000))[0]).type == c.ACK
    times = []
    for _ in range(10):
        for p in logic.poll():
            times.append(c.decode(p)["controller_us"])
        now[0] += 10_000  # poll every 10 ms
    assert hw.fired == [1, 2] and times == [1_000_000, 1_050_000]
    now[0] += 200_000  # stalled: slots at 1.10, 1.15 ... 1.30 s are all due now
    assert [c.decode(p)["trigger_id"] for p in logic.poll()] == [3]  # one late trigger, not a burst
    assert logic.overruns == 4
    now[0] += 49_999
    assert logic.poll() == []
    now[0] += 1  # back on the original grid: 1.35 s
    assert [c.decode(p)["controller_us"] for p in logic.poll()] == [1_350_000]
    logic.handle(req(c.STOP))
    now[0] += 1_000_000
    assert logic.poll() == []


def test_logic_burst_fires_at_the_shortest_period():
    now = [0]
    hw = RecordingHw()
    logic = ControllerLogic(hw, lambda: now[0])
    logic.handle(req(c.ARM))
    logic.handle(req(c.CONFIGURE_LINES, lines_mask=1, pulse_us=400))
    replies = [c.decode(p) for p in logic.handle(req(c.FIRE, 7, count=3))]
    assert [(m.type, m.seq) for m in replies] == [(c.ACK, 7), (c.TRIGGER_EVENT, 0)]
    assert c.decode(logic.handle(req(c.FIRE, 8))[0])["reason"] == c.NACK_BUSY
    times = []
    for _ in range(20):
        now[0] += 100
        times += [c.decode(p)["controller_us"] for p in logic.poll()]
    assert hw.fired == [1, 2, 3] and times == [500, 1000]  # 400 us pulse + 100 us gap


def test_logic_rejects_other_protocol_versions():
    logic = ControllerLogic(RecordingHw(), lambda: 0)
    r = c.decode(logic.handle(c.encode(c.ARM, 3, version=2))[0])
    assert (r.type, r.seq, r["reason"]) == (c.NACK, 3, c.NACK_BAD_VERSION)
    assert not logic.armed


def test_logic_rejects_rate_faster_than_pulse_and_strobe():
    logic = ControllerLogic(RecordingHw(), lambda: 0)
    logic.handle(req(c.ARM))
    logic.handle(req(c.SET_STROBE, delay_us=500, width_us=1500))
    r = c.decode(logic.handle(req(c.START_RATE, rate_mhz=1_000_000))[0])  # 1 kHz < 2.1 ms busy
    assert (r.type, r["reason"]) == (c.NACK, c.NACK_BAD_ARGUMENT)


def test_logic_fault_disarms_until_disarm_clears_it():
    hw = RecordingHw()
    logic = ControllerLogic(hw, lambda: 0)
    logic.handle(req(c.ARM))
    logic.raise_fault(c.FAULT_HARDWARE, "strobe driver hot")
    fault = c.decode(logic.poll()[0])
    assert (fault.type, fault["code"], fault["text"]) == (c.FAULT, c.FAULT_HARDWARE, "strobe driver hot")
    assert c.decode(logic.handle(req(c.ARM))[0])["reason"] == c.NACK_FAULTED
    logic.handle(req(c.DISARM))
    assert c.decode(logic.handle(req(c.ARM))[0]).type == c.ACK
    assert hw.safe == 2


def test_logic_nacks_unknown_and_malformed_with_seq():
    logic = ControllerLogic(RecordingHw(), lambda: 0)
    r = c.decode(logic.handle(bytes([1, 0x42, 9, 0]))[0])
    assert (r.type, r.seq, r["reason"], r["request_type"]) == (c.NACK, 9, c.NACK_UNKNOWN_TYPE, 0x42)
    r = c.decode(logic.handle(bytes([1, c.ARM, 10, 0, 99]))[0])
    assert (r.seq, r["reason"]) == (10, c.NACK_BAD_LENGTH)
    assert logic.handle(b"\x01") == []
    assert logic.decoder.errors == 3


# ---- driver + twin through a real pty --------------------------------------------
@pytest.fixture
def rig():
    fired = []
    twin = TriggerControllerTwin(on_fire=lambda *a: fired.append(a))
    tc = TriggerController(twin.port, timeout_s=0.5).open()
    yield twin, tc, fired
    tc.close()
    twin.close()


def test_twin_hello_arm_fire(rig):
    twin, tc, fired = rig
    hello = tc.hello()
    assert hello["protocol"] == c.PROTOCOL_VERSION and hello["firmware"] == "0.1.0"
    tc.configure_lines(0b11, 200)
    tc.set_strobe(100, 1500)
    tc.set_dimming(1, 40000)
    tc.arm()
    tc.fire()
    e1 = tc.wait_event(1.0)
    tc.fire()
    e2 = tc.wait_event(1.0)
    assert (e1.trigger_id, e2.trigger_id) == (1, 2)
    assert e2.controller_us > e1.controller_us and e2.host_ns > e1.host_ns
    assert (e1.lines_mask, e1.strobe_delay_us, e1.strobe_width_us) == (0b11, 100, 1500)
    assert fired == [(1, e1.controller_us, 0b11, 100, 1500), (2, e2.controller_us, 0b11, 100, 1500)]
    assert abs(e1.controller_us - e1.host_ns // 1000) > 1_000_000  # the controller's own clock
    assert twin.pwm == {1: 40000}
    st = tc.status()
    assert st["armed"] and not st["running"] and st["next_trigger_id"] == 3 and st["fault"] == 0


def test_twin_fire_when_disarmed_is_refused(rig):
    twin, tc, fired = rig
    with pytest.raises(DeviceNack, match=re.escape(f"({twin.port}): FIRE refused: not armed")) as e:
        tc.fire()
    assert e.value.reason == c.NACK_NOT_ARMED
    assert fired == [] and twin.fired == 0


def test_twin_free_run_20hz(rig):
    twin, tc, fired = rig
    tc.arm()
    tc.start_rate(20.0)
    events = tc.events(1.0)
    tc.stop()
    assert 18 <= len(events) <= 22
    ids = [e.trigger_id for e in events]
    assert ids == list(range(1, len(ids) + 1))
    period = statistics.median(b.controller_us - a.controller_us for a, b in zip(events, events[1:]))
    assert abs(period - 50_000) < 2_000
    tc.events(0.05)  # one may have been in flight when STOP was sent
    assert tc.events(0.2) == []
    assert tc.counters["event_seq_gaps"] == 0


def test_twin_corrupt_reply_is_counted_and_times_out(rig):
    twin, tc, _ = rig
    tc.timeout_s = 0.2
    twin.inject_corrupt_next_frame()
    with pytest.raises(DeviceTimeout, match="no reply to GET_STATUS"):
        tc.status()
    assert tc.counters["corrupt_frames"] == 1
    assert tc.status()["fault"] == 0  # the link recovers at the next frame


def test_twin_dropped_reply_times_out_then_recovers(rig):
    twin, tc, _ = rig
    tc.timeout_s = 0.1
    twin.inject_drop_next_reply()
    with pytest.raises(DeviceTimeout, match=r"no reply to ARM \(seq \d+\) within 0.1 s"):
        tc.arm()
    assert tc.status()["armed"]  # the ARM itself was executed
    assert tc.counters["corrupt_frames"] == 0


def test_twin_fault_reaches_driver(rig):
    twin, tc, _ = rig
    tc.arm()
    twin.inject_fault(c.FAULT_HARDWARE, "strobe over-temperature")
    deadline = time.monotonic() + 1.0
    while not tc.faults and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [(f.code, f.text) for f in tc.faults] == [(c.FAULT_HARDWARE, "strobe over-temperature")]
    with pytest.raises(DeviceNack, match="faulted"):
        tc.arm()
    tc.disarm()
    tc.arm()


def test_link_closed_is_a_clear_error(rig):
    twin, tc, _ = rig
    tc.hello()
    twin.close()
    t0 = time.monotonic()
    with pytest.raises(LinkClosed, match=re.escape(f"trigger controller ({twin.port})")):
        tc.status()
    with pytest.raises(LinkClosed):
        tc.wait_event(1.0)
    assert time.monotonic() - t0 < 0.4  # fails at once, not after the timeout


def test_keepalive_keeps_a_quiet_link_talking():
    """With keepalive_s, an idle driver sends GET_STATUS so the firmware's host-silence watchdog never trips."""
    received = {}
    for keepalive in (None, 0.1):
        twin = TriggerControllerTwin()
        try:
            tc = TriggerController(twin.port, keepalive_s=keepalive).open()
            try:
                tc.hello()  # the opening delimiter and HELLO have arrived once it answers
                start = twin._link.bytes_in
                time.sleep(0.6)
                received[keepalive] = twin._link.bytes_in - start
            finally:
                tc.close()
        finally:
            twin.close()
    assert received[None] == 0
    assert received[0.1] >= 3 * len(framing.encode_frame(c.encode(c.GET_STATUS, 1)))
