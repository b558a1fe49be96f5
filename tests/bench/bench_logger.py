"""Kill -9 of the headless logger during a session: `phenorig recover` keeps every pair older than 1 s.

A real `phenorig logger` process on the simulated rig runs a free-run session
(20 pairs/s, small frames); the status endpoint says how many pairs the
engine had handed to the recorder at each moment; after SIGKILL the log is
recovered and every pair handed over more than a second before the kill must
be in it.
"""

from __future__ import annotations

import signal
import subprocess
import tempfile
import time
from pathlib import Path

from tests.logger_process import Client, connect_when_up, start_logger

CMD = ".venv/bin/python -m tests.bench --only bench_logger"


def kill9_logger(directory: Path, run_s: float = 4.0) -> tuple[int, int, int]:
    """(pairs lost among those older than 1 s, pairs older than 1 s, pairs recovered)."""
    from device.rig import config
    from device.logtools import recover, summarise

    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False}, plan={"mode": "free_run", "rate_hz": 20.0})
    proc, url = start_logger(cfg, directory, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    history: list[tuple[int, int]] = []  # (monotonic ns, pairs handed to the recorder)
    try:
        with connect_when_up(url, proc) as ws:
            client = Client(ws)
            client.wait_rig_open()
            log = Path(client.call("start_session")["result"]["log"])
            end = time.monotonic() + run_s
            while time.monotonic() < end:
                acq = client.call("status")["result"].get("acquisition", {})
                history.append((time.monotonic_ns(), int(acq.get("engine_recorded", 0))))
                time.sleep(0.1)
            killed_at = time.monotonic_ns()
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    older = max((count for t, count in history if t <= killed_at - 1_000_000_000), default=0)
    recovered = directory / "recovered.mcap"
    recover(log, recovered)
    kept = summarise(recovered).complete_pairs
    return max(0, older - kept), older, kept


def run() -> list[dict]:
    with tempfile.TemporaryDirectory() as d:
        lost, older, kept = kill9_logger(Path(d))
    return [
        {"name": "logger_kill9_pairs_lost_older_than_1s", "value": float(lost), "unit": "pairs", "command": CMD},
        {"name": "logger_kill9_pairs_older_than_1s", "value": float(older), "unit": "pairs", "command": CMD},
        {"name": "logger_kill9_pairs_recovered", "value": float(kept), "unit": "pairs", "command": CMD},
    ]
