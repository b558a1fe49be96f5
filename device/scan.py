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
        trig, cams, tt = rig.trigger, rig.cameras, rig.turntable
        trig.hello()
        trig.configure_lines(BOTH_LINES, cfg["trigger"]["pulse_us"])
        trig.set_strobe(cfg["trigger"]["strobe_delay_us"], cfg["trigger"]["strobe_width_us"])
        for cam in cams.values():
            cam.set_exposure(cfg["cameras"]["exposure_s"])
            cam.set_gain(cfg["cameras"]["gain"])
            cam.set_trigger("Line0")
            cam.start()
        trig.arm()
        timeout = cfg["cameras"]["frame_timeout_s"]
        try:
            for view, angle in enumerate(plan.angles_deg):
                tt.move_to(angle)
                pos_deg = tt.wait_settled(angle, cfg["turntable"]["settle_tolerance_deg"],
                                          cfg["turntable"]["move_timeout_s"])
                now = time.monotonic_ns()
                rec.write_json(topics.TURNTABLE, {"angle_rad": math.radians(pos_deg), "target_rad": math.radians(angle),
                                                  "state": "Idle", "settled": True}, now)
                rec.write_protobuf(topics.TF, images.turntable_transform(math.radians(pos_deg), now), now)
                trig.fire()
                ev = trig.wait_event(timeout)
                rec.write_json(topics.TRIGGER, {
                    "trigger_id": ev.trigger_id, "controller_us": ev.controller_us,
                    "strobe_delay_us": cfg["trigger"]["strobe_delay_us"],
                    "strobe_width_us": cfg["trigger"]["strobe_width_us"], "lines_mask": BOTH_LINES,
                }, ev.host_ns, ev.trigger_id)
                frames = {name: wait_frame(cam, ev.trigger_id, timeout) for name, cam in cams.items()}
                _record_pair(rec, ev.trigger_id, view, math.radians(pos_deg), frames)
                if all(frames.values()):
                    summary.pairs += 1
                else:
                    summary.drops += 1
                summary.angles_deg.append(pos_deg)
                if progress:
                    progress(view + 1, len(plan.angles_deg), pos_deg, all(frames.values()))
        finally:
            trig.disarm()
            for cam in cams.values():
                cam.stop()
    summary.seconds = time.monotonic() - t0
    return summary


def _record_pair(rec: McapRecorder, trigger_id: int, view: int, angle_rad: float,
                 frames: dict[str, Frame | None]) -> None:
    pair = {"trigger_id": trigger_id, "view": view, "turntable_angle_rad": angle_rad,
            "dropped": not all(frames.values())}
    for name, f in frames.items():
        if f is None:
            rec.write_json(topics.FAULT, {"device": f"camera {name}", "reason": f"no frame for trigger {trigger_id}",
                                          "recovered": True})
            continue
        t = time.monotonic_ns()
        rec.write_image(name, f.image, f.timestamp_ns, t, trigger_id)
        pair[f"{name}_log_time_ns"] = t
        pair[f"{name}_frame_id"] = f.frame_id
        if "depth" in f.extras:
            rec.write_protobuf(topics.sim_depth_topic(name),
                               images.raw_image(f.extras["depth"], topics.CAMERA_FRAMES[name], f.timestamp_ns), t,
                               trigger_id)
            rec.write_protobuf(topics.sim_labels_topic(name),
                               images.png_image(f.extras["labels"], topics.CAMERA_FRAMES[name], f.timestamp_ns), t,
                               trigger_id)
    rec.write_json(topics.PAIR, pair, sequence=trigger_id)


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
