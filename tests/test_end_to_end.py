"""The whole path: simulated rig -> drivers -> MCAP log -> analysis -> traits beside truth."""

import csv
import subprocess
import sys

import pytest

from host.demo import run_demo


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def small_scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e2")
    scan, result = run_demo(out, seed=3, views=2, size=(640, 512), echo=lambda *a: None)
    return out, scan, result


def test_small_scan_writes_every_output(small_scan):
    out, scan, result = small_scan
    assert scan.pairs == 2 and scan.drops == 0
    assert scan.angles_deg == pytest.approx([0.0, 180.0], abs=0.05)
    for name in ("scan.mcap", "traits.csv", "truth.csv", "cloud.ply", "analysis.rrd"):
        assert (out / name).stat().st_size > 0, name
    traits = {r["trait"]: r for r in rows(out / "traits.csv") if r["sample"] == "plant"}
    assert {"plant_height", "leaf_area", "convex_hull_volume", "mean_tilt_angle"} <= set(traits)
    assert traits["leaf_area"]["unit"] == "m2" and traits["mean_tilt_angle"]["unit"] == "deg"
    assert all(r["method"] for r in traits.values())


def test_small_scan_traits_against_truth(small_scan):
    """Two opposite views see most but not all of the leaves: height and tilt are tight, area partial."""
    out, _, result = small_scan
    truth = {r["trait"]: r for r in rows(out / "truth.csv") if r["sample"] == "plant"}
    assert float(truth["plant_height"]["rel_error"]) < 0.04
    assert float(truth["mean_tilt_angle"]["abs_error"]) < 5.0
    ratio = float(truth["leaf_area"]["measured"]) / float(truth["leaf_area"]["truth"])
    assert 0.45 < ratio < 1.05  # never more leaf than there is; at least the visible half
    assert result.diagnostics["segmentation_accuracy"] and min(result.diagnostics["segmentation_accuracy"]) > 0.99


@pytest.fixture(scope="module")
def full_turn(tmp_path_factory):
    """8 views of seed 4 at half resolution, RGB frames: scanned and analysed once for the tests below."""
    out = tmp_path_factory.mktemp("turn")
    _, result = run_demo(out, seed=4, views=8, size=(640, 512), rrd=False, echo=lambda *a: None)
    return out, result


def test_full_turn_meets_the_quality_bar(full_turn):
    """8 views at half resolution: height 2 %, leaf area 10 %, tilt 3 deg, every leaf found and matched.

    (Measured on seed 4: height -0.8 %, leaf area -8.6 %, tilt +1.5 deg; at half resolution the
    half-density outline is off, see analysis.turntable.views.dense_or_sparse. The demo's full resolution is
    benchmarked over 10 seeds by tests/bench/bench_turntable.py.)"""
    _, result = full_turn
    truth = {r["trait"]: r for r in result.truth_rows if r["sample"] == "plant"}
    assert truth["plant_height"]["rel_error"] < 0.02
    assert truth["leaf_area"]["rel_error"] < 0.10
    assert truth["mean_tilt_angle"]["abs_error"] < 3.0
    counts = [t.value for t in result.traits if t.trait == "leaf_count"]
    assert counts and counts[0] == 8
    detection = result.diagnostics["leaf_detection"]
    assert detection["recall"] == 1.0 and detection["precision"] == 1.0


def test_log_opens_in_an_independent_reader(small_scan):
    """The rerun CLI (shipped in rerun-sdk) converts the log's Foxglove Protobuf messages."""
    out, _, _ = small_scan
    proc = subprocess.run([sys.executable, "-m", "rerun", "mcap", "convert", str(out / "scan.mcap"),
                           "-o", str(out / "scan.rrd")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    printed = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(out / "scan.rrd")],
                             capture_output=True, text=True, timeout=120).stdout
    chunks = printed.splitlines()
    for cam in ("left", "right"):  # decoded as images and pinhole cameras, not kept as opaque messages
        assert any(f"/cam/{cam}/image" in c and "Image:buffer" in c for c in chunks)
        assert any(f"/cam/{cam}/calibration" in c and "Pinhole:image_from_camera" in c for c in chunks)


