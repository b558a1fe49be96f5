"""The Aravis camera driver against two real fake GigE Vision cameras, and the shared camera interface.

The first tests need nothing beyond numpy/cv2 (decoding, frame ids, the lazy
import, the simulated backend of the same interface); the rest talk to two
arv-fake-gv-camera-0.8 processes (tests/fake_cameras.py) and skip, saying what
to install, where those cannot run.
"""

from __future__ import annotations

import itertools
import queue
import subprocess
import sys
import time
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from device.cameras import aravis
from device.cameras.aravis import PIXEL_FORMATS, AravisCamera, _FrameCounter, decode, discover
from device.cameras.base import CameraError, CameraLinkLost, FrameTimeout
from device.cameras.sim import SimCamera
from device.drivers.errors import DeviceError

pytest_plugins = ("tests.fake_cameras",)  # the fake_cameras and restartable_camera fixtures

# ---- without Aravis ---------------------------------------------------------------------------


def test_importing_the_driver_does_not_import_gi():
    code = "import sys, device.cameras.aravis as a; a.AravisCamera('left', serial='X'); print('gi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_missing_aravis_is_a_camera_error_saying_what_to_install(monkeypatch):
    monkeypatch.setattr(aravis, "_gi", None)
    monkeypatch.setitem(sys.modules, "gi", None)  # import gi -> ImportError
    with pytest.raises(CameraError, match=r"Aravis is not installed: apt-get install gir1.2-aravis-0.8 "
                                          r"and pip install 'PyGObject<3.51'"):
        discover()
    with pytest.raises(CameraError, match="Aravis is not installed"):
        AravisCamera("left", serial="PHNR-L").open()


def test_a_camera_needs_an_identifier():
    with pytest.raises(CameraError, match="camera left: give a device_id, serial or address"):
        AravisCamera("left")


def test_frame_ids_count_from_one_across_the_16_bit_block_id_wrap():
    ids = _FrameCounter()
    # GVSP block ids skip 0: 65535 is followed by 1; a frame lost in transit (3) still counts
    assert [ids.advance(raw) for raw in (65534, 65535, 1, 2, 4)] == [1, 2, 3, 4, 6]
    extended = _FrameCounter()  # GigE Vision 2 64-bit ids do not wrap at 16 bits
    assert [extended.advance(raw) for raw in (70000, 70001, 70003)] == [1, 2, 4]


def test_bayer_rg8_is_demosaiced_to_rgb_with_red_on_the_even_pixels():
    raw = np.zeros((8, 8), np.uint8)
    raw[0::2, 0::2] = 200  # GenICam BayerRG: R at (even row, even column)
    rgb = decode(raw.tobytes(), 8, 8, PIXEL_FORMATS["BayerRG8"][0])
    assert rgb.shape == (8, 8, 3)
    assert rgb[2:6, 2:6, 0].mean() > 150 and rgb[2:6, 2:6, 1:].max() == 0


def test_mono16_is_little_endian_and_bgr8_is_turned_to_rgb():
    mono = decode(np.array([1, 256, 65535], "<u2").tobytes(), 3, 1, PIXEL_FORMATS["Mono16"][0])
    assert mono.dtype == np.uint16 and mono.tolist() == [[1, 256, 65535]]
    rgb = decode(bytes([1, 2, 3]), 1, 1, PIXEL_FORMATS["BGR8"][0])
    assert rgb.tolist() == [[[3, 2, 1]]]
    with pytest.raises(CameraError, match="needs 12 bytes, the buffer holds 3"):
        decode(bytes(3), 2, 2, PIXEL_FORMATS["RGB8"][0])
    with pytest.raises(CameraError, match="0x0110000c cannot be decoded"):
        decode(bytes(8), 2, 2, 0x0110000C)


# ---- the simulated backend of the same interface ----------------------------------------------


