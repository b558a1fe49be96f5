"""The console's server without a browser: its own WebSocket and page, tokens, origins, the rig
link's relay, the plots' history and the live rerun stream fed from a real sim rig."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time

import aiohttp
import pytest
from rerun.chunk import RrdReader

from device.logger.control_server import ControlServer
from device.logger import LoggerService
from host.console import parse_host_port
from host.console.history import History, health_points
from host.console.server import COOKIE, Console
from tests.test_logger import sim_config


@pytest.fixture
def rig(tmp_path):
    cfg = sim_config(rate_hz=5.0).with_values(sim={"width": 320, "height": 256, "record_pixel_truth": False})
    service = LoggerService(cfg, tmp_path / "logs")
    service.open_rig()
    server = ControlServer(service, "127.0.0.1", 0, health_period_s=0.3).start()
    yield service, server
    server.stop()
    service.close()


async def serving(console: Console):
    runner = aiohttp.web.AppRunner(console.app())
    await runner.setup()
    site = aiohttp.web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    port = site._server.sockets[0].getsockname()[1]
    return runner, f"http://127.0.0.1:{port}"


async def until(predicate, timeout_s=20.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


class Page:
    """What a browser does over the console's WebSocket."""

    def __init__(self, ws):
        self.ws, self.n, self.seen = ws, 0, []

    async def call(self, cmd, **args):
        self.n += 1
        await self.ws.send_str(json.dumps({"id": self.n, "cmd": cmd, "args": args}))
        while True:
            msg = await self.ws.receive_json(timeout=45)
            self.seen.append(msg)
            if msg.get("type") == "reply" and msg.get("id") == self.n:
                return msg

    async def wait_for(self, predicate, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while True:
            msg = await self.ws.receive_json(timeout=max(0.1, deadline - time.monotonic()))
            self.seen.append(msg)
            if predicate(msg):
                return msg


def test_commands_relay_to_the_rig_and_the_live_stream_is_written(rig, tmp_path):
    from host.console.livefeed import LiveFeed
    from host.live import LiveRecording

    service, server = rig
    live = LiveFeed(LiveRecording.to_file(tmp_path / "live.rrd"))

    async def scenario():
        console = Console(server.url, None, live=live)
        runner, url = await serving(console)
        try:
            async with aiohttp.ClientSession() as http:
                async with http.ws_connect(url + "/ws") as ws:
                    page = Page(ws)
                    snap = await ws.receive_json(timeout=10)
                    assert snap["type"] == "snapshot"
                    await page.wait_for(lambda m: m.get("type") == "health" and m["health"]["rig_open"])
                    # refused here, never sent: the console validates with the rig's own protocol
                    bad = await page.call("set_exposure", seconds=7)
                    assert not bad["ok"] and "seconds must be a number in 1e-06 .. 1" in bad["error"]
                    started = await page.call("start_session", mode="free_run", rate_hz=5.0)
                    assert started["ok"], started
                    await until(lambda: live.logged >= 3, 30, "pairs in the live view")
                    applied = await page.call("set_exposure", seconds=0.0002)
                    assert applied["ok"] and service.engine.light.exposure_s == 0.0002
                    await page.call("mark_event", note="row 3")
                    await page.wait_for(lambda m: m.get("type") == "health" and
                                        m["health"]["cameras"]["left"]["exposure_s"] == 0.0002)
                    stopped = await page.call("stop_session")
                    assert stopped["ok"] and stopped["result"]["state"] == "finished"
                    assert any(m.get("type") == "preview" for m in page.seen)
                    assert any(m.get("type") == "command" and m["entry"]["cmd"] == "mark_event" for m in page.seen)
                async with http.get(url + "/state.json") as r:
                    state = await r.json()
                assert [c["cmd"] for c in state["commands"]] == ["set_exposure", "start_session", "set_exposure",
                                                                  "mark_event", "stop_session"]
                assert state["commands"][0]["ok"] is False and state["has_calibration"]
                assert len(state["history"]["exposure_us_left"]) >= 2
        finally:
            await runner.cleanup()

    asyncio.run(scenario())
    names = {}
    for chunk in RrdReader(str(tmp_path / "live.rrd")).stream().collect().stream():
        names.setdefault(chunk.entity_path, 0)
        names[chunk.entity_path] += chunk.num_rows
    for e in ("/live/left", "/live/right", "/live/disparity", "/world/cloud", "/plots/exposure_us/left",
              "/plots/saturated_pct/left", "/plots/pair_rate_hz", "/log/events"):
        assert names.get(e), (e, sorted(names))
    assert names["/world/cloud"] >= 3


def test_the_link_reports_a_lost_rig_fails_requests_with_the_reason_and_reconnects(rig):
    service, server = rig
    host, port = server.host, server.port

    async def scenario():
        console = Console(server.url, None)
        states = []
        console.link.on_state = lambda s: states.append(s)
        runner, url = await serving(console)
        try:
            await until(lambda: console.health is not None, 20, "first health")
            await asyncio.to_thread(server.stop)  # the sync server's close handshake needs the loop running
            await until(lambda: not console.link.state["connected"], 20, "the link to notice")
            reply = await console.command(json.dumps({"id": 1, "cmd": "status"}))
            assert not reply["ok"] and reply["error"].startswith("status: not sent: the rig is not connected")
            assert any(v is None for _, v in console.history.series["exposure_us_left"])  # a gap in the plots
            restarted = ControlServer(service, host, port, health_period_s=0.3).start()
            try:
                await until(lambda: console.link.state["connected"], 30, "the link to come back")
                n = len(console.history.series["pair_rate_hz"])
                await until(lambda: len(console.history.series["pair_rate_hz"]) > n + 1, 10, "health again")
            finally:
                await asyncio.to_thread(restarted.stop)
        finally:
            await runner.cleanup()
        return states

    states = asyncio.run(scenario())
    flags = [s["connected"] for s in states]
    lost = flags.index(False)
    assert flags[0] and states[lost]["error"] and states[lost]["attempts"] >= 1
    assert True in flags[lost:]  # and back


def test_a_wrong_rig_token_is_said_plainly(tmp_path):
    service = LoggerService(sim_config(), tmp_path)
    server = ControlServer(service, "127.0.0.1", 0, token="right").start()

    async def scenario():
        console = Console(server.url, "wrong")
        console.link.start()
        try:
            await until(lambda: console.link.state["attempts"] >= 1, 10, "a refused attempt")
            return console.link.state
        finally:
            await console.link.close()

    try:
        state = asyncio.run(scenario())
    finally:
        server.stop()
        service.close()
    assert not state["connected"] and "refused the console's token" in state["error"]


def test_off_loopback_the_page_wants_its_token_once_then_a_cookie():
    async def scenario():
        console = Console("ws://127.0.0.1:9/", None, page_token="t0ken")
        runner, url = await serving(console)
        try:
            async with aiohttp.ClientSession() as http:
                async with http.get(url + "/") as r:
                    assert r.status == 401 and "?token=" in await r.text()
                async with http.get(url + "/?token=nope", allow_redirects=False) as r:
                    assert r.status == 401
                async with http.get(url + "/state.json") as r:
                    assert r.status == 401
                with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                    async with http.ws_connect(url + "/ws"):
                        pass
                assert e.value.status == 401
            async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:  # IP host
                async with http.get(url + "/?token=t0ken", allow_redirects=False) as r:
                    assert r.status == 302 and r.headers["Location"] == "/"
                    assert COOKIE in r.cookies and r.cookies[COOKIE]["httponly"]
                async with http.get(url + "/") as r:
                    assert r.status == 200 and "phenorig" in await r.text()
                async with http.ws_connect(url + "/ws") as ws:
                    assert (await ws.receive_json(timeout=5))["type"] == "snapshot"
        finally:
            await runner.cleanup()

    asyncio.run(scenario())


def test_another_site_cannot_drive_the_rig_through_the_page():
    async def scenario():
        console = Console("ws://127.0.0.1:9/", None)
        runner, url = await serving(console)
        try:
            async with aiohttp.ClientSession() as http:
                with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                    async with http.ws_connect(url + "/ws", origin="http://evil.example"):
                        pass
                assert e.value.status == 403
                async with http.ws_connect(url + "/ws", origin=url) as ws:  # the page's own origin
                    assert (await ws.receive_json(timeout=5))["type"] == "snapshot"
        finally:
            await runner.cleanup()

    asyncio.run(scenario())


def test_a_name_that_resolves_to_loopback_cannot_reach_the_page():
    """DNS rebinding: a site whose name points at 127.0.0.1 sends its own name as Host (and Origin)."""
    async def scenario():
        console = Console("ws://127.0.0.1:9/", None)
        runner, url = await serving(console)
        port = url.rsplit(":", 1)[1]
        try:
            async with aiohttp.ClientSession() as http:
                for path in ("/", "/state.json"):
                    async with http.get(url + path, headers={"Host": f"evil.example:{port}"}) as r:
                        assert r.status == 403 and "open it as http://127.0.0.1" in await r.text()
                with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                    async with http.ws_connect(url + "/ws", headers={"Host": f"evil.example:{port}"},
                                               origin=f"http://evil.example:{port}"):
                        pass
                assert e.value.status == 403
                async with http.get(url + "/state.json", headers={"Host": f"localhost:{port}"}) as r:
                    assert r.status == 200
        finally:
            await runner.cleanup()

    asyncio.run(scenario())


def test_the_logger_endpoint_refuses_browsers(tmp_path):
    """A page on any site could open ws://127.0.0.1:7400 (WebSockets ignore the same-origin policy)."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    service = LoggerService(sim_config(), tmp_path)
    server = ControlServer(service, "127.0.0.1", 0).start()
    try:
        with pytest.raises(InvalidStatus) as e:
            connect(server.url, origin="http://evil.example", open_timeout=10)
        assert e.value.response.status_code == 403
        with connect(server.url, open_timeout=10) as ws:  # the console's link sends no Origin
            ws.send(json.dumps({"id": 1, "cmd": "hello"}))
            assert json.loads(ws.recv(timeout=10))["ok"]
    finally:
        server.stop()
        service.close()


def test_a_console_port_in_use_is_one_line():
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "host.cli", "console", "--no-viewer", "--rig", "127.0.0.1:9",
                               "--bind", f"127.0.0.1:{port}"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and f"cannot serve the console on 127.0.0.1:{port}" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, message", [
    (["--bind", "0.0.0.0:7480"], "serving the console on 0.0.0.0 needs a token"),
    (["--rig", "rig.local:port"], "--rig must be HOST[:PORT]"),
])
def test_the_console_refuses_to_start_in_one_line(argv, message):
    env = {k: v for k, v in os.environ.items() if k != "PHENORIG_TOKEN"}
    proc = subprocess.run([sys.executable, "-m", "host.cli", "console", "--no-viewer", *argv],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_rig_addresses():
    assert parse_host_port("rig.local", 7400, "--rig") == ("rig.local", 7400)
    assert parse_host_port("10.0.0.5:7500", 7400, "--rig") == ("10.0.0.5", 7500)
    assert parse_host_port("[::1]:7401", 7400, "--rig") == ("::1", 7401)


def test_history_keeps_the_window_and_marks_gaps():
    h = History(window_s=60)
    h.add({"a": 1.0}, t=0)
    h.add({"a": 2.0}, t=30)
    h.gap(t=40)
    h.add({"a": 3.0}, t=95)
    assert h.snapshot()["a"] == [[40, None], [95, 3.0]]
    pts = health_points({"cameras": {"left": {"exposure_s": 0.0003, "gain": 2.0, "saturated_share": 0.031}},
                         "acquisition": {"pair_rate_hz": 9.87654, "drops": 2, "light": {"strobe_width_us": 1500}},
                         "recorder": {"queue_depth": 4}, "disk_free_bytes": 5e9, "temperatures_c": {"cpu": 51.0}})
    assert pts["exposure_us_left"] == 300.0 and pts["saturated_pct_left"] == 3.1 and pts["gain_left"] == 2.0
    assert pts["exposure_us_right"] is None and pts["queue_depth"] == 4 and pts["disk_free_gb"] == 5.0
    assert pts["pair_rate_hz"] == 9.877 and pts["temperature_max_c"] == 51.0


def test_a_deeply_nested_request_from_the_page_is_refused_with_a_reason():
    console = Console("ws://127.0.0.1:9/", None)  # the request never reaches the rig
    reply = asyncio.run(console.command("[" * 30_000 + "]" * 30_000))
    assert reply["ok"] is False and reply["error"] == "malformed request: nested too deeply"
