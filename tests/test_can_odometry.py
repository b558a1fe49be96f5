"""WBSD odometry: the DBC bytes, the driver's distance bookkeeping, and driver + twin on python-can's virtual bus."""

import threading
import time
import uuid

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device.drivers.can_odometry import (
    DISTANCE_WRAP_RAW,
    CanOdometry,
    OdometryStale,
    WbsdDecodeError,
    decode_wbsd,
    encode_wbsd,
    pgn_of,
    wbsd_arbitration_id,
    wbsd_message,
)
from device.drivers.errors import DeviceError, DeviceTimeout, LinkClosed
from hil_sim.vehicle_twin import FlakyBusFactory, VehicleTwin, wbsd_payload

# 1.5 m/s = 1500 = 0x05DC; 123.456 m = 123456 = 0x0001E240; power time n/a; forward | key not off << 2 | n/a | n/a
KNOWN_FRAME = bytes([0xDC, 0x05, 0x40, 0xE2, 0x01, 0x00, 0xFF, 0xF5])
PERIOD = 0.01  # the twin broadcasts 10x faster than a tractor to keep the tests short


def wbsd(counter_mm, speed_mm_s=1500, sa=0xF0, data=None):
    payload = data if data is not None else wbsd_payload(speed_mm_s / 1000, counter_mm)
    return can.Message(arbitration_id=wbsd_arbitration_id(sa), is_extended_id=True, data=payload)


@pytest.fixture
def channel():
    return f"odo-{uuid.uuid4().hex}"  # one private virtual bus per test


@pytest.fixture
def offline(channel):
    """A driver on a bus nobody sends on; frames are fed to handle_message with chosen times."""
    odo = CanOdometry(channel, interface="virtual", stale_after_s=60, poll_s=0.005)
    yield odo
    odo.close()


def drive(channel, **kw):
    kw.setdefault("period_s", PERIOD)
    return VehicleTwin(channel, **kw)


def listen(channel, **kw):
    kw.setdefault("stale_after_s", 0.15)
    kw.setdefault("poll_s", 0.01)
    return CanOdometry(channel, interface="virtual", **kw)


