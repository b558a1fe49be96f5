"""One acquisition session: whatever trigger mode the plan says, through the acquisition engine.

turntable: step and shoot (move, settle, fire, pair, record; a device that
drops off is reconnected and the view repeated); free_run, distance and single
as in device/acquisition/modes.py. Frames are paired by trigger id with drop
accounting (device/acquisition/pairing.py): a frame that does not come in time
becomes a drop record, never a wrong pair.
"""

from __future__ import annotations

import glob
import json
import platform
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol import topics
from protocol.outpath import check_output

from .. import __version__
from .engine import AcquisitionEngine
from .modes import runner_for
from ..rig.config import ConfigError, RigConfig
from .recorder import McapRecorder, RecorderStopped, install_signal_handlers
from ..rig import Rig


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
    pairs: int = 0  # complete pairs; after an early stop, those the log holds on disk
    drops: int = 0
    seconds: float = 0.0
    angles_deg: list[float] = field(default_factory=list)
    resumes: int = 0  # views repeated after a device dropped off and came back
    mode: str = "turntable"
    status: dict = field(default_factory=dict)  # the engine's counters at the end
    stopped: str | None = None  # why recording stopped before the plan's end (disk full, a signal, a write error)
    exit_status: int | None = None  # a signal's exit status (128 + signal number, 130 for SIGINT)


def run_scan(rig: Rig, out: str | Path, plan: ScanPlan | None = None, progress=None,
             stop_event: threading.Event | None = None, on_pair=None, on_engine=None,
             config: RigConfig | None = None, install_signals: bool = False) -> ScanSummary:
    """Record one session to out. A ScanPlan (or the config's mode 'turntable') scans the turntable;
    otherwise the config's mode runs until [plan] pairs, duration_s or stop_event.

    config: the session's configuration when it differs from the rig's (the logger's per-session
    plan); on_engine(engine): called once the engine runs, so a caller can change settings live;
    install_signals: SIGTERM/SIGINT close the log cleanly (the command line; the logger has its own).
    A recorder that stops early (disk full, a signal, a write error) ends the session: the summary
    says why in `stopped` and counts what the log holds.
    """
    cfg = config or rig.config
    mode = "turntable" if plan is not None else cfg["plan"]["mode"]
    if mode == "turntable" and rig.turntable is None:
        raise ConfigError(f"{cfg.source}: a turntable scan needs a turntable ([turntable] backend is 'none')")
    if mode == "turntable":
        plan = plan or ScanPlan.from_config(cfg)
    summary = ScanSummary(Path(out), mode=mode)
    t0 = time.monotonic()
    r, mib = cfg["recorder"], 1 << 20
    recorder = McapRecorder(out, queue_bytes=int(r["queue_mb"] * mib), disk_reserve_bytes=int(r["disk_reserve_mb"] * mib),
                            max_file_bytes=int(r["max_file_mb"] * mib) or None, max_file_seconds=r["max_file_s"] or None,
                            compression=r["compression"])
    previous_handlers: dict = {}
    try:
        if install_signals:
            previous_handlers = install_signal_handlers(recorder)
        _record(rig, recorder, cfg, mode, plan, summary, progress, stop_event, on_pair, on_engine)
    except RecorderStopped:
        if recorder.halt_reason is None:
            raise
    except (SystemExit, KeyboardInterrupt) as e:  # the handlers' way out of a blocking wait
        if not install_signals or recorder.halt_reason is None:
            raise
        summary.exit_status = 130 if isinstance(e, KeyboardInterrupt) else int(e.code or 1)
    finally:
        try:
            recorder.close()
        except RecorderStopped:  # a write error: halt_reason names it
            pass
        for signum, handler in previous_handlers.items():
            signal.signal(signum, handler)
    summary.stopped = recorder.halt_reason
    if summary.stopped:  # what the log holds, not what was triggered
        summary.pairs, summary.drops = recorder.tallies.get("pairs", 0), recorder.tallies.get("drops", 0)
    summary.seconds = time.monotonic() - t0
    return summary


def _record(rig, rec, cfg, mode, plan, summary, progress, stop_event, on_pair, on_engine) -> None:
    """The session's metadata, calibration and truth, then the engine under the mode's runner."""
    plan_record = {"mode": mode, **({"angles_deg": plan.angles_deg} if plan else {}),
                   **{k: cfg["plan"][k] for k in ("rate_hz", "spacing_m", "pairs", "duration_s", "projection")}}
    rec.metadata(topics.META_SESSION, {
        "config": cfg.text, "config_source": cfg.source, "phenorig": __version__,
        "python": platform.python_version(), "log_format": topics.LOG_FORMAT_VERSION,
        "plan": json.dumps(plan_record),
    })
    if rig.calibration is not None:
        rec.write_calibration(rig.calibration)
    else:
        rec.write_json(topics.FAULT, {"device": "rig", "reason": "no calibration configured: the log cannot be "
                                      "analysed until one is given ([rig] calibration)", "recovered": False})
    if rig.sim is not None and rig.sim.scene is not None:  # twins without the simulated scene have no truth
        truth = rig.sim.truth()
        rec.write_json(topics.SIM_TRUTH, {"traits": {k: v for k, v in truth.items() if k != "params"},
                                          "scene": truth.get("params", {})})
    engine = AcquisitionEngine(rig, rec, mode=mode, config=cfg)
    if on_pair is not None:
        engine.on_pair(on_pair)
    engine.start()
    if on_engine is not None:
        on_engine(engine)
    try:
        result = runner_for(engine, cfg["plan"], plan.angles_deg if plan else None, progress).run(stop_event)
        summary.pairs, summary.drops = result.pairs, result.drops
        summary.angles_deg, summary.resumes = result.angles_deg, result.resumes
    finally:
        engine.stop()  # also on Ctrl-C: the caller then closes the file cleanly
        engine.report_recording_stopped()
        summary.status = engine.status()


def main(args) -> int:
    """`phenorig scan --config RIG.toml --out LOG.mcap`: the config's mode until pairs / duration_s / Ctrl-C."""
    from ..rig.config import load

    cfg = load(args.config)
    check_scan_output(args.out, cfg, getattr(args, "force", False))
    with Rig(cfg) as rig:
        s = run_scan(rig, args.out, progress=_print_progress, install_signals=True)
    if s.stopped:
        print(f"phenorig scan: recording stopped ({s.stopped}): {s.path} holds {s.pairs} pairs, {s.drops} drops",
              file=sys.stderr)
        return s.exit_status or 2
    print(f"wrote {s.path}: {s.mode}, {s.pairs} pairs, {s.drops} drops in {s.seconds:.1f} s "
          f"({s.status.get('duplicates', 0)} duplicate, {s.status.get('late', 0)} late frames)")
    return 0 if s.drops == 0 else 1


def check_scan_output(out: str | Path, cfg: RigConfig, force: bool) -> None:
    """Refuse an output that is the config or its calibration, not a regular file, or (without
    force) an earlier recording: the name itself or, when the config rotates files, NAME-0001.mcap, ..."""
    inputs = [cfg.source, *filter(None, [cfg.calibration_path()])]
    check_output(out, inputs=inputs, force=force)
    out = Path(out)
    pattern = f"{glob.escape(out.stem)}-[0-9][0-9][0-9][0-9]{glob.escape(out.suffix or '.mcap')}"
    for path in sorted(out.parent.glob(pattern)):
        check_output(path, inputs=inputs, force=force)


def _print_progress(i: int, n: int, angle: float, ok: bool) -> None:
    print(f"  view {i}/{n} at {angle:6.1f} deg {'ok' if ok else 'DROPPED'}", flush=True)
