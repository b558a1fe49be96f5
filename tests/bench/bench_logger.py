"""Kill -9 of the headless logger during a session: `phenorig recover` keeps every pair older than 1 s.

A real `phenorig logger` process on the simulated rig runs a free-run session
(20 pairs/s, small frames); the status endpoint says how many pairs the
engine had handed to the recorder at each moment; after SIGKILL the log is
recovered and every pair handed over more than a second before the kill must
be in it.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CMD = ".venv/bin/python -m tests.bench --only bench_logger"


def kill9_logger(directory: Path, run_s: float = 4.0) -> tuple[int, int, int]:
    """(pairs lost among those older than 1 s, pairs older than 1 s, pairs recovered)."""
    from websockets.sync.client import connect

    from device import config
    from device.logtools import recover, summarise

    cfg = config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False}, plan={"mode": "free_run", "rate_hz": 20.0})
    (directory / "rig.toml").write_text(cfg.text)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "host.cli", "logger", "--config", str(directory / "rig.toml"),
                             "--bind", f"127.0.0.1:{port}", "--log-dir", str(directory / "logs")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    history: list[tuple[int, int]] = []  # (monotonic ns, pairs handed to the recorder)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                ws = connect(f"ws://127.0.0.1:{port}/", open_timeout=2)
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("the logger did not come up")
                time.sleep(0.2)
        with ws:
            n = 0

            def call(cmd, **args):
                nonlocal n
                n += 1
                ws.send(json.dumps({"id": n, "cmd": cmd, "args": args}))
                while True:
                    msg = json.loads(ws.recv(timeout=30))
                    if msg.get("id") == n:
                        return msg

            while not call("status")["result"]["rig_open"]:
                time.sleep(0.2)
            log = Path(call("start_session")["result"]["log"])
            end = time.monotonic() + run_s
            while time.monotonic() < end:
                acq = call("status")["result"].get("acquisition", {})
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