class StubHead:
    """The far side of SimCamera without a renderer: each software trigger delivers a known 64x48 image."""

    def __init__(self, width=64, height=48):
        self.world = SimpleNamespace(renderer=SimpleNamespace(rig=SimpleNamespace(image_size=(width, height))))
        self.exposure_s, self.gain, self.trigger_source = 3e-4, 1.0, "Line0"
        self.connected = True
        self.frames: queue.Queue = queue.Queue()
        rng = np.random.default_rng(0)
        self.image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        self.labels = np.arange(width * height, dtype=np.int32).reshape(height, width)
        self.n = 0

    def connect(self):
        pass

    disconnect = start = stop = connect

    def software_trigger(self):
        self.n += 1
        self.frames.put({"image": self.image, "frame_id": self.n, "timestamp_ns": self.n * 1000,
                         "exposure_s": self.exposure_s, "gain": self.gain, "truth": {"labels": self.labels}})


def test_sim_camera_bins_crops_and_converts_like_a_sensor():
    head = StubHead()
    with SimCamera("left", head) as cam:
        assert cam.sensor_size == (64, 48) and cam.region == (0, 0, 64, 48) and cam.pixel_formats == ("RGB8", "Mono8", "BayerRG8")
        cam.set_binning(2, 2)
        assert cam.region == (0, 0, 32, 24)  # the region follows the binned sensor
        cam.set_region(4, 2, 10, 8)
        cam.set_trigger("software")
        cam.start()
        cam.software_trigger()
        f = cam.get_frame(1.0)
        binned = head.image.reshape(24, 2, 32, 2, 3).mean(axis=(1, 3))
        assert f.image.shape == (8, 10, 3)
        np.testing.assert_allclose(f.image, binned[2:10, 4:14], atol=0.51)  # average binning, rounded
        assert f.extras["labels"].shape == (8, 10)
        assert f.extras["labels"][0, 0] == head.labels[2 * 2 + 1, 4 * 2 + 1]  # the pixel at the bin's centre
        with pytest.raises(CameraError, match="cannot change the pixel format while acquiring"):
            cam.set_pixel_format("Mono8")
        cam.stop()
        cam.set_pixel_format("Mono8")
        cam.start()
        cam.software_trigger()
        mono = cam.get_frame(1.0).image
        assert mono.shape == (8, 10)
        np.testing.assert_array_equal(mono, cv2.cvtColor(np.ascontiguousarray(f.image), cv2.COLOR_RGB2GRAY))
        cam.stop()
        with pytest.raises(CameraError, match=r"region x=30 y=0 10x8 outside the 32x24 sensor \(binning 2x2\)"):
            cam.set_region(30, 0, 10, 8)
        with pytest.raises(CameraError, match="horizontal binning 5 outside 1 .. 4"):
            cam.set_binning(5, 1)
        with pytest.raises(CameraError, match="pixel format 'BGR8' not offered; it has RGB8, Mono8, BayerRG8"):
            cam.set_pixel_format("BGR8")
        cam.set_binning(1, 1)
        cam.set_pixel_format("BayerRG8")  # the raw mosaic, as a colour sensor sends it
        cam.start()
        cam.software_trigger()
        raw = cam.get_frame(1.0)
        assert raw.encoding == "bayer_rggb8" and raw.image.shape == (48, 64)
        assert raw.image[0, 0] == head.image[0, 0, 0] and raw.image[1, 1] == head.image[1, 1, 2]  # R and B sites
        cam.stop()


# ---- against the fake GigE Vision cameras -----------------------------------------------------


def open_camera(name="left", **ident) -> AravisCamera:
    cam = AravisCamera(name, **ident)
    cam.open()
    return cam


def test_discover_lists_both_fake_cameras(fake_cameras):
    found = {d["serial"]: d for d in discover()}
    for serial, cam in fake_cameras.cameras.items():
        assert found[serial]["address"] == cam.address
        assert found[serial]["protocol"] == "GigEVision" and found[serial]["vendor"] == "Aravis"
        assert found[serial]["id"] == f"Aravis-Fake-{serial}"


