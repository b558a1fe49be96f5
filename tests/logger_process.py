"""A real `phenorig logger` process on the simulated rig, and a client for it (tests and benchmarks)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

from websockets.sync.client import connect


def free_port() -> int:
    """A loopback TCP port nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s=20.0, what="condition"):
    """Poll predicate until true; AssertionError naming what after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def start_logger(cfg, directory: Path, **popen) -> tuple[subprocess.Popen, str]:
    """Start `phenorig logger` with cfg on a free loopback port; (process, ws:// url)."""
    (directory / "rig.toml").write_text(cfg.text)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "host.cli", "logger", "--config", str(directory / "rig.toml"),
                             "--bind", f"127.0.0.1:{port}", "--log-dir", str(directory / "logs")], **popen)
    return proc, f"ws://127.0.0.1:{port}/"


class Client:
    """Requests with ids, replies matched by id (telemetry in between is skipped)."""

    def __init__(self, ws):
        self.ws, self.n = ws, 0

    def call(self, cmd: str, **args) -> dict:
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "cmd": cmd, "args": args}))
        while True:
            msg = json.loads(self.ws.recv(timeout=30))
            if msg.get("id") == self.n:
                return msg

    def wait_rig_open(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.call("status")["result"]["rig_open"]:
            if time.monotonic() > deadline:
                raise TimeoutError("the logger's rig did not open")
            time.sleep(0.2)


def connect_when_up(url: str, proc: subprocess.Popen, timeout_s: float = 30.0):
    """A WebSocket connection once the logger listens (use it in a with-block)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(url, open_timeout=2)
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"the logger at {url} did not come up") from None
            time.sleep(0.2)
