"""Turntable step-and-shoot scan: move, settle, fire one trigger, pair both frames, record.

The scan talks to every device through its driver; on the simulated rig the
drivers' far ends are twins. Frames are paired by trigger id: the cameras are
started before the controller is armed, so camera frame n answers trigger n;
a frame that does not come in time becomes a drop, never a wrong pair.
"""

from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol import images, topics

from . import __version__
from .cameras.base import Camera, Frame, FrameTimeout
from .config import ConfigError, RigConfig
from .drivers.errors import DeviceError, DeviceTimeout, LinkClosed
from .recorder import McapRecorder
from .rig import Rig

BOTH_LINES = 0b11


@dataclass
class ScanPlan:
    angles_deg: list[float]

    @classmethod
    def from_config(cls, cfg: RigConfig) -> "ScanPlan":
        p = cfg["plan"]
        return cls([p["start_deg"] + i * p["step_deg"] for i in range(p["views"])])


@dataclass
class ScanSummary:
    path: Path
    pairs: int = 0
    drops: int = 0
    seconds: float = 0.0
    angles_deg: list[float] = field(default_factory=list)
    resumes: int = 0  # views repeated after a device dropped off and came back


def wait_frame(camera: Camera, trigger_id: int, timeout_s: float) -> Frame | None:
    """The frame answering trigger_id; stale frames are discarded; None after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            frame = camera.get_frame(left)
        except FrameTimeout:
            return None
        if frame.frame_id == trigger_id:
            return frame
    return None


def run_scan(rig: Rig, out: str | Path, plan: ScanPlan | None = None, progress=None) -> ScanSummary:
    cfg = rig.config
    if rig.turntable is None:
        raise ConfigError(f"{cfg.source}: a turntable scan needs a turntable ([turntable] backend is 'none')")
    plan = plan or ScanPlan.from_config(cfg)
    summary = ScanSummary(Path(out))
    t0 = time.monotonic()
    with McapRecorder(out) as rec:
        rec.metadata(topics.META_SESSION, {
            "config": cfg.text, "config_source": cfg.source, "phenorig": __version__,
            "python": platform.python_version(), "log_format": topics.LOG_FORMAT_VERSION,
            "plan": json.dumps({"mode": "turntable", "angles_deg": plan.angles_deg}),
        })
        if rig.calibration is not None:
            rec.write_calibration(rig.calibration)
        else:
            rec.write_json(topics.FAULT, {"device": "rig", "reason": "no calibration configured: the log cannot be "
                                          "analysed until one is given ([rig] calibration)", "recovered": False})
        if rig.sim is not None:
            truth = rig.sim.truth()
            rec.write_json(topics.SIM_TRUTH, {"traits": {k: v for k, v in truth.items() if k != "params"},
                                              "scene": truth.get("params", {})})
        shooter = _Shooter(rig, rec)
        shooter.start()
        try:
            for view, angle in enumerate(plan.angles_deg):
                pos_deg, ok = shooter.shoot_resuming(view, angle)
                summary.pairs += ok
                summary.drops += not ok
                summary.angles_deg.append(pos_deg)
                if progress:
                    progress(view + 1, len(plan.angles_deg), pos_deg, ok)
        finally:
            shooter.stop()
        summary.resumes = shooter.resumes
    summary.seconds = time.monotonic() - t0
    return summary


class _Shooter:
    """Move, settle, fire, pair and record one view; survive a device that drops off and comes back."""

    MAX_RESUMES_PER_VIEW = 3
    RECONNECT_TIMEOUT_S = 30.0

    def __init__(self, rig: Rig, rec: McapRecorder):
        self.rig, self.rec, self.cfg = rig, rec, rig.config
        self.sequence = 0  # session-wide pair number: unique even when the controller restarts its ids
        self.resumes = 0

    def start(self) -> None:
        """Configure the controller and cameras, start the cameras, then arm (so frame n answers trigger n)."""
        trig, c = self.rig.trigger, self.cfg
        trig.hello()
        trig.configure_lines(BOTH_LINES, c["trigger"]["pulse_us"])
        trig.set_strobe(c["trigger"]["strobe_delay_us"], c["trigger"]["strobe_width_us"])
        for cam in self.rig.cameras.values():
            cam.set_exposure(c["cameras"]["exposure_s"])
            cam.set_gain(c["cameras"]["gain"])
            cam.set_trigger("Line0")
            cam.start()
        trig.arm()

    def stop(self) -> None:
        for dev in (self.rig.trigger, *self.rig.cameras.values()):
            try:
                dev.disarm() if dev is self.rig.trigger else dev.stop()
            except DeviceError:
                pass  # already gone: nothing to stop

    def shoot_resuming(self, view: int, angle: float) -> tuple[float, bool]:
        for attempt in range(self.MAX_RESUMES_PER_VIEW + 1):
            try:
                return self.shoot(view, angle)
            except (LinkClosed, DeviceTimeout) as e:
                if attempt == self.MAX_RESUMES_PER_VIEW:
                    raise
                self._fault(str(e), recovered=False)
                self._recover()
                self.resumes += 1
        raise AssertionError("unreachable")

    def _recover(self) -> None:
        """Reconnect every serial device that lost its link; a restarted controller needs re-arming."""
        trig, tt = self.rig.trigger, self.rig.turntable
        if not tt.connected:
            tt.reconnect(self.RECONNECT_TIMEOUT_S)
            self._fault("turntable reconnected; view repeated", recovered=True)
        if not trig.connected:
            trig.reconnect(self.RECONNECT_TIMEOUT_S)
            for cam in self.rig.cameras.values():
                cam.stop()  # restart so the cameras' frame counters match the controller's fresh ids
            self.start()
            self._fault("trigger controller reconnected and re-armed; view repeated", recovered=True)

    def _fault(self, reason: str, recovered: bool) -> None:
        device = reason.split(":", 1)[0] if ":" in reason else "rig"
        self.rec.write_json(topics.FAULT, {"device": device, "reason": reason, "recovered": recovered})

    def shoot(self, view: int, angle: float) -> tuple[float, bool]:
        c, rec, tt, trig = self.cfg, self.rec, self.rig.turntable, self.rig.trigger
        tt.move_to(angle)
        pos_deg = tt.wait_settled(angle, c["turntable"]["settle_tolerance_deg"], c["turntable"]["move_timeout_s"])
        now = time.monotonic_ns()
        rec.write_json(topics.TURNTABLE, {"angle_rad": math.radians(pos_deg), "target_rad": math.radians(angle),
                                          "state": "Idle", "settled": True}, now)
        rec.write_protobuf(topics.TF, images.turntable_transform(math.radians(pos_deg), now), now)
        timeout = c["cameras"]["frame_timeout_s"]
        trig.fire()
        ev = trig.wait_event(timeout)
        self.sequence += 1
        seq = self.sequence
        rec.write_json(topics.TRIGGER, {
            "trigger_id": ev.trigger_id, "controller_us": ev.controller_us,
            "strobe_delay_us": c["trigger"]["strobe_delay_us"],
            "strobe_width_us": c["trigger"]["strobe_width_us"], "lines_mask": BOTH_LINES,
        }, ev.host_ns, seq)
        frames = {name: wait_frame(cam, ev.trigger_id, timeout) for name, cam in self.rig.cameras.items()}
        _record_pair(rec, seq, ev.trigger_id, view, math.radians(pos_deg), frames)
        return pos_deg, all(frames.values())


def _record_pair(rec: McapRecorder, seq: int, trigger_id: int, view: int, angle_rad: float,
                 frames: dict[str, Frame | None]) -> None:
    """Both images (or a fault for each missing one) and the pair record, all under MCAP sequence seq."""
    pair = {"trigger_id": trigger_id, "view": view, "turntable_angle_rad": angle_rad,
            "dropped": not all(frames.values())}
    for name, f in frames.items():
        if f is None:
            rec.write_json(topics.FAULT, {"device": f"camera {name}", "reason": f"no frame for trigger {trigger_id}",
                                          "recovered": True})
            continue
        t = time.monotonic_ns()
        rec.write_image(name, f.image, f.timestamp_ns, t, seq)
        pair[f"{name}_log_time_ns"] = t
        pair[f"{name}_frame_id"] = f.frame_id
        if "depth" in f.extras:
            rec.write_protobuf(topics.sim_depth_topic(name),
                               images.raw_image(f.extras["depth"], topics.CAMERA_FRAMES[name], f.timestamp_ns), t, seq)
            rec.write_protobuf(topics.sim_labels_topic(name),
                               images.png_image(f.extras["labels"], topics.CAMERA_FRAMES[name], f.timestamp_ns), t, seq)
    rec.write_json(topics.PAIR, pair, sequence=seq)


def main(args) -> int:
    """`phenorig scan --config RIG.toml --out LOG.mcap`"""
    from .config import load

    cfg = load(args.config)
    with Rig(cfg) as rig:
        s = run_scan(rig, args.out, progress=_print_progress)
    print(f"wrote {s.path}: {s.pairs} pairs, {s.drops} drops in {s.seconds:.1f} s")
    return 0 if s.drops == 0 else 1


def _print_progress(i: int, n: int, angle: float, ok: bool) -> None:
    print(f"  view {i}/{n} at {angle:6.1f} deg {'ok' if ok else 'DROPPED'}", flush=True)