def test_open_by_serial_by_address_and_a_wrong_pairing_is_refused(fake_cameras):
    cam = open_camera(serial="PHNR-R")
    try:
        assert cam.sensor_size == (2048, 2048)
        assert {"Mono8", "BayerRG8", "RGB8"} <= set(cam.pixel_formats)
    finally:
        cam.close()
    open_camera(address="127.0.0.2", serial="PHNR-R").close()
    with pytest.raises(CameraError, match=r"camera left \(serial PHNR-R, address 127.0.0.1\): "
                                          r"the camera opened has serial PHNR-L, not PHNR-R"):
        open_camera(address="127.0.0.1", serial="PHNR-R")
    with pytest.raises(CameraError, match="no camera with serial PHNR-X found .*PHNR-L at 127.0.0.1"):
        open_camera(serial="PHNR-X")


@pytest.fixture
def left(fake_cameras):
    cam = open_camera("left", address="127.0.0.1", serial="PHNR-L")
    yield cam
    cam.close()


def test_pixel_format_is_set_and_one_the_camera_lacks_is_refused(left):
    left.set_pixel_format("BayerRG8")
    assert left.pixel_format == "BayerRG8"
    with pytest.raises(CameraError, match=r"pixel format 'Mono12' not offered; it has .*Mono8.*RGB8"):
        left.set_pixel_format("Mono12")
    assert left.pixel_format == "BayerRG8"


def test_region_and_binning_are_set_and_refused_outside_the_sensor(left):
    left.set_region(100, 50, 320, 240)
    assert left.region == (100, 50, 320, 240)
    with pytest.raises(CameraError, match=r"region x=1900 y=0 320x240 outside the 2048x2048 sensor"):
        left.set_region(1900, 0, 320, 240)  # the fake camera itself would accept it
    left.set_binning(2, 2)
    assert left.binning == (2, 2)
    with pytest.raises(CameraError, match=r"region x=900 y=0 320x240 outside the 1024x1024 sensor \(binning 2x2\)"):
        left.set_region(900, 0, 320, 240)
    with pytest.raises(CameraError, match="horizontal binning 17 outside 1 .. 16"):
        left.set_binning(17, 1)
    assert left.binning == (2, 2)


def test_software_trigger_delivers_one_frame_per_trigger(left):
    left.set_pixel_format("BayerRG8")
    left.set_region(0, 0, 64, 48)
    left.set_trigger("software")
    assert left.trigger == {"TriggerMode": "On", "TriggerSource": "Software"}
    left.start()
    frames = []
    for _ in range(4):
        left.software_trigger()
        frames.append(left.get_frame(2.0))
    assert [f.frame_id for f in frames] == [1, 2, 3, 4]
    stamps = [f.timestamp_ns for f in frames]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert all(f.image.shape == (48, 64, 3) and f.image.dtype == np.uint8 for f in frames)  # Bayer -> RGB
    devices_ids = [f.extras["device_frame_id"] for f in frames]
    assert len(set(devices_ids)) == 4
    with pytest.raises(FrameTimeout):  # no trigger, no frame: exactly one per trigger
        left.get_frame(0.3)
    assert left.counters == {**aravis.COUNTERS, "frames": 4, "timeouts": 1}


def test_a_frame_larger_than_the_default_socket_buffer_arrives_whole(left):
    rmem_max = int(open("/proc/sys/net/core/rmem_max").read())
    if rmem_max < 1 << 20:
        pytest.skip(f"net.core.rmem_max is {rmem_max} bytes; a 512x512 frame needs ~1 MB of UDP receive buffer "
                    "(sysctl -w net.core.rmem_max=4194304, or run as root: .ci/system-deps.sh)")
    left.set_pixel_format("Mono8")
    left.set_binning(1, 1)
    left.set_region(0, 0, 512, 512)  # 262 kB, 188 packets in one burst
    left.set_trigger("software")
    left.start()
    whole = 0
    for _ in range(5):
        left.software_trigger()
        try:
            assert left.get_frame(2.0).image.shape == (512, 512)
            whole += 1
        except FrameTimeout:
            pass  # the frame came incomplete (counted, never returned)
    # With the default ~208 kB buffer every such frame arrives incomplete; with the driver's larger
    # buffer they arrive whole, but a CPU-starved receive thread on a loaded 2-core CI machine may
    # still lose a packet now and then: allow one such loss, not a systematic one.
    assert whole >= 4 and left.counters["incomplete"] <= 1, (whole, left.counters)


