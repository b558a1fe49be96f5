"""The headless logger end to end: a real sim rig, the real endpoint, a real WebSocket client."""

import errno
import io
import json
import os
import subprocess
import sys
import time

import pytest
from websockets.sync.client import connect

from device.rig import config
from device.logger.control_server import ControlServer, EndpointConfigError
from device.logger import LoggerService


def sim_config(**plan):
    return config.load(config.builtin("sim")).with_values(
        sim={"width": 160, "height": 128, "record_pixel_truth": False}, plan={"mode": "free_run", **plan})


@pytest.fixture
def logger(tmp_path):
    service = LoggerService(sim_config(rate_hz=10.0), tmp_path / "logs")
    service.open_rig()
    server = ControlServer(service, "127.0.0.1", 0, health_period_s=0.2).start()
    yield service, server
    server.stop()
    service.close()


def call(ws, cmd, **args):
    call.n = getattr(call, "n", 0) + 1
    ws.send(json.dumps({"id": call.n, "cmd": cmd, "args": args}))
    while True:
        msg = json.loads(ws.recv(timeout=30))
        if msg.get("id") == call.n:
            return msg


def test_a_session_from_start_to_stop_over_the_endpoint(logger):
    service, server = logger
    with connect(server.url) as ws:
        assert call(ws, "hello")["result"]["rig"] == "sim-turntable"
        started = call(ws, "start_session", mode="free_run", rate_hz=10.0)
        assert started["ok"], started
        assert call(ws, "start_session")["error"].startswith("start_session: a session is already running")
        assert call(ws, "subscribe", health=True, preview=True)["ok"]
        kinds, previews = set(), set()
        deadline = time.monotonic() + 20
        while not {"health"} <= kinds or previews != {"left", "right"}:
            assert time.monotonic() < deadline, (kinds, previews)
            msg = json.loads(ws.recv(timeout=10))
            kinds.add(msg.get("type"))
            if msg.get("type") == "preview":
                previews.add(msg["camera"])
                assert msg["width"] == 320 and msg["jpeg"]
            if msg.get("type") == "health":
                health = msg
        assert health["rig_open"] and health["disk_free_bytes"] > 0
        assert health["devices"]["trigger"]["connected"] and "acquisition" in health
        deadline = time.monotonic() + 10
        while service.health()["light_lux"] is None:  # read off-thread, the first time on request
            assert time.monotonic() < deadline
            time.sleep(0.1)
        assert service.health()["light_lux"] == pytest.approx(500, rel=0.05)  # the sim's room light
        changed = call(ws, "set_strobe", delay_us=0, width_us=1200)
        assert changed["ok"] and changed["result"]["strobe_width_us"] == 1200
        refused = call(ws, "set_strobe", delay_us=5000, width_us=100)  # cannot enclose a 0.3 ms exposure
        assert not refused["ok"] and "set_strobe" in refused["error"]
        assert call(ws, "mark_event", note="plot 12 start")["ok"]
        stopped = call(ws, "stop_session")
        assert stopped["ok"] and stopped["result"]["state"] == "finished" and stopped["result"]["pairs"] > 0
    log = stopped["result"]["log"]
    info = subprocess.run([sys.executable, "-m", "host.cli", "info", log], capture_output=True, text=True)
    assert info.returncode == 0 and "/rig/mark" in info.stdout and "complete" in info.stdout


def test_malformed_and_refused_commands_get_a_reason(logger):
    _, server = logger
    with connect(server.url) as ws:
        ws.send("{not json")
        assert "malformed request" in json.loads(ws.recv(timeout=10))["error"]
        ws.send(json.dumps({"id": 1, "cmd": "format_disk"}))
        assert "unknown command 'format_disk'" in json.loads(ws.recv(timeout=10))["error"]
        assert call(ws, "stop_session")["error"] == "stop_session: no session is running"
        assert "seconds must be a number" in call(ws, "set_exposure", seconds=-1)["error"]
        ws.send("[" * 30_000 + "]" * 30_000)  # the connection lives on, with a reason
        assert json.loads(ws.recv(timeout=10))["error"] == "malformed request: nested too deeply"
        assert call(ws, "status")["ok"]


