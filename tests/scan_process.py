"""A real `phenorig scan` process stopped by SIGTERM while it records (the scan's signal-handling tests)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path


def sigterm_once_written(config_text: str, out: Path, min_bytes: int,
                         timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """`phenorig scan` of ``config_text`` (written beside ``out`` as rig.toml) into ``out``, sent SIGTERM once
    ``out`` holds more than ``min_bytes`` (pairs are being written): its exit code, stdout and stderr.

    AssertionError if the scan ends, or ``timeout_s`` passes, before that; a scan that outlives the test is
    killed."""
    out = Path(out)
    config = out.parent / "rig.toml"
    config.write_text(config_text)
    args = [sys.executable, "-m", "host.cli", "scan", "--config", str(config), "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        while not (out.exists() and out.stat().st_size > min_bytes):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(args, proc.returncode, stdout, stderr)