def wait_until(pred, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return False


# ---- bytes --------------------------------------------------------------
def test_dbc_frame_id_is_priority_3_pgn_65096_from_the_tractor_ecu():
    msg = wbsd_message()
    assert msg.frame_id == 0x0CFE48F0 and msg.is_extended_frame and msg.length == 8
    assert pgn_of(msg.frame_id) == 65096
    assert wbsd_arbitration_id(0x2A) == 0x0CFE482A


def test_encode_known_values_gives_exact_bytes_from_dbc_and_from_twin():
    assert encode_wbsd(1.5, 123.456) == KNOWN_FRAME
    assert wbsd_payload(1.5, 123456) == KNOWN_FRAME


def test_decode_known_frame():
    f = decode_wbsd(KNOWN_FRAME)
    assert f.speed_m_s == pytest.approx(1.5)
    assert f.distance_raw_mm == 123456 and f.distance_m == pytest.approx(123.456)
    assert f.direction == "forward" and f.key_switch == "not off" and f.max_power_time_min is None


def test_decode_reverse_and_not_available_values():
    f = decode_wbsd(bytes([0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x1E, 0xF0]))
    assert f.speed_m_s is None and f.distance_raw_mm is None
    assert f.direction == "reverse" and f.key_switch == "off" and f.max_power_time_min == 30


def test_decode_wrong_length_raises():
    with pytest.raises(WbsdDecodeError, match="7 bytes"):
        decode_wbsd(KNOWN_FRAME[:7])


def test_pgn_of_pdu1_ignores_the_destination_byte():
    assert pgn_of(0x18EAFF00) == 0xEA00  # request PGN 59904 to the global address


# ---- distance bookkeeping (frames fed directly, times chosen) -------------
def test_distance_counts_from_the_first_frame(offline):
    now = time.monotonic_ns()
    offline.handle_message(wbsd(5000), now_ns=now - 100_000_000)
    offline.handle_message(wbsd(5150, speed_mm_s=1499), now_ns=now)
    assert offline.distance_m == pytest.approx(0.150)
    assert offline.speed_m_s == pytest.approx(1.499)


def test_counter_wrap_is_continuous_travel(offline):
    offline.handle_message(wbsd(DISTANCE_WRAP_RAW - 100), now_ns=0)
    offline.handle_message(wbsd(50), now_ns=100_000_000)
    assert offline.distance_m == pytest.approx(0.150)
    assert offline.wraps_seen == 1 and offline.resets_seen == 0


def test_ecu_distance_reset_keeps_travelled_distance(offline):
    offline.handle_message(wbsd(2_000_000), now_ns=0)
    offline.handle_message(wbsd(2_000_150), now_ns=100_000_000)
    offline.handle_message(wbsd(120), now_ns=200_000_000)  # counter restarted, 120 mm since
    assert offline.distance_m == pytest.approx(0.270)
    assert offline.resets_seen == 1 and offline.wraps_seen == 0


def test_implausible_jump_is_not_travel(offline):
    offline.handle_message(wbsd(1000), now_ns=0)
    offline.handle_message(wbsd(900_000_000), now_ns=100_000_000)  # 900 km in 0.1 s
    offline.handle_message(wbsd(900_000_100), now_ns=200_000_000)
    assert offline.distance_m == pytest.approx(0.100)
    assert offline.jumps_rejected == 1


def test_distance_not_available_does_not_move(offline):
    offline.handle_message(wbsd(1000), now_ns=0)
    offline.handle_message(wbsd(0, data=bytes([0xDC, 0x05, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xF5])), now_ns=10**8)
    offline.handle_message(wbsd(1100), now_ns=2 * 10**8)
    assert offline.distance_m == pytest.approx(0.100)
    assert offline.distance_not_available == 1


def test_other_pgns_and_source_addresses_are_ignored(channel):
    odo = CanOdometry(channel, interface="virtual", source_address=0xF0, stale_after_s=60)
    try:
        odo.handle_message(can.Message(arbitration_id=0x18FEF100, is_extended_id=True, data=bytes(8)))  # CCVS1
        odo.handle_message(wbsd(1000, sa=0x2A))
        odo.handle_message(can.Message(arbitration_id=0x123, is_extended_id=False, data=KNOWN_FRAME))
        assert odo.frames_ignored == 3 and odo.frames_decoded == 0
    finally:
        odo.close()


def test_on_distance_fires_once_per_step_even_for_a_big_frame(offline):
    calls = []
    offline.handle_message(wbsd(0), now_ns=0)
    unsubscribe = offline.on_distance(0.1, lambda n, d: calls.append((n, d)))
    offline.handle_message(wbsd(50), now_ns=10**8)
    offline.handle_message(wbsd(350), now_ns=2 * 10**8)
    assert calls == [(1, 0.35), (2, 0.35), (3, 0.35)]
    unsubscribe()
    offline.handle_message(wbsd(500), now_ns=3 * 10**8)
    assert len(calls) == 3


def test_a_failing_callback_does_not_stop_counting(offline):
    offline.handle_message(wbsd(0), now_ns=0)
    offline.on_distance(0.05, lambda n, d: 1 / 0)
    offline.handle_message(wbsd(100), now_ns=10**8)
    offline.handle_message(wbsd(200), now_ns=2 * 10**8)
    assert offline.distance_m == pytest.approx(0.2)


@settings(max_examples=200, deadline=None)
@given(frames=st.lists(st.tuples(st.binary(min_size=0, max_size=64), st.booleans(), st.booleans()), max_size=20))
def test_random_payloads_never_crash_and_are_only_counted(frames):
    odo = CanOdometry(f"fuzz-{uuid.uuid4().hex}", interface="virtual", stale_after_s=60, poll_s=0.001)
    try:
        for i, (data, remote, lie_about_dlc) in enumerate(frames):
            msg = can.Message(arbitration_id=0x0CFE48F0, is_extended_id=True, is_remote_frame=remote,
                              data=data, check=False)
            if lie_about_dlc:
                msg.dlc = (len(data) + 3) % 16
            odo.handle_message(msg, now_ns=i * 100_000_000)
        c = odo.counters
        assert c["decoded"] + c["undecodable"] == len(frames)
        expected_bad = sum(1 for d, r, lie in frames
                           if r or len(d) != 8 or (lie and (len(d) + 3) % 16 != len(d)))
        assert c["undecodable"] == expected_bad
        assert odo.distance_m >= 0
    finally:
        odo.close()


# ---- driver + twin on the virtual bus ------------------------------------
def test_speed_and_distance_follow_the_twin(channel):
    with listen(channel) as odo, drive(channel, speed_m_s=1.5, noise_m_s=0.02) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 3)
        speeds = []
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            speeds.append(odo.speed_m_s)
            time.sleep(0.02)
        assert all(abs(v - 1.5) < 0.1 for v in speeds)  # 5 sigma of the noise
        d0, t0 = odo.distance_m, time.monotonic()
        time.sleep(0.3)
        d1, t1 = odo.distance_m, time.monotonic()
        assert (d1 - d0) / (t1 - t0) == pytest.approx(1.5, rel=0.15)
        assert odo.direction == "forward"
        assert abs(twin.distance_m - odo.distance_m) < 0.1  # the first frame's offset plus a few frames


