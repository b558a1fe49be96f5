"""The rerun logging of the live view and of `phenorig view`: which entities and timelines are written.

Read back from the .rrd with rerun.chunk.RrdReader; the disparity and cloud come from the real sim
rig's calibration and renders, and the cloud must land where the sim's plant is.
"""

import subprocess
import sys

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader
from scipy.spatial import cKDTree

from host.live import LiveRecording, decode_jpeg, health_scalars, scaled_calibration


def entities(path) -> dict[str, set[str]]:
    """entity path -> timelines it is logged on."""
    out: dict[str, set[str]] = {}
    for chunk in RrdReader(str(path)).stream().collect().stream():
        out.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
    return out


def truth_points(pair, calib):
    """The sim's exact surface points seen by the left camera (world frame) and their labels."""
    depth, labels = pair.truth["left_depth"], pair.truth["left_labels"]
    K = calib.left.K
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u]
    cam = np.c_[(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z, np.ones_like(z)]
    return (cam @ calib.world_from_left.T)[:, :3], labels[v, u]


def column(path, entity: str, component: str) -> list:
    values = []
    for chunk in RrdReader(str(path)).stream().collect().stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith(component):
                    values += batch.column(name).to_pylist()
    return values


def blueprint_views(path) -> set[tuple[str, str]]:
    """(view class, origin) of every view in the blueprint the .rrd carries."""
    reader = RrdReader(str(path))
    views = set()
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).collect().stream():
            batch = chunk.to_record_batch()
            cols = {n.split(":")[-1]: batch.column(n).to_pylist() for n in batch.schema.names
                    if n.startswith("ViewBlueprint:")}
            if "class_identifier" in cols and "space_origin" in cols:
                views |= {(k[0], o[0]) for k, o in zip(cols["class_identifier"], cols["space_origin"]) if k and o}
    return views


JOB_LAYOUT = {("2D", "live/left"), ("2D", "live/right"), ("2D", "live/disparity"), ("3D", "world"),
              ("TimeSeries", "plots/exposure_us"), ("TimeSeries", "plots/saturated_pct"), ("TimeSeries", "plots/gain"),
              ("TimeSeries", "plots/strobe_us"), ("TextLog", "log")}


@pytest.fixture(scope="module")
def scan_log(tmp_path_factory):
    """A 3-view turntable scan of the sim plant at 320x256, with a mark and a pause in the log."""
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import ScanPlan, run_scan
    from protocol import topics

    out = tmp_path_factory.mktemp("scan") / "scan.mcap"
    cfg = config.load(config.builtin("sim")).with_values(sim={"width": 320, "height": 256,
                                                              "record_pixel_truth": True})

    def on_engine(engine):
        engine.rec.write_json(topics.MARK, {"note": "plot 7", "time_unix_s": 0.0})

    with Rig(cfg) as rig:
        run_scan(rig, out, ScanPlan([0.0, 120.0, 240.0]), on_engine=on_engine)
        calib = rig.calibration
    return out, calib


def test_a_live_pair_and_health_become_images_disparity_cloud_and_plots(tmp_path, scan_log):
    from analysis.logread import LogReader

    log, calib = scan_log
    pair = next(LogReader(log).pairs())
    small = [cv2.resize(img, (320, 256), interpolation=cv2.INTER_AREA) for img in (pair.left, pair.right)]
    jpegs = [cv2.imencode(".jpg", np.ascontiguousarray(im[:, :, ::-1]))[1].tobytes() for im in small]
    decoded = [decode_jpeg(j) for j in jpegs]
    live = LiveRecording.to_file(tmp_path / "live.rrd", calib)
    result = live.log_pair(5, decoded[0], decoded[1], 1.5, jpegs[0], jpegs[1])
    health = {"cameras": {"left": {"exposure_s": 0.0003, "gain": 1.0, "saturated_share": 0.01},
                          "right": {"exposure_s": 0.0003, "gain": 1.0, "saturated_share": 0.02}},
              "acquisition": {"pair_rate_hz": 9.5, "queue_depth": 0,
                              "light": {"strobe_delay_us": 0, "strobe_width_us": 1500}}}
    live.log_health(2.0, health)
    live.log_event(2.5, "mark: plot 7")
    live.close()
    ents = entities(tmp_path / "live.rrd")
    for e in ("/live/left", "/live/right", "/live/disparity", "/live/depth", "/world/cloud"):
        assert {"pair", "session_time"} <= ents[e], (e, ents.get(e))
    for e in ("/plots/exposure_us/left", "/plots/saturated_pct/right", "/plots/strobe_us/width",
              "/plots/pair_rate_hz", "/log/events"):
        assert "session_time" in ents[e], e
    assert column(tmp_path / "live.rrd", "/plots/saturated_pct/right", "Scalars:scalars")[0] == [pytest.approx(2.0)]
    assert column(tmp_path / "live.rrd", "/plots/exposure_us/left", "Scalars:scalars")[0] == [pytest.approx(300.0)]
    # the cloud lies on the sim's true surfaces (world frame, z up): median within 2 cm around the plant,
    # what one pixel of disparity is worth at 320 px and 0.6 m
    assert result is not None and len(result.points) > 1000
    truth = truth_points(pair, calib)
    plant = truth[0][truth[1] >= 4]
    near_plant = np.all((result.points > plant.min(0) - 0.02) & (result.points < plant.max(0) + 0.02), axis=1)
    assert near_plant.sum() > 1000
    dist, _ = cKDTree(truth[0]).query(result.points[near_plant])
    assert np.median(dist) < 0.02
    assert blueprint_views(tmp_path / "live.rrd") >= JOB_LAYOUT  # the layout travels with the recording


