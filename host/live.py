"""Live 3D in rerun: the pairs, their disparity, a point cloud and the exposure plots, with one layout.

The console (host/console) feeds it the logger's previews; `phenorig view` feeds it a recorded
log. Disparity is computed here, on the host, by SGBM on the *downsampled previews* (320 px wide,
as the logger sends them), rectified with the rig's calibration scaled to that size: the rig
never spends CPU on the live view and the stream stays a few tens of kB a pair. It is a live
check of focus, overlap and exposure, not a measurement (`phenorig analyze` measures on the full
frames of the log).

Entities (all recordings, live or from a log):

| entity | archetype | what |
|---|---|---|
| `live/left`, `live/right` | EncodedImage (JPEG) or Image | the pair as received |
| `live/disparity` | Image (colour-mapped, turbo) | SGBM disparity of the rectified pair |
| `live/depth` | DepthImage (m) | depth from that disparity |
| `world/cloud` | Points3D (m, world frame, z up) | the pair's points with their colours |
| `plots/exposure_us/<cam>`, `plots/gain/<cam>`, `plots/saturated_pct/<cam>` | Scalars | per camera |
| `plots/strobe_us/delay`, `plots/strobe_us/width`, `plots/pair_rate_hz`, `plots/queue_depth` | Scalars | rig |
| `log/events` | TextLog | marks, pauses, faults |

Timelines: `pair` (the session's pair number) for the images and cloud, `session_time`
(seconds since the session began) for everything.
"""

from __future__ import annotations

import logging
import subprocess
from dataclasses import dataclass

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from protocol.calibration import CameraIntrinsics, StereoCalibration
from protocol.errors import UserError

log = logging.getLogger(__name__)

APP_ID = "phenorig_live"
LIVE_WIDTH = 320  # the logger's preview width; a recorded log is brought down to it too
DEPTH_RANGE_M = (0.3, 2.5)  # depths searched and kept (the rigs work at 0.4 .. 1.5 m)


def blueprint() -> rrb.Blueprint:
    """Both images on top, disparity and the 3D cloud below, exposure plots on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(rrb.Spatial2DView(origin="live/left", name="left"),
                               rrb.Spatial2DView(origin="live/right", name="right")),
                rrb.Horizontal(rrb.Spatial2DView(origin="live/disparity", name="disparity"),
                               rrb.Spatial3DView(origin="world", name="3D cloud")),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/exposure_us", name="exposure (us)"),
                rrb.TimeSeriesView(origin="plots/saturated_pct", name="saturated (%)"),
                rrb.TimeSeriesView(origin="plots/gain", name="gain"),
                rrb.TimeSeriesView(origin="plots/strobe_us", name="strobe (us)"),
                rrb.TimeSeriesView(origin="plots", contents=["plots/pair_rate_hz", "plots/queue_depth"],
                                   name="pair rate (Hz), queue"),
                rrb.TextLogView(origin="log", name="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def scaled_calibration(calib: StereoCalibration, width: int, height: int) -> StereoCalibration:
    """The calibration of the same cameras imaging at width x height (a downsampled stream)."""
    sx, sy = width / calib.image_size[0], height / calib.image_size[1]
    scale = np.diag([sx, sy, 1.0])

    def cam(c: CameraIntrinsics) -> CameraIntrinsics:
        return CameraIntrinsics(scale @ c.K, c.D.copy())

    return StereoCalibration((width, height), cam(calib.left), cam(calib.right), calib.R, calib.T,
                             calib.world_from_left, calib.camera_height_m)


@dataclass
class PairResult:
    disparity: np.ndarray  # float32 px, NaN invalid
    points: np.ndarray  # Nx3 world (m)
    colors: np.ndarray  # Nx3 uint8


class LiveStereo:
    """Rectify and match small pairs; the maps are built once per image size."""

    def __init__(self, calibration: StereoCalibration | None):
        self.calibration = calibration
        self._size = None
        self._rect = None

    def _rectifier(self, width: int, height: int):
        from analysis.stereo import Rectifier

        if self._size != (width, height):
            self._rect = Rectifier.from_calibration(scaled_calibration(self.calibration, width, height))
            self._size = (width, height)
        return self._rect

    def compute(self, left: np.ndarray, right: np.ndarray) -> PairResult | None:
        if self.calibration is None or left.shape != right.shape:
            return None
        from analysis.disparity import bare_settings, compute_disparity

        h, w = left.shape[:2]
        rect = self._rectifier(w, h)
        rl, rr_ = rect.rectify(left, right)
        lo, num = rect.disparity_range(*DEPTH_RANGE_M)
        num = min(num, max(16, (w // 3) // 16 * 16))
        gl, gr = cv2.cvtColor(rl, cv2.COLOR_RGB2GRAY), cv2.cvtColor(rr_, cv2.COLOR_RGB2GRAY)
        # the matcher's bare mode, a frame's worth of time: it leaves its first min+num columns empty (a
        # margin would fill them, but with matches into the margin that put more wrong points in the cloud
        # than right ones: measured on the sim)
        disp = compute_disparity(gl, gr, bare_settings(lo, num))
        valid = np.isfinite(disp) & (disp > 0)
        pts = cv2.reprojectImageTo3D(np.where(valid, disp, 0).astype(np.float32), rect.Q)
        z = pts[..., 2]
        keep = valid & (z > DEPTH_RANGE_M[0]) & (z < DEPTH_RANGE_M[1])
        cam_pts = pts[keep]
        world = (rect.world_from_rectified() @ np.c_[cam_pts, np.ones(len(cam_pts))].T).T[:, :3]
        return PairResult(disp, world.astype(np.float32), rl[keep])


def _viewer_binary() -> str:
    """rerun's viewer binary itself (.venv/bin/rerun is a Python wrapper that runs it as a child,
    which a terminate would not reach)."""
    import shutil
    import sys
    from pathlib import Path

    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).with_name("rerun")
        if binary.exists():
            return str(binary)
    except ImportError:
        pass
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else (shutil.which("rerun") or "rerun")


class ViewerError(UserError):
    """rerun's viewer could not be started (its ports taken, no `rerun` executable)."""