@pytest.mark.parametrize("twin_name, device, recovered_text", [
    ("trigger", "trigger controller", "re-armed"),
    ("grbl", "turntable", "turntable reconnected"),
])
def test_scan_resumes_after_a_device_drops_off(tmp_path, twin_name, device, recovered_text):
    """Unplug a device's USB link mid-scan; it comes back: the scan reconnects and repeats the view."""
    import threading

    from analysis.logread import LogReader
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan
    from protocol import topics

    cfg = config.load(config.builtin("sim")).with_values(sim={"width": 160, "height": 128},
                                                         plan={"views": 4, "step_deg": 90.0})
    with Rig(cfg) as rig:
        twin = getattr(rig.sim, twin_name)

        def pull_the_cable(i, n, angle, ok):
            if i == 2:
                twin.unplug()
                threading.Timer(0.5, twin.replug).start()

        summary = run_scan(rig, tmp_path / "scan.mcap", progress=pull_the_cable)
    assert (summary.pairs, summary.drops, summary.resumes) == (4, 0, 1)
    assert summary.angles_deg == pytest.approx([0, 90, 180, 270], abs=0.05)
    pairs = list(LogReader(tmp_path / "scan.mcap").pairs())
    assert [p.view for p in pairs] == [0, 1, 2, 3]
    assert [p.sequence for p in pairs] == [1, 2, 3, 4]  # unique, though the controller restarted its ids
    from mcap.reader import make_reader

    with open(tmp_path / "scan.mcap", "rb") as f:
        faults = [topics.decode_json(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topics.FAULT])]
    assert any(not f["recovered"] and device in f["reason"] for f in faults)
    assert any(f["recovered"] and recovered_text in f["reason"] for f in faults)


def image_bytes(log) -> int:
    """The bytes of the camera images in a log (its pixel truth and other topics aside)."""
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        return sum(len(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic.endswith("/image"))


def test_a_raw_bayer_scan_records_a_third_of_the_bytes_and_analyses_the_same(full_turn, tmp_path):
    """[cameras] pixel_format = "BayerRG8": the cameras' raw mosaic goes to the log; readers demosaic it."""
    from analysis.logread import LogReader
    from analysis.pipeline import analyze
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    rgb_dir, rgb_result = full_turn
    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 640, "height": 512, "seed": 4, "record_pixel_truth": False},
        cameras={"pixel_format": "BayerRG8"}, plan={"views": 8, "step_deg": 45.0})
    with Rig(cfg) as rig:
        run_scan(rig, tmp_path / "bayer.mcap")
    pair = next(LogReader(tmp_path / "bayer.mcap").pairs())
    assert pair.left.shape == (512, 640, 3)  # RGB either way
    assert image_bytes(tmp_path / "bayer.mcap") < 0.45 * image_bytes(rgb_dir / "scan.mcap")
    result = analyze(tmp_path / "bayer.mcap", tmp_path / "out", rrd=False)
    bayer = {r["trait"]: r for r in result.truth_rows if r["sample"] == "plant"}
    rgb = {r["trait"]: r for r in rgb_result.truth_rows if r["sample"] == "plant"}
    assert bayer["plant_height"]["rel_error"] < 0.03
    assert bayer["mean_tilt_angle"]["abs_error"] < 5.0
    # Demosaicing costs some texture at this half size (seed 4: leaf area -10.9 % vs -8.6 % from RGB;
    # at the demo's 1280x1024 Bayer gives +3.2 %): close to the RGB result, not better.
    assert abs(bayer["leaf_area"]["rel_error"] - rgb["leaf_area"]["rel_error"]) < 0.05
