"""The operator console end to end in a real headless browser (Debian's chromium through Playwright).

The rig is the simulated one behind the real logger endpoint (in this process, so the test can
pull a camera's cable in the twin); the console is a real `phenorig console` process; the page
is driven as an operator would: buttons, fields, what the page says. Every wait is a condition
with a timeout.

PHENORIG_CONSOLE_SCREENSHOT=docs/console.png writes the README's screenshot on the way.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]

if not Path(CHROMIUM).exists():
    pytest.skip(f"browser tests need Debian's chromium at {CHROMIUM} (apt-get install chromium)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="browser tests need playwright for Python")

from device.logger.control_server import ControlServer  # noqa: E402
from device.logger import LoggerService, read_temperatures  # noqa: E402
from tests.logger_process import free_port, wait_for  # noqa: E402
from tests.test_logger import sim_config  # noqa: E402

pytestmark = pytest.mark.slow  # a browser, a rig and a console: about 35 s together

TIMEOUT_MS = 20_000


class Rig:
    """The in-process sim logger; `drop()` / `back()` take its endpoint off the network and back."""

    def __init__(self, log_dir: Path):
        cfg = sim_config(rate_hz=5.0).with_values(sim={"width": 320, "height": 256, "record_pixel_truth": False})
        self.service = LoggerService(cfg, log_dir)
        self.service.open_rig()
        self.port = free_port()
        self.server = ControlServer(self.service, "127.0.0.1", self.port, health_period_s=0.5).start()

    def drop(self) -> None:
        self.server.stop()

    def back(self) -> None:
        self.server = ControlServer(self.service, "127.0.0.1", self.port, health_period_s=0.5).start()

    def close(self) -> None:
        self.server.stop()
        self.service.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = Rig(tmp_path_factory.mktemp("rig") / "logs")
    yield r
    r.close()


@pytest.fixture(scope="module")
def console(rig, tmp_path_factory):
    port = free_port()
    out = tmp_path_factory.mktemp("console") / "console.out"
    with open(out, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "host.cli", "console", "--rig", f"127.0.0.1:{rig.port}",
                                 "--bind", f"127.0.0.1:{port}", "--no-viewer"], stdout=f, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    try:
        wait_for(lambda: _up(port) or proc.poll() is not None, 30, "the console to listen")
        assert proc.poll() is None, out.read_text()
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:  # never leave a console behind on its port
            proc.kill()
            proc.wait(5)


def _up(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return True
    except OSError:
        return False


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture
def page(browser, console, request):
    context = browser.new_context(viewport={"width": 1366, "height": 900})
    p = context.new_page()
    p.set_default_timeout(TIMEOUT_MS)
    p.goto(console)
    yield p
    context.close()
    # A test that failed mid-session must not leave it running for the next one (Start would stay disabled).
    rig = request.getfixturevalue("rig")
    if rig.service.session is not None:
        rig.service.command("stop_session", {})


def expect(locator):
    return sync_api.expect(locator)


def feedback_after(page, button_id: str) -> str:
    page.click(f"#{button_id}")
    fb = page.locator("#feedback")
    expect(fb).not_to_have_text(re.compile(r"sent…$"), timeout=TIMEOUT_MS)
    expect(fb).to_have_class(re.compile(r"ok|refused"))
    return fb.inner_text()


def test_a_session_from_the_page_previews_exposure_fault_pause_and_a_complete_log(page, rig):
    expect(page.locator("#link")).to_have_text("rig connected")
    expect(page.locator("#rig-name")).to_have_text("sim-turntable")
    # start a free-run session at 5 Hz
    page.select_option("#mode", "free_run")
    page.fill("#rate_hz", "5")
    assert "start_session: done" in feedback_after(page, "start")
    expect(page.locator("#session-state")).to_have_text("session running")
    # previews update: the left preview's sequence moves on
    page.wait_for_function("Number(document.getElementById('preview-left').dataset.sequence) > 0")
    first = int(page.get_attribute("#preview-left", "data-sequence"))
    page.wait_for_function(f"Number(document.getElementById('preview-left').dataset.sequence) > {first + 2}")
    assert page.evaluate("document.getElementById('preview-left').naturalWidth") == 320
    # the session's log file and size, the disk's time left at the write rate, what the rig says of heat
    expect(page.locator("#session-log")).to_have_text(rig.service.session["log"])
    expect(page.locator("#session-size")).to_have_text(re.compile(r"^\d+(\.\d)? (kB|MB|GB)$"))
    expect(page.locator("#disk-left")).to_have_text(re.compile(r"\d+ (s|min|h).* at [\d.]+ (B|kB|MB)/s$"))
    temps = read_temperatures()  # none in a container: the page says so rather than showing a made-up figure
    expect(page.locator("#temperatures")).to_have_text(re.compile(r"°C") if temps else re.compile("^none reported$"))
    expect(page.locator("#light-lux")).to_have_text(re.compile(r"^[\d.]+ lx$"))
    # change the exposure and see the rig apply it (the cameras, then the page from the rig's health)
    page.fill("#exposure-us", "250")
    assert "set_exposure: done (250 µs)" in feedback_after(page, "set-exposure")
    assert rig.service.engine.light.exposure_s == pytest.approx(250e-6)
    assert all(c.exposure_s == pytest.approx(250e-6) for c in rig.service.rig.cameras.values())
    expect(page.locator("#exposure-left")).to_have_text("250 µs")
    # a setting the rig refuses: its reason is on the page
    page.fill("#strobe-delay", "5000")
    page.fill("#strobe-width", "100")
    text = feedback_after(page, "set-strobe")
    assert text.startswith("refused: set_strobe:") and "does not enclose the exposure" in text
    # exposure handed to the auto-exposure loop: the manual fields lock, the rig refuses a manual value
    assert "set_auto_exposure: done" in feedback_after(page, "auto-exposure")
    assert rig.service.engine.exposure_loop is not None
    expect(page.locator("#set-exposure")).to_be_disabled()
    refused = page.evaluate("send('set_exposure', {seconds: 0.0002})")
    assert not refused["ok"] and "the auto-exposure loop sets the exposure" in refused["error"]
    assert "set_auto_exposure: done" in feedback_after(page, "auto-exposure")
    assert rig.service.engine.exposure_loop is None
    expect(page.locator("#set-exposure")).to_be_enabled()
    text = feedback_after(page, "shoot")  # a single shot cannot cut into a free run: the rig says why
    assert text.startswith("refused: shoot_once:") and "while free-running" in text
    # projectors and LED dimming, applied by the rig's relay board and LED driver
    assert "set_projectors: done" in feedback_after(page, "projectors")
    assert rig.service.engine.light.projectors_on is True
    page.evaluate("el => { el.value = 40; el.dispatchEvent(new Event('input')); }", page.query_selector("#dimming"))
    expect(page.locator("#dimming-out")).to_have_text("40 %")
    assert "set_dimming: done" in feedback_after(page, "set-dimming")
    assert rig.service.engine.light.dimming == [pytest.approx(0.4)] * 2  # the sim rig has two LED channels
    # a device fault in the twin shows by its device, and its recovery
    rig.service.rig.sim.world.unplug_camera("right")
    row = page.locator('#devices tr[data-device="camera_right"]')
    expect(row).to_have_class(re.compile(r"\bdown\b"))
    expect(row.locator("td.fault")).to_contain_text("unplugged")
    expect(page.locator("#command-log")).to_contain_text("fault: camera right")
    rig.service.rig.sim.world.replug_camera("right")
    expect(row).to_have_class(re.compile(r"\bup\b"), timeout=40_000)
    expect(row.locator("td.fault")).to_contain_text("recovered")
    # pause and resume, a note for the log
    assert "pause_session: done" in feedback_after(page, "pause")
    expect(page.locator("#session-state")).to_have_text("session paused")
    assert rig.service.engine.paused.is_set()
    shot = re.search(r"shoot_once: done \(trigger (\d+)\)", feedback_after(page, "shoot"))  # a shot while paused
    assert shot, page.locator("#feedback").inner_text()
    assert "resume_session: done" in feedback_after(page, "resume")
    expect(page.locator("#session-state")).to_have_text("session running")
    page.fill("#mark-note", "plot 12, after the gust")
    assert "mark_event: done" in feedback_after(page, "mark")
    expect(page.locator("#command-log")).to_contain_text("mark: plot 12, after the gust")
    shot = os.environ.get("PHENORIG_CONSOLE_SCREENSHOT")
    if shot:
        page.wait_for_function("document.querySelectorAll('#devices tbody tr').length > 3")
        time.sleep(4)  # a few more health points in the plots, for the picture only
        page.set_viewport_size({"width": 1366, "height": 2000})
        page.evaluate("window.scrollTo(0, 0)")
        page.screenshot(path=shot)
        page.set_viewport_size({"width": 1366, "height": 900})
    log = rig.service.session["log"]
    text = feedback_after(page, "stop")
    assert re.search(r"stop_session: done \(finished, \d+ pairs", text), text
    expect(page.locator("#session-state")).to_have_text("no session")
    # the log is complete and holds what the operator did
    info = subprocess.run([sys.executable, "-m", "host.cli", "info", log], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "complete" in info.stdout, info.stdout
    for topic in ("/rig/mark", "/rig/session", "/rig/fault", "/rig/light"):
        assert topic in info.stdout, topic


def test_the_page_says_when_the_rig_drops_off_and_catches_up_when_it_returns(page, rig):
    expect(page.locator("#link")).to_have_text("rig connected")
    page.select_option("#mode", "free_run")
    assert "start_session: done" in feedback_after(page, "start")
    # the page has seen the session running (a health report from before the engine started has no count yet)
    page.wait_for_function("state.health && state.health.session && state.health.session.pairs_done != null")
    engine = rig.service.engine
    rig.drop()
    try:
        expect(page.locator("#link")).to_contain_text("rig unreachable", timeout=30_000)
        expect(page.locator("#link")).to_contain_text("retrying")
        reply = page.evaluate("send('status')")
        assert not reply["ok"] and "not sent: the rig is not connected" in reply["error"]
        at_drop = engine.pairer.counters["pairs"]  # the rig records on, with nobody watching
        wait_for(lambda: engine.pairer.counters["pairs"] > at_drop + 5, 30, "pairs while the console is away")
        seen = page.evaluate("state.health.session.pairs_done")
    finally:
        rig.back()
    expect(page.locator("#link")).to_have_text("rig connected", timeout=30_000)
    page.wait_for_function(f"state.health.session && state.health.session.pairs_done > {max(seen, at_drop + 5)}")
    text = feedback_after(page, "stop")  # caught up: the page drives the same session again
    pairs = int(re.search(r"stop_session: done \(finished, (\d+) pairs", text).group(1))
    assert pairs > at_drop + 5


def test_the_layout_fits_a_tablet_and_a_phone(browser, console):
    for width, height in ((768, 1024), (390, 844)):
        context = browser.new_context(viewport={"width": width, "height": height})
        p = context.new_page()
        p.goto(console)
        expect(p.locator("#link")).to_have_text("rig connected", timeout=TIMEOUT_MS)
        assert p.evaluate("document.documentElement.scrollWidth") <= width  # no sideways scrolling
        box = p.locator("#preview-left").bounding_box()
        assert box["width"] > 0.5 * width - 40  # the previews take the width they have
        for button in ("#start", "#stop", "#set-exposure"):
            b = p.locator(button).bounding_box()
            assert b["height"] >= 36 and b["x"] + b["width"] <= width  # big enough for a finger, on screen
        context.close()


def test_a_second_operator_sees_the_first_ones_commands(browser, console, page, rig):
    other = browser.new_context(viewport={"width": 1024, "height": 768}).new_page()
    other.goto(console)
    expect(other.locator("#link")).to_have_text("rig connected", timeout=TIMEOUT_MS)
    # a turntable plan from the page's fields: two views of 90 deg from 10 deg, projectors on
    page.select_option("#mode", "turntable")
    page.fill("#views", "2")
    page.fill("#step_deg", "90")
    page.fill("#start_deg", "10")
    page.select_option("#projection", "on")
    assert "start_session: done" in feedback_after(page, "start")
    expect(other.locator("#session-plan")).to_have_text("turntable, 2 views of 90 deg from 10 deg, projection on")
    expect(page.locator("#session-state")).to_have_text("no session", timeout=60_000)  # the plan ran to its end
    finished = rig.service.last_session
    assert finished["state"] == "finished" and finished["pairs"] == 2, finished
    assert finished["plan"]["start_deg"] == 10 and finished["plan"]["projection"] == "on"
    page.fill("#turntable-angle", "30")
    assert "turntable_move: done (30.00 deg)" in feedback_after(page, "turntable-move")
    expect(other.locator("#command-log")).to_contain_text("turntable_move angle_deg=30")
    page.fill("#turntable-step", "15")
    stepped = re.search(r"turntable_step: done \(([-\d.]+) deg\)", feedback_after(page, "turntable-forward"))
    assert stepped and float(stepped.group(1)) == pytest.approx(45.0, abs=0.06)  # 30 + 15, within settling
    # the sim's GRBL has homing off, as a GRBL out of the box: the rig's refusal reaches both operators
    assert "refused: turntable_home:" in feedback_after(page, "turntable-home")
    expect(other.locator("#command-log li.refused").first).to_contain_text("turntable_home — turntable_home:")
    # with homing switches ($22=1 on the twin's GRBL, as a rig that has them) the turntable homes to 0
    turntable = rig.service.rig.turntable
    turntable.command("$22=1")
    try:
        homed = re.search(r"turntable_home: done \(([-\d.]+) deg\)", feedback_after(page, "turntable-home"))
        assert homed and float(homed.group(1)) == pytest.approx(0.0, abs=0.06)
        assert turntable.status()[1] == pytest.approx(0.0, abs=0.06)
    finally:
        turntable.command("$22=0")
    other.context.close()
