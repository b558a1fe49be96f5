"""Pairer: frames meet their trigger by id; missing, late, duplicated and out-of-order frames never mis-pair."""

from dataclasses import dataclass, field

import pytest

from device.acquisition.pairing import ClockSync, Drop, Pair, Pairer

CAM_OFFSET = {"left": 1_000_000_000, "right": 2_000_000_000}  # independent camera clocks (ns)
PERIOD_US = 25_000  # 40 Hz


@dataclass
class FakeFrame:
    frame_id: int
    timestamp_ns: int
    image: object = None
    extras: dict = field(default_factory=dict)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def controller_us(tid):
    return 5_000_000 + tid * PERIOD_US


def frame(cam, n, base=1, jitter_ns=0):
    return FakeFrame(n, controller_us(base + n - 1) * 1000 + CAM_OFFSET[cam] + jitter_ns)


def outcomes(p):
    out = []
    while not p.results.empty():
        out.append(p.results.get_nowait())
    return out


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def pairer(clock):
    return Pairer(timeout_s=1.0, clock=clock)


def test_complete_pairs_in_order(pairer):
    for n in (1, 2, 3):
        pairer.add_event(n, controller_us(n), 0)
        pairer.add_frame("left", frame("left", n))
        pairer.add_frame("right", frame("right", n))
    got = outcomes(pairer)
    assert [type(o) for o in got] == [Pair] * 3
    assert [o.trigger_id for o in got] == [1, 2, 3]
    assert all(o.frames["left"].frame_id == o.frames["right"].frame_id == o.trigger_id for o in got)
    assert pairer.counters["pairs"] == 3 and pairer.counters["drops"] == 0


def test_out_of_order_frames_and_events_pair_by_id(pairer):
    """Right before left, frame 3 before frame 2, frames before their trigger event."""
    pairer.add_frame("right", frame("right", 2))
    pairer.add_frame("right", frame("right", 1))
    pairer.add_frame("left", frame("left", 2))
    pairer.add_event(2, controller_us(2), 0)
    pairer.add_frame("left", frame("left", 1))
    assert outcomes(pairer)[0].trigger_id == 2  # 2 was complete first, 1 still lacks its event
    pairer.add_event(1, controller_us(1), 0)
    (one,) = outcomes(pairer)
    assert one.trigger_id == 1 and one.frames["left"].frame_id == 1 and one.frames["right"].frame_id == 1


def test_missing_frame_becomes_a_drop_after_the_timeout_never_a_wrong_pair(pairer, clock):
    pairer.add_event(1, controller_us(1), 0)
    pairer.add_frame("left", frame("left", 1))  # right frame 1 lost in transport
    pairer.add_event(2, controller_us(2), 0)
    pairer.add_frame("left", frame("left", 2))
    pairer.add_frame("right", frame("right", 2))
    (pair2,) = outcomes(pairer)
    assert pair2.trigger_id == 2 and pair2.frames["right"].frame_id == 2
    clock.t = 0.5
    pairer.expire()
    assert outcomes(pairer) == []  # not yet timed out
    clock.t = 1.5
    pairer.expire()
    (drop,) = outcomes(pairer)
    assert isinstance(drop, Drop) and drop.trigger_id == 1 and drop.missing == ["right"]
    assert set(drop.frames) == {"left"} and "1 s" in drop.reason
    assert pairer.counters == {**pairer.counters, "pairs": 1, "drops": 1}


def test_missing_trigger_event_is_a_drop_naming_the_trigger(pairer, clock):
    pairer.add_frame("left", frame("left", 1))
    pairer.add_frame("right", frame("right", 1))
    clock.t = 2.0
    pairer.expire()
    (drop,) = outcomes(pairer)
    assert drop.missing == ["trigger"] and drop.controller_us is None


def test_late_frame_after_its_drop_is_counted_and_discarded(pairer, clock):
    pairer.add_event(1, controller_us(1), 0)
    pairer.add_frame("left", frame("left", 1))
    clock.t = 2.0
    pairer.expire()
    assert isinstance(outcomes(pairer)[0], Drop)
    pairer.add_frame("right", frame("right", 1))  # arrives after the drop was declared
    assert outcomes(pairer) == [] and pairer.counters["late"] == 1 and pairer.pending == 0


