"""A screenshot of the console's live 3D view in rerun's web viewer, on the simulated rig.

    .venv/bin/python -m tests.console_screenshot [--out docs]

Starts a real `phenorig logger` on the sim rig (640x512) and a real `phenorig console` with its
live view (no display here, so rerun's web viewer on ports 9090/9876), starts a turntable scan
from the page in headless chromium, then photographs the viewer's layout with the pairs,
disparity, cloud and plots (OUT/console-3d.png). Not part of
the test suite (the web viewer takes ~30 s to load in software rendering); the page's own
screenshot, docs/console.png, is written by tests/test_console_browser.py.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

from tests.logger_process import start_logger
from tests.test_console_browser import CHROMIUM, CHROMIUM_ARGS, free_port
from tests.test_logger import sim_config

VIEWER_ARGS = CHROMIUM_ARGS + ["--enable-unsafe-swiftshader", "--use-angle=swiftshader"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs", help="folder for the pictures (default docs)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="phenorig-shots-"))
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.setdefault("XDG_CONFIG_HOME", str(work / "xdg"))
    env.setdefault("XDG_DATA_HOME", str(work / "xdg"))
    cfg = sim_config().with_values(sim={"width": 640, "height": 512, "record_pixel_truth": False},
                                   plan={"mode": "turntable", "views": 24, "step_deg": 15.0})
    logger, rig_url = start_logger(cfg, work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    port = free_port()
    console = subprocess.Popen([sys.executable, "-m", "host.cli", "console", "--rig", rig_url[5:].strip("/"),
                                "--bind", f"127.0.0.1:{port}"], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError("the console did not come up") from None
                time.sleep(0.3)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=VIEWER_ARGS, headless=True)
            page = browser.new_page(viewport={"width": 1366, "height": 2000})
            page.set_default_timeout(60_000)
            expect.set_options(timeout=60_000)
            page.goto(f"http://127.0.0.1:{port}/")
            expect(page.locator("#link")).to_have_text("rig connected")
            page.select_option("#mode", "turntable")
            page.fill("#views", "24")
            page.fill("#step_deg", "15")
            page.click("#start")
            expect(page.locator("#session-state")).to_have_text("session running")
            viewer_url = page.get_attribute("#viewer-link", "href")
            page.wait_for_function("state.health && state.health.session && state.health.session.pairs_done >= 4")
            viewer = browser.new_page(viewport={"width": 1400, "height": 900})
            viewer.goto(viewer_url)
            viewer.wait_for_selector("canvas", timeout=180_000)
            time.sleep(20)  # pairs stream in; the viewer settles
            viewer.screenshot(path=str(out / "console-3d.png"), timeout=180_000)
            page.bring_to_front()
            if page.locator("#stop").is_enabled():  # the scan may have finished meanwhile
                page.click("#stop")
            expect(page.locator("#session-state")).to_have_text("no session")
            browser.close()
    finally:
        console.terminate()
        logger.terminate()
        console.wait(20)
        logger.wait(30)
    print(f"wrote {out / 'console-3d.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
