"""The UVC webcam backend, tested on what VideoCapture also opens: an MJPG video file and a PNG sequence."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from device.rig import config, devices
from device.cameras.base import CameraError, CameraLinkLost, Frame
from device.cameras.uvc import UvcCamera
from device.rig.config import ConfigError
from device.logtools import format_summary, summarise
from tests.test_doctor import doctor, small_sim_config

W, H, N = 64, 48, 6


def level(k: int) -> int:
    return 30 + 40 * k  # frame k's grey level, far enough apart to survive JPEG


def frame_image(k: int) -> np.ndarray:
    img = np.full((H, W, 3), level(k), np.uint8)
    img[:, : W // 4, 2] = 250  # a red band on the left (BGR): the channel order is checked
    return img


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "left.avi"
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (W, H))
    assert out.isOpened()
    for k in range(N):
        out.write(frame_image(k))
    out.release()
    return path


@pytest.fixture
def sequence(tmp_path):
    (tmp_path / "right").mkdir()
    for k in range(N):
        cv2.imwrite(str(tmp_path / "right" / f"img_{k:03d}.png"), frame_image(k))
    return tmp_path / "right" / "img_%03d.png"


def take(cam: UvcCamera, n: int) -> list[Frame]:
    frames = []
    for _ in range(n):
        cam.software_trigger()
        frames.append(cam.get_frame(1.0))
    return frames


@pytest.mark.parametrize("source", ["video", "sequence"])
def test_each_software_trigger_takes_the_next_frame_in_rgb(source, request):
    cam = UvcCamera("left", str(request.getfixturevalue(source)))
    cam.open()
    try:
        assert cam.sensor_size == (W, H) and cam.sync == "arrival"
        cam.set_trigger("software")
        cam.start()
        frames = take(cam, N)
        assert [f.frame_id for f in frames] == list(range(1, N + 1))
        assert all(a.timestamp_ns < b.timestamp_ns for a, b in zip(frames, frames[1:]))  # host arrival clock
        for k, f in enumerate(frames):
            assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
            assert abs(int(f.image[H // 2, W - 4, 1]) - level(k)) <= 6
            assert f.image[H // 2, 2, 0] > 200  # red is channel 0: RGB, not OpenCV's BGR
        with pytest.raises(CameraLinkLost, match="no frame .*end of a file"):
            cam.software_trigger()
    finally:
        cam.close()


def test_mono_and_a_region_are_cut_from_the_delivered_frame(sequence):
    cam = UvcCamera("right", str(sequence))
    cam.open()
    cam.set_pixel_format("Mono8")
    cam.set_region(8, 4, 16, 20)
    cam.start()
    (f,) = take(cam, 1)
    assert f.image.shape == (20, 16)
    with pytest.raises(CameraError, match="cannot change the region while acquiring"):
        cam.set_region(0, 0, 8, 8)
    cam.close()


def test_a_hardware_trigger_a_missing_device_and_binning_are_one_line_refusals(video, tmp_path):
    cam = UvcCamera("left", str(video))
    cam.open()
    with pytest.raises(CameraError, match=r"camera left \(.*left.avi\): a webcam has no trigger input \(Line0\)"):
        cam.set_trigger("Line0")
    with pytest.raises(CameraError, match="does not bin"):
        cam.set_binning(2, 2)
    cam.close()
    with pytest.raises(CameraError, match=r"nope.avi\): VideoCapture cannot open it .*video devices present: "):
        UvcCamera("right", str(tmp_path / "nope.avi")).open()


def _frame(t_ms: float, k: int) -> Frame:
    return Frame(np.zeros((2, 2, 3), np.uint8), k, int(t_ms * 1e6), 0.01, 1.0)


def uvc_config(tmp_path, left, right, plan=None, **cameras):
    return small_sim_config(tmp_path, cameras={"backend": "uvc", "left": {"device": str(left)},
                                               "right": {"device": str(right)}, **cameras},
                            trigger={"backend": "software"}, plan=plan or {})


def test_uvc_cameras_are_configured_and_linked_by_device(tmp_path, video, sequence):
    cfg = config.load(uvc_config(tmp_path, video, sequence, pair_tolerance_s=0.02))
    assert cfg["cameras"]["pair_tolerance_s"] == 0.02
    assert devices.link_of(cfg, "camera_left") == str(video) and devices.link_of(cfg, "camera_right") == str(sequence)
    uvc = '[trigger]\nbackend = "software"\n[cameras]\nbackend = "uvc"\n[cameras.left]\ndevice = "0"\n'
    with pytest.raises(ConfigError, match=r"\[cameras.right\] backend 'uvc' needs device"):
        config.parse(uvc, "rig.toml")
    with pytest.raises(ConfigError, match="left and right are the same device '0'"):
        config.parse(uvc + '[cameras.right]\ndevice = "0"\n')
    with pytest.raises(ConfigError, match=r"\[cameras\] backend 'uvc' needs \[trigger\] backend 'software', not 'sim'"):
        config.parse(uvc.split("\n", 2)[2] + '[cameras.right]\ndevice = "1"\n')
    with pytest.raises(ConfigError, match=r"\[trigger\] backend 'software' needs \[cameras\] backend 'uvc'"):
        config.parse('[trigger]\nbackend = "software"\n')
    with pytest.raises(ConfigError, match=r"\[cameras\] capture_size must be \[width, height\]"):
        config.parse('[cameras]\ncapture_size = [640]\n')


def test_doctor_says_what_each_webcam_opened_and_its_size(tmp_path, video, sequence):
    proc = doctor(uvc_config(tmp_path, video, sequence, capture_size=[1280, 720]))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = {r.split()[0]: r for r in proc.stdout.splitlines()[1:-1]}
    assert rows["camera_left"].split()[1:4] == ["uvc", str(video), "ok"]
    assert f"opened {video}, {W}x{H} (asked 1280x720)" in rows["camera_left"] and f"opened {sequence}, {W}x{H}" in rows["camera_right"]
    assert "not synchronised" in rows["camera_right"]
    assert rows["trigger"].split()[1:4] == ["software", "host", "ok"] and "no trigger line or strobe" in rows["trigger"]
    missing = doctor(uvc_config(tmp_path, tmp_path / "gone.avi", sequence))
    assert missing.returncode == 1 and "VideoCapture cannot open it" in missing.stdout


def test_pairs_matched_by_arrival_are_marked_for_info_and_analysis(tmp_path):
    from analysis.logread import LogReader
    from device.acquisition.recorder import McapRecorder
    from protocol import topics
    from tests.test_log_roundtrip import sample

    with McapRecorder(tmp_path / "a.mcap") as rec:
        rec.write_calibration(sample())
        for seq in (1, 2):
            for cam in ("left", "right"):
                rec.write_image(cam, np.zeros((8, 10, 3), np.uint8), stamp_ns=seq, sequence=seq)
            rec.write_json(topics.PAIR, {"trigger_id": seq, "dropped": False, "sync": "arrival"}, sequence=seq)
    assert "2 pairs not synchronised: free cameras paired by arrival time" in format_summary(summarise(tmp_path / "a.mcap"))
    assert [p.synchronised for p in LogReader(tmp_path / "a.mcap").pairs()] == [False, False]


def long_video(path, n=40):
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (W, H))
    for k in range(n):
        out.write(frame_image(k % 6))
    out.release()
    return path


@pytest.mark.parametrize("plan", [{"mode": "turntable", "views": 4, "step_deg": 90.0},
                                  {"mode": "free_run", "rate_hz": 10.0, "pairs": 5}])
def test_a_session_on_webcams_records_pairs_marked_not_synchronised(tmp_path, plan):
    from analysis.logread import LogReader
    from tests.test_cli import phenorig

    rig = uvc_config(tmp_path, long_video(tmp_path / "l.avi"), long_video(tmp_path / "r.avi"), plan=plan,
                     pair_tolerance_s=0.5)
    proc = phenorig("scan", "--config", str(rig), "--out", str(tmp_path / "webcams.mcap"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    pairs = list(LogReader(tmp_path / "webcams.mcap").pairs())
    n = plan.get("views") or plan["pairs"]
    assert len(pairs) == n and not any(p.synchronised for p in pairs)
    assert all(p.left.shape == (H, W, 3) and p.record["sync"] == "arrival" for p in pairs)
    info = phenorig("info", str(tmp_path / "webcams.mcap"))
    assert f"{n} pairs not synchronised: free cameras paired by arrival time" in info.stdout, info.stdout


def test_the_pairer_drops_free_frames_that_arrived_further_apart_than_the_tolerance():
    from device.acquisition.pairing import Drop, Pair, Pairer

    pairer = Pairer(timeout_s=1.0, max_gap_s=0.010)
    for tid, (t_left, t_right) in enumerate([(100.0, 104.0), (200.0, 260.0), (300.0, 301.0)], 1):
        pairer.add_event(tid, controller_us=int(t_left * 1000) - 30_000)  # a webcam's latency: no residual check
        pairer.add_frame("left", _frame(t_left, tid))
        pairer.add_frame("right", _frame(t_right, tid))
    got = [pairer.results.get_nowait() for _ in range(3)]
    assert [type(r) for r in got] == [Pair, Drop, Pair]
    assert got[1].missing == ["right"] and "60.0 ms apart, more than the 10 ms tolerance" in got[1].reason
    assert pairer.counters["apart"] == 1 and pairer.counters["mismatched"] == 0
