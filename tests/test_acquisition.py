"""Acquisition engine against the simulated rig: every trigger mode, light checks, dimming, withheld frames."""

import numpy as np
import pytest
from mcap.reader import make_reader

from device.rig import config
from device.acquisition import AcquisitionEngine, StrobeTimingError, check_strobe
from device.acquisition.pairing import Drop, Pair
from device.rig import Rig
from device.acquisition.scan import run_scan
from protocol import topics

SMALL = {"width": 160, "height": 128, "record_pixel_truth": False}


def sim_config(**changes):
    sections = {"sim": dict(SMALL), "cameras": {"frame_timeout_s": 2.0}}
    for name, values in changes.items():
        sections[name] = {**sections.get(name, {}), **values}
    return config.load(config.builtin("sim")).with_values(**sections)


def messages(path, topic):
    with open(path, "rb") as f:
        return [(m.sequence, topics.decode_json(m.data))
                for _, _, m in make_reader(f).iter_messages(topics=[topic], log_time_order=False)]


def assert_never_mispaired(pairs):
    """Both frames of every recorded pair answer the same trigger: same frame counter, same id offset."""
    offsets = {p["trigger_id"] - p["left_frame_id"] for p in pairs if "left_frame_id" in p}
    assert len(offsets) <= 1
    for p in pairs:
        if "left_frame_id" in p and "right_frame_id" in p:
            assert p["left_frame_id"] == p["right_frame_id"]


# ---- light ------------------------------------------------------------------
def test_strobe_enclosing_the_exposure_is_accepted():
    check_strobe(0, 1500, 0.0003, 100)  # paper 002 defaults: window 100..400 us inside 0..1500 us
    check_strobe(100, 300, 0.0003, 100)  # exactly the window


@pytest.mark.parametrize("delay, width, words", [
    (0, 350, "ends before"),  # too short: 0..350 does not reach 400
    (150, 1500, "starts after"),  # too late: the exposure starts at 100
])
def test_strobe_that_cannot_enclose_the_exposure_is_refused_naming_the_values(delay, width, words):
    with pytest.raises(StrobeTimingError) as e:
        check_strobe(delay, width, 0.0003, 100)
    msg = str(e.value)
    assert "\n" not in msg and words in msg
    assert f"delay {delay} us" in msg and f"width {width} us" in msg and "100..400 us" in msg


def test_engine_refuses_strobe_and_exposure_that_do_not_fit(tmp_path):
    from device.acquisition.recorder import McapRecorder

    cfg = sim_config(plan={"mode": "single"})
    with Rig(cfg) as rig, McapRecorder(tmp_path / "x.mcap") as rec:
        eng = AcquisitionEngine(rig, rec)
        eng.start()
        try:
            with pytest.raises(StrobeTimingError, match="width 200 us"):
                eng.set_strobe(0, 200)
            with pytest.raises(StrobeTimingError, match="shutter 2000 us"):
                eng.set_exposure(0.002)
            assert rig.sim.trigger.logic.strobe_width_us == 1500  # nothing refused reached the controller
            eng.set_strobe(50, 1000)
            assert rig.sim.trigger.logic.strobe_delay_us == 50
        finally:
            eng.stop()
    light = [m for _, m in messages(tmp_path / "x.mcap", topics.LIGHT)]
    assert light[-1]["strobe_delay_us"] == 50 and light[-1]["strobe_width_us"] == 1000
    assert "projector_top" in light[-1]["relays"] and light[-1]["dimming"] == [1.0, 1.0]


def test_config_strobe_that_cannot_enclose_is_refused_before_arming(tmp_path):
    cfg = sim_config(plan={"mode": "single"}, trigger={"strobe_delay_us": 200})
    with Rig(cfg) as rig:
        with pytest.raises(StrobeTimingError, match="delay 200 us"):
            run_scan(rig, tmp_path / "x.mcap")
        assert not rig.sim.trigger.logic.armed