def test_ipv6_loopback_is_loopback_and_needs_no_token(tmp_path):
    """`--bind [::1]:PORT` serves on ::1 without a token, like 127.0.0.1."""
    import signal
    import socket

    from tests.logger_process import Client, connect_when_up

    with socket.socket(socket.AF_INET6) as s:
        s.bind(("::1", 0))
        port = s.getsockname()[1]
    (tmp_path / "rig.toml").write_text(sim_config().text)
    proc = subprocess.Popen([sys.executable, "-m", "host.cli", "logger", "--config", str(tmp_path / "rig.toml"),
                             "--bind", f"[::1]:{port}", "--log-dir", str(tmp_path / "logs")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={k: v for k, v in os.environ.items() if k != "PHENORIG_TOKEN"})
    try:
        with connect_when_up(f"ws://[::1]:{port}/", proc) as ws:
            assert Client(ws).call("hello")["ok"]
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and f"ws://[::1]:{port}/" in out, out


def test_a_token_is_required_off_loopback_and_checked(tmp_path):
    service = LoggerService(sim_config(), tmp_path)
    with pytest.raises(EndpointConfigError, match="needs a token"):
        ControlServer(service, "0.0.0.0", 0)
    server = ControlServer(service, "127.0.0.1", 0, token="s3cret").start()
    try:
        with pytest.raises(Exception, match="401"):
            connect(server.url + "?token=wrong").recv(timeout=5)
        with connect(server.url + "?token=s3cret") as ws:
            assert call(ws, "status")["ok"]
        with connect(server.url, additional_headers={"Authorization": "Bearer s3cret"}) as ws:
            assert call(ws, "status")["ok"]
    finally:
        server.stop()
        service.close()


def test_the_logger_service_stops_cleanly_on_sigterm_mid_session(tmp_path):
    import signal

    from tests.logger_process import Client, connect_when_up, start_logger

    proc, url = start_logger(sim_config(rate_hz=10.0), tmp_path, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        with connect_when_up(url, proc) as ws:
            client = Client(ws)
            client.wait_rig_open()
            log = client.call("start_session")["result"]["log"]
            time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "stopped cleanly" in out
    info = subprocess.run([sys.executable, "-m", "host.cli", "info", log], capture_output=True, text=True)
    assert info.returncode == 0 and "complete" in info.stdout, info.stdout


def test_kill9_of_the_logger_mid_session_loses_no_pair_older_than_a_second(tmp_path):
    from tests.bench.bench_logger import kill9_logger

    lost, older, kept = kill9_logger(tmp_path)
    assert older >= 20  # the session ran: pairs were handed over more than a second before the kill
    assert lost == 0 and kept >= older


@pytest.mark.parametrize("bind, message", [("7400", "--bind must be HOST:PORT"),
                                           ("0.0.0.0:7400", "needs a token")])
def test_logger_refuses_a_bad_or_open_endpoint_in_one_line(tmp_path, bind, message):
    (tmp_path / "rig.toml").write_text(sim_config().text)
    proc = subprocess.run([sys.executable, "-m", "host.cli", "logger", "--config", str(tmp_path / "rig.toml"),
                           "--bind", bind, "--log-dir", str(tmp_path / "logs")], capture_output=True, text=True,
                          timeout=60, env={k: v for k, v in __import__("os").environ.items() if k != "PHENORIG_TOKEN"})
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


class _FullDisk(io.FileIO):
    """A log file on a disk that fills up after `room` bytes: writes then fail with ENOSPC."""

    room = 2_000_000  # a few chunks of the small sim frames fit

    def write(self, data):
        if self.tell() + len(data) > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.name)
        return super().write(data)


def test_a_full_disk_ends_the_session_with_a_fault_and_the_pairs_the_log_holds(tmp_path, monkeypatch, caplog):
    from device import logtools
    from device.acquisition import recorder

    monkeypatch.setattr(recorder, "open", lambda path, mode: io.BufferedWriter(_FullDisk(path, mode)), raising=False)
    service = LoggerService(sim_config(rate_hz=10.0), tmp_path / "logs")
    service.open_rig()
    server = ControlServer(service, "127.0.0.1", 0, health_period_s=0.2).start()
    events = []
    try:
        with connect(server.url) as ws:
            assert call(ws, "subscribe", health=True)["ok"]
            log = call(ws, "start_session", mode="free_run", rate_hz=10.0)["result"]["log"]
            deadline = time.monotonic() + 30
            while not any(e.get("event") == "session" and e.get("state") not in ("started", None) for e in events):
                assert time.monotonic() < deadline, events
                msg = json.loads(ws.recv(timeout=10))
                if msg.get("type") == "event":
                    events.append(msg)
            health = call(ws, "status")["result"]
            refused = call(ws, "stop_session")
    finally:
        server.stop()
        service.close()
    ended = [e for e in events if e["event"] == "session"][-1]
    assert ended["state"] == "stopped" and "No space left on device" in ended["reason"], ended
    faults = [e for e in events if e["event"] == "fault" and e["device"] == "recorder"]
    assert len(faults) == 1 and not faults[0]["recovered"] and "No space left" in faults[0]["reason"]
    assert health["session"] is None and health["last_session"]["state"] == "stopped"
    assert "No space left" in health["last_session"]["reason"]
    assert any(f["device"] == "recorder" for f in health["faults"])
    assert not refused["ok"] and "No space left" in refused["error"]  # why there is no session to stop
    # the pairs reported are those the (truncated) log holds, not the triggers fired meanwhile
    assert ended["pairs"] == logtools.summarise(log).complete_pairs > 0
    assert not [r for r in caplog.records if r.exc_info], "no traceback for a full disk"
