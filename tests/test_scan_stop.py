"""A scan whose recorder stops before the plan's end (disk full, SIGTERM): it ends at once, in one line,
with the pairs the log holds."""

import argparse
import shutil
import signal
import threading
import time

import pytest

from device import logtools
from device.rig import config
from device.acquisition import scan as scan_cli
from device.rig import Rig
from device.acquisition.scan import run_scan
from tests.scan_process import sigterm_once_written

MiB = 1 << 20


def sim_config(**plan):
    return config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False}, cameras={"frame_timeout_s": 5.0},
        plan=plan)


def small_disk(monkeypatch, folder, free_mb):
    """The disk under `folder` has free_mb less what the logs there hold (the recorder's view of it)."""
    def disk_usage(path):
        free = int(free_mb * MiB) - sum(f.stat().st_size for f in folder.glob("*.mcap"))
        return shutil._ntuple_diskusage(1 << 40, (1 << 40) - free, free)

    monkeypatch.setattr(shutil, "disk_usage", disk_usage)


@pytest.mark.parametrize("mode", ["free_run", "distance"])
def test_a_scan_that_fills_the_disk_stops_in_one_line_with_the_pairs_the_log_holds(
        tmp_path, monkeypatch, capsys, caplog, mode):
    cfg = sim_config(mode=mode, rate_hz=10.0, spacing_m=0.1, pairs=400).with_values(recorder={"disk_reserve_mb": 8})
    (tmp_path / "rig.toml").write_text(cfg.text)
    out = tmp_path / "run.mcap"
    small_disk(monkeypatch, tmp_path, free_mb=10)  # 2 MB above the reserve: a few dozen small pairs
    code = scan_cli.main(argparse.Namespace(config=str(tmp_path / "rig.toml"), out=str(out)))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "recording stopped (disk nearly full" in err[0]
    kept = logtools.summarise(out)
    assert f"holds {kept.complete_pairs} pairs" in err[0] and 0 < kept.complete_pairs < 400
    assert not [r for r in caplog.records if r.exc_info], "no traceback per trigger in flight"


def test_in_flight_triggers_are_not_rendered_once_the_recorder_stopped(tmp_path):
    """Frames that could no longer be recorded are neither waited for nor rendered.

    The renderer is held on its first exposure until the scan has returned, so the triggers fired
    meanwhile are still waiting for their render when the recorder stops, however loaded the machine."""
    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "n_leaves": 2, "record_pixel_truth": False},
        cameras={"frame_timeout_s": 60.0}, plan={"mode": "distance", "spacing_m": 0.03, "pairs": 0},
        odometry={"speed_m_s": 3.0})
    release, begun, at_stop = threading.Event(), [], {}

    def hold_renders_and_stop(engine):
        world = engine.rig.sim.world
        render = world.renderer.render

        def held(*args, **kwargs):
            begun.append(world.pending_renders)
            release.wait(60)
            return render(*args, **kwargs)

        world.renderer.render = held

        def stop():
            deadline = time.monotonic() + 60
            while world.pending_renders < 5 and time.monotonic() < deadline:  # triggers waiting for their render
                time.sleep(0.01)
            at_stop.update(queued=world.pending_renders, begun=len(begun))
            engine.rec.request_stop("SIGTERM received")  # what the signal handler does

        threading.Thread(target=stop, daemon=True).start()

    try:
        with Rig(cfg) as rig:
            world = rig.sim.world
            summary = run_scan(rig, tmp_path / "d.mcap", on_engine=hold_renders_and_stop)
            queued_after_scan = world.pending_renders
            release.set()
            deadline = time.monotonic() + 30
            while world.renders < 1 and time.monotonic() < deadline:  # the render under way completes
                time.sleep(0.01)
    finally:
        release.set()
    assert summary.stopped == "SIGTERM received" and at_stop == {"queued": at_stop["queued"], "begun": 1}
    assert at_stop["queued"] >= 5 and world.discarded >= at_stop["queued"]
    assert queued_after_scan == 0, "exposures still queued for rendering after the recording stopped"
    assert len(begun) == 1, "renders begun after the recording stopped"
    assert summary.pairs == logtools.summarise(tmp_path / "d.mcap").complete_pairs


def test_sigterm_of_a_distance_scan_exits_in_one_line_without_tracebacks(tmp_path):
    cfg = sim_config(mode="distance", spacing_m=0.05, pairs=0)
    out = tmp_path / "field.mcap"
    scan = sigterm_once_written(cfg.text, out, 200_000)
    stderr = scan.stderr
    assert scan.returncode == 128 + signal.SIGTERM, stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    kept = logtools.summarise(out)
    assert "recording stopped (SIGTERM received)" in stderr and f"holds {kept.complete_pairs} pairs" in stderr
    assert kept.state.complete  # closed cleanly