def test_dimming_scales_the_strobe_lit_brightness(tmp_path):
    """No ambient light: the image is all strobe, so half the LED level gives about half the brightness."""
    from device.acquisition.recorder import McapRecorder

    cfg = sim_config(plan={"mode": "single"}, sim={"ambient_lux": 0.0})
    with Rig(cfg) as rig, McapRecorder(tmp_path / "x.mcap") as rec:
        eng = AcquisitionEngine(rig, rec)
        eng.start()
        try:
            full = eng.shoot_once()
            eng.set_dimming([0.5, 0.5])
            assert rig.sim.trigger.pwm == {0: 32768, 1: 32768}
            half = eng.shoot_once()
        finally:
            eng.stop()
    assert isinstance(full, Pair) and isinstance(half, Pair)
    lit = full.frames["left"].image.astype(float).sum(axis=2) > 60  # pixels well above the noise floor
    ratio = half.frames["left"].image[lit].astype(float).mean() / full.frames["left"].image[lit].astype(float).mean()
    assert 0.42 < ratio < 0.58


# ---- modes --------------------------------------------------------------------
def test_turntable_with_projection_both_shoots_every_view_twice_toggling_the_relay(tmp_path):
    cfg = sim_config(plan={"mode": "turntable", "views": 2, "step_deg": 20.0, "projection": "both"})
    with Rig(cfg) as rig:
        s = run_scan(rig, tmp_path / "scan.mcap")
        relay_off_at_end = not any(rig.parts["relay"].states()[n] for n in ("projector_top", "projector_side"))
    assert (s.pairs, s.drops) == (4, 0)
    pairs = [m for _, m in sorted(messages(tmp_path / "scan.mcap", topics.PAIR))]
    assert [(p["view"], p["projection"]) for p in pairs] == [(0, False), (0, True), (1, False), (1, True)]
    light = [m for _, m in messages(tmp_path / "scan.mcap", topics.LIGHT)]
    tops = [m["relays"]["projector_top"] for m in light if "projector_top" in m["relays"]]
    assert True in tops and False in tops
    assert relay_off_at_end


def test_free_run_gives_the_pairs_asked_for_at_the_rate(tmp_path):
    cfg = sim_config(plan={"mode": "free_run", "rate_hz": 40.0, "pairs": 50})
    with Rig(cfg) as rig:
        s = run_scan(rig, tmp_path / "run.mcap")
    assert (s.pairs, s.drops) == (50, 0)
    assert s.status["late"] == 0 and s.status["duplicates"] == 0
    pairs = [m for _, m in sorted(messages(tmp_path / "run.mcap", topics.PAIR))]
    assert len(pairs) == 50 and not any(p["dropped"] for p in pairs)
    assert_never_mispaired(pairs)
    us = [p["controller_us"] for p in pairs]
    rate = (len(us) - 1) / ((us[-1] - us[0]) / 1e6)  # the controller's clock, not the host's
    assert 30.0 < rate < 41.0  # a late twin poll skips a slot; it never fires early
    assert all(abs(p["skew_ns"]) < 200_000 for p in pairs)


def test_free_run_withheld_frame_is_a_drop_record_never_a_wrong_pair(tmp_path):
    cfg = sim_config(plan={"mode": "free_run", "rate_hz": 25.0, "pairs": 30})
    with Rig(cfg) as rig:
        head = rig.sim.world.heads["left"]

        def withhold_one(pair, record):
            if pair.trigger_id == 10:
                head.drop_next(1)

        s = run_scan(rig, tmp_path / "run.mcap", on_pair=withhold_one)
        assert head.withheld == 1
    assert (s.pairs, s.drops) == (29, 1)
    records = [m for _, m in sorted(messages(tmp_path / "run.mcap", topics.PAIR))]
    dropped = [p for p in records if p["dropped"]]
    assert len(dropped) == 1 and dropped[0]["missing"] == ["left"] and "right_frame_id" in dropped[0]
    assert dropped[0]["trigger_id"] > 10
    assert_never_mispaired(records)
    faults = [m for _, m in messages(tmp_path / "run.mcap", topics.FAULT)]
    assert any(f["device"] == "camera left" and str(dropped[0]["trigger_id"]) in f["reason"] for f in faults)


