"""The logger's side of the console: pause and resume, gain, auto-exposure, faults by device, progress.

A real sim rig behind the real endpoint, driven by a real WebSocket client; the log is read back.
"""

import json
import math
import time

import pytest
from mcap.reader import make_reader
from websockets.sync.client import connect

from device.logger.control_server import ControlServer
from device.logger import LoggerService
from protocol import topics
from tests.logger_process import Client, wait_for
from tests.test_logger import sim_config


@pytest.fixture(scope="module")
def logger(tmp_path_factory):
    """One rig for the module (each test runs its own session on it)."""
    service = LoggerService(sim_config(rate_hz=10.0), tmp_path_factory.mktemp("rig") / "logs")
    service.open_rig()
    server = ControlServer(service, "127.0.0.1", 0, health_period_s=0.2).start()
    yield service, server
    server.stop()
    service.close()


def messages(path, topic):
    with open(path, "rb") as f:
        return [(m.log_time, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


@pytest.mark.parametrize("mode, plan", [("free_run", {"rate_hz": 10.0}),
                                        ("turntable", {"views": 6, "step_deg": 60.0, "start_deg": 30.0,
                                                       "projection": "on"}),
                                        ("distance", {"spacing_m": 0.15}),
                                        ("single", {"pairs": 100000})])
def test_a_paused_session_stops_triggering_keeps_its_log_and_resumes_its_plan(logger, mode, plan):
    service, server = logger
    with connect(server.url) as ws:
        c = Client(ws)
        c.wait_rig_open()
        log = c.call("start_session", mode=mode, **plan)["result"]["log"]
        wait_for(lambda: service.engine.pairer.counters["pairs"] >= 2, what="first pairs")
        paused = c.call("pause_session", note="wind gust")
        assert paused["ok"] and paused["result"]["paused"], paused
        assert c.call("pause_session")["error"] == "pause_session: the session is paused already"
        assert c.call("status")["result"]["session"]["state"] == "paused"
        at_pause = service.engine.pairer.counters["pairs"]
        time.sleep(1.0)  # at 10 Hz, ten pairs would come if triggering went on
        assert service.engine.pairer.counters["pairs"] == at_pause
        assert c.call("resume_session")["ok"]
        assert c.call("resume_session")["error"] == "resume_session: the session is not paused"
        if mode != "turntable":
            wait_for(lambda: service.engine.pairer.counters["pairs"] >= at_pause + 5, what="pairs after resume")
            result = c.call("stop_session")["result"]
        else:
            wait_for(lambda: service.session is None, 60, "the scan to finish")
            result = service.last_session
    assert result["state"] == "finished"
    states = messages(log, topics.SESSION)
    assert [s["state"] for _, s in states] == ["paused", "resumed"]
    assert states[0][1]["note"] == "wind gust" and states[1][1]["paused_s"] >= 1.0
    pairs = [(t, p) for t, p in messages(log, topics.PAIR) if not p["dropped"]]
    t_pause, t_resume = states[0][0], states[1][0]
    assert not [p for t, p in pairs if t_pause < t < t_resume]  # nothing triggered while paused
    if mode == "turntable":  # every view once, in order, at its angle: the plan went on where it was
        assert [p["view"] for _, p in pairs] == list(range(6))
        assert [math.degrees(p["turntable_angle_rad"]) for _, p in pairs] == pytest.approx(
            [30.0 + 60.0 * i for i in range(6)], abs=0.06)
        assert all(p["projection"] is True for _, p in pairs)


def test_gain_and_auto_exposure_are_set_live_and_exposure_is_refused_while_the_loop_has_it(logger):
    service, server = logger
    with connect(server.url) as ws:
        c = Client(ws)
        c.wait_rig_open()
        assert c.call("set_gain", gain=2.0)["error"] == "set_gain: no session is running"
        c.call("start_session", mode="free_run", rate_hz=10.0)
        light = c.call("set_gain", gain=2.5)["result"]
        assert light["gain"] == 2.5 and not light["auto_exposure"]
        assert all(cam._head.gain == 2.5 for cam in service.rig.cameras.values())
        assert c.call("set_auto_exposure", on=True)["result"]["auto_exposure"]
        refused = c.call("set_exposure", seconds=0.0002)
        assert refused["error"] == "set_exposure: the auto-exposure loop sets the exposure: turn it off first"
        assert "turn it off first" in c.call("set_gain", gain=1.0)["error"]
        wait_for(lambda: service.engine.exposure_loop is not None and service.engine.exposure_loop.decisions >= 2,
                 what="auto-exposure decisions")
        assert not c.call("set_auto_exposure", on=False)["result"]["auto_exposure"]
        assert c.call("set_exposure", seconds=0.0002)["result"]["exposure_s"] == 0.0002
        health = c.call("status")["result"]
        assert health["cameras"]["left"]["exposure_s"] == 0.0002
        assert 0.0 <= health["cameras"]["left"]["saturated_share"] <= 1.0
        assert health["session"]["pairs_done"] > 0 and health["session"]["log_bytes"] > 0
        assert c.call("calibration")["result"]["calibration"]["image_size"] == [160, 128]
        log = c.call("stop_session")["result"]["log"]
    assert messages(log, topics.exposure_topic("left"))  # the loop's decisions are in the log


def test_an_unplugged_camera_shows_in_health_with_its_fault_and_recovers(logger):
    service, server = logger
    with connect(server.url) as ws:
        c = Client(ws)
        c.wait_rig_open()
        c.call("start_session", mode="free_run", rate_hz=10.0)
        wait_for(lambda: service.engine.pairer.counters["pairs"] >= 2, what="first pairs")
        service.rig.sim.world.unplug_camera("right")
        wait_for(lambda: not c.call("status")["result"]["devices"]["camera_right"]["connected"], what="camera down")
        fault = c.call("status")["result"]["devices"]["camera_right"]["last_fault"]
        assert "unplugged" in fault["reason"] and not fault["recovered"]
        service.rig.sim.world.replug_camera("right")
        wait_for(lambda: (c.call("status")["result"]["devices"]["camera_right"]["last_fault"] or {}).get("recovered"),
                 what="camera reconnected")
        assert c.call("status")["result"]["devices"]["camera_right"]["connected"]
        c.call("stop_session")


def test_a_pair_budget_survives_a_pause(logger):
    service, server = logger
    with connect(server.url) as ws:
        c = Client(ws)
        c.wait_rig_open()
        log = c.call("start_session", mode="free_run", rate_hz=10.0, pairs=20)["result"]["log"]
        wait_for(lambda: service.engine.pairer.counters["pairs"] >= 4, what="first pairs")
        assert c.call("pause_session")["result"]["paused"]
        assert 4 <= service.engine.pairer.counters["pairs"] < 20
        assert c.call("resume_session")["ok"]
        wait_for(lambda: service.session is None, 30, "the session to end")
    result = service.last_session
    assert result["state"] == "finished" and result["pairs"] + result["drops"] == 20
    assert len(messages(log, topics.PAIR)) == 20