def test_wait_distance_returns_after_the_step(channel):
    with listen(channel) as odo, drive(channel, speed_m_s=1.5, noise_m_s=0.0) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 1)
        start, start_truth = odo.distance_m, twin.distance_m
        reached = odo.wait_distance(0.2, timeout_s=2.0)
        moved_truth = twin.distance_m - start_truth
        assert 0.2 - 1e-9 <= reached - start <= 0.2 + 0.06  # at most about one frame past the step
        assert moved_truth == pytest.approx(0.2, abs=0.05)


def test_wait_distance_times_out_while_standing(channel):
    with listen(channel) as odo, drive(channel, speed_m_s=0.0):
        assert wait_until(lambda: odo.frames_decoded >= 1)
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout, match="standing"):
            odo.wait_distance(0.1, timeout_s=0.2)
        assert 0.15 < time.monotonic() - t0 < 1.0


def test_on_distance_from_the_bus(channel):
    marks = []
    with listen(channel) as odo, drive(channel, speed_m_s=1.5, noise_m_s=0.0):
        assert wait_until(lambda: odo.frames_decoded >= 1)
        start = odo.distance_m
        odo.on_distance(0.1, lambda n, d: marks.append((n, d)))
        odo.wait_distance(0.35, timeout_s=2.0)
    assert [n for n, _ in marks] == [1, 2, 3]
    for n, d in marks:
        assert start + n * 0.1 - 0.02 <= d <= start + n * 0.1 + 0.05  # fired at the frame that passed the mark


def test_a_stop_is_seen_as_zero_speed_and_constant_distance(channel):
    with listen(channel) as odo, drive(channel, speed_m_s=1.5, stops=[(0.15, 0.4)]) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 1 and odo.speed_m_s == 0.0)
        d0 = odo.distance_m
        time.sleep(0.15)
        assert odo.speed_m_s == 0.0 and odo.distance_m == d0
        assert twin.distance_m == pytest.approx(0.15)
        assert wait_until(lambda: odo.speed_m_s > 1.0)  # drives on after the stop
        assert odo.distance_m > d0