def test_health_scalars_skip_what_the_rig_did_not_say():
    assert health_scalars({"rig": "x"}) == {}
    out = health_scalars({"cameras": {"left": {"exposure_s": None, "gain": 2.0}}})
    assert out == {"exposure_us/left": None, "gain/left": 2.0, "saturated_pct/left": None}


def test_scaled_calibration_keeps_the_geometry():
    from protocol.calibration import CameraIntrinsics, StereoCalibration

    K = np.array([[1000.0, 0, 640], [0, 1000, 512], [0, 0, 1]])
    c = StereoCalibration((1280, 1024), CameraIntrinsics(K, np.zeros(5)), CameraIntrinsics(K, np.zeros(5)),
                          np.eye(3), np.array([-0.089, 0, 0]))
    s = scaled_calibration(c, 320, 256)
    assert s.image_size == (320, 256) and s.left.K[0, 0] == 250 and s.left.K[1, 2] == 128
    assert s.baseline_m == pytest.approx(0.089)


def test_phenorig_view_saves_the_log_with_the_live_layout(tmp_path, scan_log):
    log, _ = scan_log
    out = tmp_path / "view.rrd"
    proc = subprocess.run([sys.executable, "-m", "host.cli", "view", str(log), "--save", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "3 pairs" in proc.stdout
    ents = entities(out)
    for e in ("/live/left", "/live/right", "/live/disparity", "/world/cloud", "/plots/exposure_us/left",
              "/plots/saturated_pct/left", "/plots/strobe_us/width", "/log/events"):
        assert e in ents, (e, sorted(ents))
    assert ents["/live/left"] >= {"pair", "session_time"}
    pairs = [c for c in RrdReader(str(out)).stream().collect().stream() if c.entity_path == "/world/cloud"]
    assert sum(c.num_rows for c in pairs) == 3
    assert blueprint_views(out) >= JOB_LAYOUT
    texts = [t for row in column(out, "/log/events", "TextLog:text") for t in row]
    assert "mark: plot 7" in texts
    verify = subprocess.run([str(__import__("pathlib").Path(sys.executable).parent / "rerun"), "rrd", "verify",
                             str(out)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr


def test_phenorig_view_of_a_bad_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log at all")
    proc = subprocess.run([sys.executable, "-m", "host.cli", "view", str(bad), "--save", str(tmp_path / "o.rrd")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and str(bad) in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_phenorig_view_of_a_missing_file_is_one_line(tmp_path):
    missing = tmp_path / "nowhere.mcap"
    proc = subprocess.run([sys.executable, "-m", "host.cli", "view", str(missing), "--save", str(tmp_path / "o.rrd")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and f"{missing}: no such log file" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "o.rrd").exists()


def _listening_on(port: int) -> set[str]:
    """The IPv4/IPv6 addresses (hex, as /proc/net shows them) listening on a TCP port."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, hexport = local.split(":")
            if state == "0A" and int(hexport, 16) == port:  # 0A: LISTEN
                found.add(addr)
    return found


def test_the_web_viewer_listens_on_loopback_only_and_goes_with_its_recording():
    import socket

    def free_port():
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    web, grpc = free_port(), free_port()
    live, url = LiveRecording.web_viewer(web, grpc)
    try:
        assert url.startswith(f"http://127.0.0.1:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy")
        for port in (web, grpc):
            assert _listening_on(port) == {"0100007F"}, port  # 127.0.0.1, not 0.0.0.0
        live.log_event(0.0, "hello")
    finally:
        live.close()
    assert live._viewer_process.poll() is not None
    for port in (web, grpc):  # nor its viewer binary (a child of the wrapper)
        assert not _listening_on(port), port


FAKE_RERUN = """#!{python}
# Listens as rerun's viewer does: on --bind (default 0.0.0.0, like rerun) and --port (default 9876).
import json, os, socket, sys
args = sys.argv[1:]
if "--version" in args:
    sys.exit(print("rerun-cli 0.41.0"))
bind = args[args.index("--bind") + 1] if "--bind" in args else "0.0.0.0"
port = int(args[args.index("--port") + 1]) if "--port" in args else 9876
s = socket.socket()
s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind((bind, port))
s.listen()
with open({log!r}, "w") as f:
    json.dump({{"pid": os.getpid(), "port": port, "args": args}}, f)
while True:
    s.accept()
"""


def test_the_native_viewer_listens_on_loopback_only(tmp_path, monkeypatch):
    """The console's (and `phenorig view`'s) native viewer: rerun's default would be every interface."""
    import json
    import os
    import signal
    import socket

    import host.live
    from tests.logger_process import free_port, wait_for

    fake = tmp_path / "rerun"
    fake.write_text(FAKE_RERUN.format(python=sys.executable, log=str(tmp_path / "viewer.json")))
    fake.chmod(0o755)
    monkeypatch.setattr(host.live, "_viewer_binary", lambda: str(fake))
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))  # where rerun is looked for beside Python
    monkeypatch.setattr(host.live, "NATIVE_VIEWER_PORT", free_port(), raising=False)
    live = None
    try:
        live = LiveRecording.spawn_viewer()
        wait_for(lambda: (tmp_path / "viewer.json").exists(), 30, "the viewer to start")
        started = json.loads((tmp_path / "viewer.json").read_text())
        assert _listening_on(started["port"]) == {"0100007F"}  # 127.0.0.1, not 0.0.0.0
        with socket.create_connection(("127.0.0.1", started["port"]), timeout=5):
            pass
    finally:
        if live is not None:
            live.rec.disconnect()
        if (tmp_path / "viewer.json").exists():
            os.kill(json.loads((tmp_path / "viewer.json").read_text())["pid"], signal.SIGKILL)