def test_duplicated_frames_are_counted_and_dropped(pairer):
    pairer.add_event(1, controller_us(1), 0)
    pairer.add_frame("left", frame("left", 1))
    pairer.add_frame("left", FakeFrame(1, frame("left", 1).timestamp_ns, image="second copy"))  # pending duplicate
    pairer.add_frame("right", frame("right", 1))
    pairer.add_frame("right", frame("right", 1))  # duplicate after the pair was emitted
    (pair,) = outcomes(pairer)
    assert pair.frames["left"].image is None  # the first copy, not the duplicate
    assert pairer.counters["duplicates"] == 2 and pairer.counters["pairs"] == 1


def test_rebase_maps_frame_counters_to_the_new_trigger_ids_and_drops_what_was_pending(pairer):
    pairer.add_event(1, controller_us(1), 0)
    pairer.add_frame("left", frame("left", 1))
    pairer.rebase(41, "controller reconnected")
    (drop,) = outcomes(pairer)
    assert drop.trigger_id == 1 and "reconnected" in drop.reason
    pairer.add_event(41, controller_us(41), 0)
    pairer.add_frame("left", frame("left", 1, base=41))  # camera restarted: frame 1 answers trigger 41
    pairer.add_frame("right", frame("right", 1, base=41))
    (pair,) = outcomes(pairer)
    assert pair.trigger_id == 41


def test_seal_ignores_triggers_after_the_last_one(pairer):
    pairer.add_event(1, controller_us(1), 0)
    pairer.seal(1)
    pairer.add_event(2, controller_us(2), 0)
    pairer.add_frame("left", frame("left", 2))
    pairer.add_frame("left", frame("left", 1))
    pairer.add_frame("right", frame("right", 1))
    assert [o.trigger_id for o in outcomes(pairer)] == [1]
    assert pairer.counters["after_stop"] == 2 and pairer.pending == 0


def test_skew_is_the_residual_after_each_cameras_clock_offset(pairer):
    """Offsets of 1 s and 2 s vanish; a right camera exposing 40 us late shows as -40 us of skew."""
    for n in range(1, 13):
        pairer.add_event(n, controller_us(n), 0)
        pairer.add_frame("left", frame("left", n, jitter_ns=(n % 3) * 1000))
        pairer.add_frame("right", frame("right", n, jitter_ns=40_000 if n == 12 else 0))
    got = outcomes(pairer)
    assert len(got) == 12 and all(isinstance(o, Pair) for o in got)
    assert all(abs(o.skew_ns) <= 3000 for o in got[:11])
    assert got[11].skew_ns == pytest.approx(-40_000, abs=3000)
    assert got[11].residual_ns["right"] == pytest.approx(40_000, abs=1000)


def test_a_frame_whose_timestamp_belongs_to_another_trigger_is_never_paired(pairer):
    """A camera that missed an edge: its counter maps frame 9 to trigger 9 but it exposed at trigger 10."""
    for n in range(1, 9):
        pairer.add_event(n, controller_us(n), 0)
        pairer.add_frame("left", frame("left", n))
        pairer.add_frame("right", frame("right", n))
    outcomes(pairer)
    pairer.add_event(9, controller_us(9), 0)
    pairer.add_frame("left", frame("left", 9))
    pairer.add_frame("right", FakeFrame(9, controller_us(10) * 1000 + CAM_OFFSET["right"]))
    (drop,) = outcomes(pairer)
    assert isinstance(drop, Drop) and drop.missing == ["right"] and pairer.counters["mismatched"] == 1


def test_clock_sync_median_ignores_an_outlier_while_settling():
    sync = ClockSync(sync_pairs=5)
    for i, extra in enumerate([0, 10, -10, 900_000, 5]):
        sync.update(1_000_000_000 + i * 1000 * 1000 + extra, i * 1000)
    assert sync.settled and sync.offset_ns == pytest.approx(1_000_000_005, abs=10)