def test_bus_stopped_makes_it_stale_with_an_error_naming_the_device(channel):
    with listen(channel, name="wheel odometry") as odo, drive(channel) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 2)
        assert not odo.stale
        twin.stop_bus()
        assert wait_until(lambda: odo.stale)
        with pytest.raises(OdometryStale, match="wheel odometry.*CAN bus stopped"):
            _ = odo.speed_m_s
        with pytest.raises(DeviceTimeout, match="no WBSD frame"):
            odo.wait_distance(0.5, timeout_s=0.1)
        twin.resume()
        assert wait_until(lambda: not odo.stale)
        odo.check()


def test_malformed_frames_are_counted_and_dropped(channel):
    with listen(channel) as odo, drive(channel) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 1)
        for kind in ("short", "empty", "long"):
            twin.inject_malformed(kind)
        assert wait_until(lambda: odo.frames_undecodable == 3)
        n = odo.frames_decoded
        assert wait_until(lambda: odo.frames_decoded > n + 2)  # still decoding
        assert "bytes" in odo.last_decode_error


def test_counter_wrap_on_the_bus(channel):
    with listen(channel) as odo, drive(channel, speed_m_s=1.5, noise_m_s=0.0,
                                       counter_start_m=DISTANCE_WRAP_RAW / 1000 - 0.1) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 1)
        odo.wait_distance(0.3, timeout_s=2.0)
        assert odo.wraps_seen == 1 and odo.resets_seen == 0
        assert twin.counter_mm < 1000
        assert abs(twin.distance_m - odo.distance_m) < 0.1


def test_ecu_counter_reset_on_the_bus(channel):
    with listen(channel) as odo, drive(channel, speed_m_s=1.5, noise_m_s=0.0, counter_start_m=500.0) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 1)
        odo.wait_distance(0.1, timeout_s=2.0)
        twin.reset_counter()
        assert wait_until(lambda: odo.resets_seen == 1), odo.counters
        before = odo.distance_m
        odo.wait_distance(0.1, timeout_s=2.0)
        assert odo.distance_m >= before + 0.1 - 1e-9  # mm counts; the float sum may round up
        assert odo.resets_seen == 1 and odo.jumps_rejected == 0
        assert abs(twin.distance_m - odo.distance_m) < 0.1


def test_no_frames_at_all_is_stale(channel):
    with listen(channel, name="odo-x") as odo:
        time.sleep(0.2)
        with pytest.raises(OdometryStale, match="odo-x.*no WBSD frame yet"):
            odo.check()


def test_close_wakes_a_waiter_with_link_closed(channel):
    odo = listen(channel, stale_after_s=10)
    errors = []

    def waiter():
        try:
            odo.wait_distance(1.0, timeout_s=5.0)
        except DeviceError as e:
            errors.append(e)
    t = threading.Thread(target=waiter)
    t.start()
    time.sleep(0.05)
    odo.close()
    t.join(2.0)
    assert len(errors) == 1 and isinstance(errors[0], LinkClosed)


def test_bus_receive_failure_is_a_link_error():
    class BrokenBus:
        def recv(self, timeout=None):
            raise can.CanOperationError("interface went down")

        def shutdown(self):
            pass

    odo = CanOdometry("can9", bus_factory=lambda **kw: BrokenBus(), stale_after_s=10)
    try:
        time.sleep(0.05)
        with pytest.raises(LinkClosed, match="can9.*interface went down"):
            odo.wait_distance(0.1, timeout_s=1.0)
    finally:
        odo.close()


def test_bus_that_cannot_open_is_a_device_error():
    def refuse(**kw):
        raise can.CanInterfaceNotImplementedError("no socketcan here")

    with pytest.raises(DeviceError, match="odometry.*can0.*cannot open"):
        CanOdometry("can0", bus_factory=refuse)