def test_distance_mode_shoots_every_spacing_of_travel(tmp_path):
    """1.5 m/s and 0.2 m spacing: a pair about every 0.133 s, the distance in each record."""
    cfg = sim_config(plan={"mode": "distance", "spacing_m": 0.2, "pairs": 6}, odometry={"speed_m_s": 1.5})
    with Rig(cfg) as rig:
        s = run_scan(rig, tmp_path / "d.mcap")
    assert (s.pairs, s.drops) == (6, 0)
    pairs = [m for _, m in sorted(messages(tmp_path / "d.mcap", topics.PAIR))]
    assert all(p["mode"] == "distance" for p in pairs)
    for p in pairs:  # WBSD comes every 0.15 m of travel: a step is seen on the first frame past it, never early
        assert 0.2 * p["distance_step"] - 1e-9 <= p["distance_m"] < 0.2 * p["distance_step"] + 0.2
    assert np.mean(np.diff([p["distance_m"] for p in pairs])) == pytest.approx(0.2, abs=0.06)
    period_s = (pairs[-1]["controller_us"] - pairs[0]["controller_us"]) / 1e6 / (len(pairs) - 1)
    assert 0.08 < period_s < 0.25


def test_single_shots(tmp_path):
    cfg = sim_config(plan={"mode": "single", "pairs": 3})
    with Rig(cfg) as rig:
        s = run_scan(rig, tmp_path / "s.mcap")
    assert (s.pairs, s.drops) == (3, 0)
    pairs = [(seq, m) for seq, m in sorted(messages(tmp_path / "s.mcap", topics.PAIR))]
    assert [seq for seq, _ in pairs] == [1, 2, 3] and all(m["mode"] == "single" for _, m in pairs)


def test_shoot_once_with_a_withheld_frame_returns_a_drop(tmp_path):
    from device.acquisition.recorder import McapRecorder

    cfg = sim_config(plan={"mode": "single"}, cameras={"frame_timeout_s": 0.5})
    with Rig(cfg) as rig, McapRecorder(tmp_path / "x.mcap") as rec:
        eng = AcquisitionEngine(rig, rec)
        eng.start()
        try:
            rig.sim.world.heads["right"].drop_next(1)
            dropped = eng.shoot_once()
            ok = eng.shoot_once()
            status = eng.status()
        finally:
            eng.stop()
    assert isinstance(dropped, Drop) and dropped.missing == ["right"]
    assert isinstance(ok, Pair) and ok.trigger_id == dropped.trigger_id + 1
    assert ok.frames["right"].frame_id == ok.frames["left"].frame_id == 2
    assert status["pairs"] == 1 and status["drops"] == 1 and status["devices"]["trigger"] == "connected"


def test_auto_exposure_in_the_loop_pulls_an_overexposed_rig_back(tmp_path):
    """[light] auto_exposure: each pair's decision is applied to both cameras and logged with its inputs."""
    import json

    from mcap.reader import make_reader

    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan
    from protocol import topics

    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False},
        cameras={"exposure_s": 0.0014}, light={"auto_exposure": True},  # ~5x too long: leaves clip
        plan={"mode": "single", "pairs": 6})
    with Rig(cfg) as rig:
        summary = run_scan(rig, tmp_path / "ae.mcap")
        final = {n: c._head.exposure_s for n, c in rig.cameras.items()}
    assert summary.pairs == 6
    with open(tmp_path / "ae.mcap", "rb") as f:
        decisions = [(c.topic, json.loads(m.data)) for _, c, m in
                     make_reader(f).iter_messages(topics=[topics.exposure_topic("left"), topics.exposure_topic("right")])]
    assert len(decisions) == 12 and all("inputs" in d and "stats" in d for _, d in decisions)
    assert decisions[0][1]["exposure_s"] < 0.0014  # the first decision already cuts
    assert final["left"] == final["right"] < 0.0014 / 2  # one setting for the pair, well down
    last = [d for t, d in decisions if t.endswith("left")][-1]
    assert last["stats"]["saturated_share"] < 0.03