def test_line0_trigger_without_an_edge_times_out_promptly(left):
    left.set_region(0, 0, 64, 48)
    left.set_trigger("Line0")
    assert left.trigger == {"TriggerMode": "On", "TriggerSource": "Line0"}
    left.start()
    t0 = time.monotonic()
    with pytest.raises(FrameTimeout, match=r"camera left .*: no frame within 0.50 s \(trigger Line0"):
        left.get_frame(0.5)
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(CameraError, match="software trigger while the trigger source is Line0"):
        left.software_trigger()


def test_exposure_and_gain_are_read_back_and_refused_out_of_range(left):
    left.set_exposure(0.0025)
    assert left.exposure_s == pytest.approx(0.0025)
    left.set_gain(4.0)
    assert left.gain == 4.0
    left.set_gain(3.6)  # the fake camera's gain register is an integer: it rounds, and says so
    assert left.gain == 3.0
    left.set_region(0, 0, 32, 32)
    left.set_trigger("software")
    left.start()
    left.software_trigger()
    f = left.get_frame(2.0)
    assert (f.exposure_s, f.gain) == (pytest.approx(0.0025), 3.0)  # what the camera reported, not what was asked
    with pytest.raises(CameraError, match=r"exposure 20 s outside 1e-05 .. 10 s"):
        left.set_exposure(20.0)
    with pytest.raises(CameraError, match=r"gain 11 outside 0 .. 10"):
        left.set_gain(11)


def test_both_cameras_stream_at_once(fake_cameras):
    cams = {"left": open_camera("left", serial="PHNR-L"), "right": open_camera("right", address="127.0.0.2")}
    try:
        sizes = {"left": (48, 64), "right": (30, 40)}
        for name, cam in cams.items():
            h, w = sizes[name]
            cam.set_pixel_format("Mono8")  # a camera keeps its settings across connections: set each one used
            cam.set_binning(1, 1)
            cam.set_region(0, 0, w, h)
            cam.set_trigger("software")
            cam.start()
        for n in (1, 2, 3):
            for cam in cams.values():
                cam.software_trigger()
            for name, cam in cams.items():
                f = cam.get_frame(2.0)
                assert (f.frame_id, f.image.shape) == (n, sizes[name])
    finally:
        for cam in cams.values():
            cam.close()


def test_incomplete_frames_are_counted_and_never_returned(restartable_camera):
    restartable_camera.restart("PHNR-R", "-r", "200")  # the camera loses 20 % of its stream packets
    cam = AravisCamera("right", address="127.0.0.2", n_buffers=2)
    cam.open()
    try:
        cam.set_region(0, 0, 640, 480)  # ~220 packets a frame: none arrives whole
        cam.set_trigger("software")
        cam.start()
        for n in (1, 2, 3):  # more frames than buffers: each incomplete buffer went back to the pool
            cam.software_trigger()
            with pytest.raises(FrameTimeout, match=r"\d+ incomplete so far"):
                cam.get_frame(0.5)
            assert cam.counters["incomplete"] >= n
        c = cam.counters
        assert (c["frames"], c["timeouts"]) == (0, 3)
        assert c["retriggers"] == c["incomplete"]  # each incomplete frame asked again while it was awaited
    finally:
        cam.close()