# ---- the bus going quiet, and the bus object failing ----------------------
def test_bus_stopped_then_resumed_distance_carries_on_without_a_jump(channel):
    with listen(channel) as odo, drive(channel, speed_m_s=1.5, noise_m_s=0.0) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 3)
        twin.stop_bus()
        assert wait_until(lambda: odo.stale)
        d_quiet = odo.distance_m
        time.sleep(0.1)
        assert odo.distance_m == d_quiet  # nothing counted while nothing arrives
        twin.resume()  # the vehicle kept moving: the first frame after the gap carries that travel
        assert wait_until(lambda: not odo.stale)
        odo.check()
        assert odo.distance_m > d_quiet + 0.2  # ~0.3 m driven during the 0.15 s + 0.1 s gap
        assert abs(twin.distance_m - odo.distance_m) < 0.1  # counted once: no jump beyond the real travel
        assert odo.jumps_rejected == 0 and odo.resets_seen == 0
        before = odo.distance_m
        assert odo.wait_distance(0.1, timeout_s=2.0) >= before + 0.1 - 1e-9


def test_bus_failure_is_link_closed_then_reconnect_recreates_it_and_distance_continues(channel):
    factory = FlakyBusFactory()
    with listen(channel, name="wheel odometry", bus_factory=factory) as odo, \
            drive(channel, speed_m_s=1.5, noise_m_s=0.0) as twin:
        assert wait_until(lambda: odo.frames_decoded >= 3)
        assert odo.connected and odo.reconnects == 0
        factory.fail_current()
        assert wait_until(lambda: not odo.connected)
        with pytest.raises(LinkClosed, match=rf"wheel odometry \(CAN virtual:{channel}\).*Network is down"):
            odo.check()
        with pytest.raises(LinkClosed, match="wheel odometry.*reconnect"):
            odo.wait_distance(0.1, timeout_s=1.0)
        d_down = odo.distance_m
        factory.refuse(2)  # the interface is not back for the first two tries
        odo.reconnect(timeout_s=2.0, backoff=(0.01, 0.02))
        assert odo.connected and odo.reconnects == 1
        assert factory.refused == 2 and len(factory.buses) == 2 and factory.buses[0].shut_down
        n = odo.frames_decoded
        assert wait_until(lambda: odo.frames_decoded > n + 2)
        odo.check()
        assert odo.distance_m > d_down  # carried on from where it was, not from zero
        assert abs(twin.distance_m - odo.distance_m) < 0.1  # travel while down counted once
        assert odo.jumps_rejected == 0 and odo.resets_seen == 0
        before = odo.distance_m
        assert odo.wait_distance(0.1, timeout_s=2.0) >= before + 0.1 - 1e-9


def test_bus_that_stays_away_is_a_device_timeout_naming_the_device(channel):
    factory = FlakyBusFactory()
    odo = listen(channel, name="wheel odometry", bus_factory=factory)
    try:
        factory.fail_current()
        assert wait_until(lambda: not odo.connected)
        factory.refuse(None)
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout, match=r"wheel odometry \(CAN virtual.*within 0.2 s.*cannot open"):
            odo.reconnect(timeout_s=0.2, backoff=(0.02, 0.05))
        assert time.monotonic() - t0 < 0.6  # bounded
        assert factory.refused >= 4 and not odo.connected and odo.reconnects == 0
        with pytest.raises(LinkClosed, match="wheel odometry"):
            odo.check()
    finally:
        odo.close()


def test_reconnect_of_a_working_bus_that_cannot_reopen_is_not_connected(channel):
    factory = FlakyBusFactory()
    odo = listen(channel, bus_factory=factory)
    try:
        factory.refuse(None)
        with pytest.raises(DeviceTimeout):
            odo.reconnect(timeout_s=0.05, backoff=(0.01, 0.02))
        assert not odo.connected and factory.buses[0].shut_down
        with pytest.raises(LinkClosed, match="not reopened"):
            odo.check()
        factory.refuse(0)
        odo.reconnect(timeout_s=1.0, backoff=(0.01, 0.02))
        assert odo.connected and odo.reconnects == 1
    finally:
        odo.close()