def test_scan_rotates_files_by_duration_from_the_config(tmp_path):
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False},
        plan={"mode": "free_run", "rate_hz": 20.0, "duration_s": 2.5}, recorder={"max_file_s": 1.0})
    with Rig(cfg) as rig:
        summary = run_scan(rig, tmp_path / "run.mcap")
    files = sorted(tmp_path.glob("run*.mcap"))
    assert summary.pairs > 20 and len(files) >= 2, files


def test_phenorig_scan_closes_its_log_cleanly_on_sigterm(tmp_path):
    import subprocess
    import sys

    from device.rig import config
    from tests.scan_process import sigterm_once_written

    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False}, plan={"mode": "free_run", "rate_hz": 10.0})
    scan = sigterm_once_written(cfg.text, tmp_path / "run.mcap", 20_000)
    info = subprocess.run([sys.executable, "-m", "host.cli", "info", str(tmp_path / "run.mcap")],
                          capture_output=True, text=True)
    assert info.returncode == 0 and "complete" in info.stdout, scan.stdout + scan.stderr + info.stdout
    assert "SIGTERM" in info.stdout  # the recorder logged why it stopped


@pytest.mark.parametrize("mode", ["free_run", "distance"])
def test_streaming_modes_resume_after_the_controller_drops_off(tmp_path, mode):
    """Unplug the controller mid-stream; it comes back: fault logged, reconnected, re-armed, pairs continue."""
    import json
    import threading
    import time

    from mcap.reader import make_reader

    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan
    from protocol import topics

    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False},
        plan={"mode": mode, "rate_hz": 10.0, "spacing_m": 0.2, "duration_s": 5.0})
    with Rig(cfg) as rig:
        twin = rig.sim.trigger

        def pull_the_cable():
            time.sleep(1.5)
            twin.unplug()
            time.sleep(0.5)
            twin.replug()

        threading.Thread(target=pull_the_cable, daemon=True).start()
        summary = run_scan(rig, tmp_path / "s.mcap")
    assert summary.resumes == 1
    with open(tmp_path / "s.mcap", "rb") as f:
        reader = make_reader(f)
        faults = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=[topics.FAULT])]
    with open(tmp_path / "s.mcap", "rb") as f:
        pair_times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=[topics.PAIR])
                      if not json.loads(m.data)["dropped"]]
    assert any("re-armed" in f["reason"] and f["recovered"] for f in faults)
    t0 = pair_times[0]
    assert any((t - t0) / 1e9 > 3.0 for t in pair_times)  # pairs after the cable came back
    assert summary.pairs >= 25


@pytest.mark.parametrize("mode", ["free_run", "turntable"])
def test_a_camera_that_drops_off_is_reconnected_and_pairing_goes_on(tmp_path, mode):
    import json
    import threading
    import time

    from mcap.reader import make_reader

    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan
    from protocol import topics

    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False},
        cameras={"frame_timeout_s": 2.0},
        plan={"mode": mode, "rate_hz": 10.0, "duration_s": 5.0, "views": 6, "step_deg": 60.0})
    with Rig(cfg) as rig:
        world = rig.sim.world

        def pull_the_cable():
            time.sleep(1.5)
            world.unplug_camera("right")
            time.sleep(0.6)
            world.replug_camera("right")

        threading.Thread(target=pull_the_cable, daemon=True).start()
        summary = run_scan(rig, tmp_path / "s.mcap")
    with open(tmp_path / "s.mcap", "rb") as f:
        faults = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topics.FAULT])]
    assert any(f["recovered"] and "camera reconnected" in f["reason"] for f in faults), faults
    if mode == "turntable":
        assert summary.pairs == 6 and summary.resumes >= 1  # every view, the lost one repeated
    else:
        assert summary.pairs >= 25