def test_both_lossy_cameras_grab_a_frame_at_once_every_time(restartable_camera):
    """doctor's one-frame check on the two cameras at the same time, five times over links that lose
    10 % of their stream packets: missing packets are asked for again, and a frame that still comes
    incomplete is triggered again within the wait, so every check gets its frame and says what it cost."""
    from concurrent.futures import ThreadPoolExecutor

    from device.rig.parts.cameras import describe

    restartable_camera.restart(["PHNR-L", "PHNR-R"], "-r", "100")
    cams = [AravisCamera("left", address="127.0.0.1", serial="PHNR-L"),
            AravisCamera("right", address="127.0.0.2", serial="PHNR-R")]
    try:
        for cam in cams:
            cam.open()
            cam.set_pixel_format("Mono8")
            cam.set_binning(1, 1)
            cam.set_region(0, 0, 64, 48)  # 3 data packets, a leader and a trailer: about 4 in 10 lose one
        cams[0].start()
        Aravis, _ = aravis._aravis()
        assert cams[0]._stream.get_property("packet-resend") == Aravis.GvStreamPacketResend.ALWAYS
        cams[0].stop()
        with ThreadPoolExecutor(2) as pool:  # one thread per camera, as the engine's readers
            rows = list(pool.map(lambda cam: [describe(f"camera_{cam.name}", cam) for _ in range(5)], cams))
        for cam, checks in zip(cams, rows):
            assert all(row.startswith("frame 64x48 ") for row in checks), checks
            c = cam.counters
            assert (c["frames"], c["timeouts"]) == (5, 0) and c["retriggers"] == c["incomplete"], c
            if c["incomplete"]:
                assert f"({c['incomplete']} incomplete, {c['retriggers']} re-triggered; " in checks[-1]
    finally:
        for cam in cams:
            cam.close()


def test_a_killed_camera_is_a_clear_error_and_the_driver_reconnects(restartable_camera):
    cam = AravisCamera("right", serial="PHNR-R")
    cam.open()
    try:
        cam.set_region(0, 0, 32, 24)
        cam.set_trigger("software")
        cam.start()
        cam.software_trigger()
        assert cam.get_frame(2.0).frame_id == 1

        restartable_camera.cameras["PHNR-R"].kill()
        t0 = time.monotonic()
        with pytest.raises(CameraLinkLost, match=r"camera right \(serial PHNR-R\): link lost") as lost:
            cam.get_frame(0.5)
        assert time.monotonic() - t0 < 4.0  # the wait plus one register read (5 x 500 ms GVCP retries)
        assert isinstance(lost.value, DeviceError)
        t0 = time.monotonic()
        with pytest.raises(CameraLinkLost):  # known lost: no more waiting on the device
            cam.software_trigger()
        assert time.monotonic() - t0 < 0.1

        t0 = time.monotonic()
        with pytest.raises(CameraLinkLost, match="did not come back within 1 s"):
            cam.reconnect(timeout_s=1.0)
        assert time.monotonic() - t0 < 4.0

        restartable_camera.restart("PHNR-R")
        cam.reconnect(timeout_s=10.0)
        assert cam.reconnects == 1
        assert cam.region == (0, 0, 32, 24)  # the restarted camera came up with its defaults: settings replayed
        cam.software_trigger()
        f = cam.get_frame(2.0)
        assert f.frame_id == 1 and f.image.shape == (24, 32)
    finally:
        cam.close()


def test_doctor_on_the_aravis_fake_rig(fake_cameras):
    """device/configs/aravis-fake.toml: both cameras through Aravis, every other device a twin, all answer."""
    import subprocess
    import sys

    from device.rig import config

    proc = subprocess.run([sys.executable, "-m", "host.cli", "doctor", "--config",
                           str(config.builtin("aravis-fake"))], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = {r.split()[0]: r for r in proc.stdout.splitlines()[1:-1]}
    for side, addr in (("left", "127.0.0.1"), ("right", "127.0.0.2")):
        assert " aravis " in rows[f"camera_{side}"] and addr in rows[f"camera_{side}"]
        assert " ok " in rows[f"camera_{side}"]