NATIVE_VIEWER_PORT = 9876  # rerun's own default, so `rerun` started by hand finds the same viewer


def _wait_listening(proc: subprocess.Popen, host: str, ports, what: str, timeout_s: float = 30.0) -> None:
    """Return once every port accepts on host; ViewerError (the process killed) if it exits or times out."""
    import socket
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise ViewerError(f"{what} did not start (port {', '.join(map(str, ports))} in use, or no display?)")
        try:
            for port in ports:
                socket.create_connection((host, port), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                proc.kill()
                proc.wait(5)
                raise ViewerError(f"{what} did not listen within {timeout_s:g} s") from None
            time.sleep(0.1)


class LiveRecording:
    """One rerun recording stream with the live layout; where it goes is chosen by the constructors."""

    def __init__(self, recording: rr.RecordingStream, calibration: StereoCalibration | None = None):
        self.rec = recording
        self.stereo = LiveStereo(calibration)
        self.pairs = 0
        self._viewer_process = None  # the `rerun --serve-web` process web_viewer() started, if any
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # -- sinks -------------------------------------------------------------------------------
    @classmethod
    def to_file(cls, path, calibration=None) -> "LiveRecording":
        rec = rr.RecordingStream(APP_ID)
        rec.save(str(path), default_blueprint=blueprint())
        return cls(rec, calibration)

    @classmethod
    def spawn_viewer(cls, calibration=None) -> "LiveRecording":
        """A native viewer on this machine (needs a display), its gRPC server on loopback only.

        rr.spawn takes no address, and rerun then listens on every interface; this starts the
        viewer as rr.spawn would (detached, app only), with `--bind 127.0.0.1`. A viewer already
        listening on the port is reused, as rr.spawn does.
        """
        import os
        import socket

        port = NATIVE_VIEWER_PORT
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        except OSError:  # none there yet: start one
            try:
                proc = subprocess.Popen([_viewer_binary(), "--bind", "127.0.0.1", "--port", str(port),
                                         "--memory-limit", "75%", "--server-memory-limit", "1GiB"],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                        env={**os.environ, "RERUN_APP_ONLY": "true"})
            except OSError as e:
                raise ViewerError(f"cannot run rerun's viewer ({e})") from None
            _wait_listening(proc, "127.0.0.1", (port,), f"rerun's viewer on 127.0.0.1:{port}")
        rec = rr.RecordingStream(APP_ID)
        rec.connect_grpc(f"rerun+http://127.0.0.1:{port}/proxy", default_blueprint=blueprint())
        return cls(rec, calibration)

    @classmethod
    def web_viewer(cls, web_port: int, grpc_port: int, calibration=None,
                   bind: str = "127.0.0.1") -> tuple["LiveRecording", str]:
        """rerun's web viewer and gRPC proxy as a `rerun --serve-web` process bound to `bind` only
        (the SDK's own serve_grpc/serve_web_viewer listen on every interface and take no address);
        returns the recording and the viewer's URL. ViewerError when it does not come up."""
        try:
            proc = subprocess.Popen([_viewer_binary(), "--serve-web", "--bind", bind,
                                     "--web-viewer-port", str(web_port), "--port", str(grpc_port),
                                     "--server-memory-limit", "256MiB"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        except OSError as e:
            raise ViewerError(f"cannot run rerun's viewer ({e})") from None
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        _wait_listening(proc, host, (grpc_port, web_port), f"rerun's web viewer on {bind}:{web_port}")
        uri = f"rerun+http://{host}:{grpc_port}/proxy"
        rec = rr.RecordingStream(APP_ID)
        rec.connect_grpc(uri, default_blueprint=blueprint())
        live = cls(rec, calibration)
        live._viewer_process = proc
        return live, f"http://{host}:{web_port}/?url={uri}&renderer=webgl"

    def set_calibration(self, calibration: StereoCalibration | None) -> None:
        if calibration is not None:
            self.stereo = LiveStereo(calibration)

    # -- data ----------------------------------------------------------------------------------
    def _time(self, session_time_s: float | None, sequence: int | None = None) -> None:
        if session_time_s is not None:
            self.rec.set_time("session_time", duration=float(session_time_s))
        if sequence is not None:
            self.rec.set_time("pair", sequence=int(sequence))

    def log_pair(self, sequence: int, left: np.ndarray, right: np.ndarray, session_time_s: float | None = None,
                 left_jpeg: bytes | None = None, right_jpeg: bytes | None = None) -> PairResult | None:
        """One pair (RGB uint8 arrays; the JPEG bytes as received, when there are, are logged as they are)."""
        self._time(session_time_s, sequence)
        for name, img, jpeg in (("left", left, left_jpeg), ("right", right, right_jpeg)):
            if jpeg is not None:
                self.rec.log(f"live/{name}", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
            else:
                self.rec.log(f"live/{name}", rr.Image(img).compress(jpeg_quality=85))
        self.pairs += 1
        try:
            result = self.stereo.compute(left, right)
        except Exception as e:  # a live view must not stop on one bad pair; the reason is kept
            log.warning("live: disparity of pair %s failed: %s", sequence, e)
            return None
        if result is None:
            return None
        disp = result.disparity
        valid = np.isfinite(disp)
        if valid.any():
            lo, hi = float(np.nanmin(disp)), float(np.nanmax(disp))
            scaled = np.where(valid, (disp - lo) / max(hi - lo, 1e-6) * 255, 0).astype(np.uint8)
            colour = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)[:, :, ::-1].copy()
            colour[~valid] = 0
        else:
            colour = np.zeros((*disp.shape, 3), np.uint8)
        self.rec.log("live/disparity", rr.Image(colour))
        rect = self.stereo._rect
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(valid & (disp > 0), rect.focal_px * rect.baseline_m / disp, 0).astype(np.float32)
        self.rec.log("live/depth", rr.DepthImage(depth, meter=1.0))
        self.rec.log("world/cloud", rr.Points3D(result.points, colors=result.colors, radii=0.002))
        return result

    def log_scalars(self, session_time_s: float, values: dict[str, float]) -> None:
        """values: plot path under plots/ -> number (None values are skipped)."""
        self._time(session_time_s)
        for path, v in values.items():
            if v is not None:
                self.rec.log(f"plots/{path}", rr.Scalars(float(v)))

    def log_health(self, session_time_s: float, health: dict) -> None:
        """The plotted figures of one logger health message."""
        self.log_scalars(session_time_s, health_scalars(health))

    def log_event(self, session_time_s: float | None, text: str, level: str = "INFO") -> None:
        self._time(session_time_s)
        self.rec.log("log/events", rr.TextLog(text, level=level))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        proc = self._viewer_process
        if proc is not None:  # the web viewer this recording started goes with it
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


def health_scalars(health: dict) -> dict[str, float | None]:
    """What the plots show, from a logger health message (protocol/control.py)."""
    out: dict[str, float | None] = {}
    acq = health.get("acquisition") or {}
    light = acq.get("light") or {}
    for cam, st in (health.get("cameras") or {}).items():
        out[f"exposure_us/{cam}"] = st["exposure_s"] * 1e6 if st.get("exposure_s") is not None else None
        out[f"gain/{cam}"] = st.get("gain")
        share = st.get("saturated_share")
        out[f"saturated_pct/{cam}"] = share * 100 if share is not None else None
    if light:
        out["strobe_us/delay"] = light.get("strobe_delay_us")
        out["strobe_us/width"] = light.get("strobe_width_us")
    if acq:
        out["pair_rate_hz"] = acq.get("pair_rate_hz")
        out["queue_depth"] = acq.get("queue_depth")
    return out


def decode_jpeg(data: bytes) -> np.ndarray | None:
    """RGB uint8 of a JPEG, or None when it is not one."""
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return None if arr is None else arr[:, :, ::-1].copy()
