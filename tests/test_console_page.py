"""The console page's script on its own: what it shows for a given health, in Node with a stand-in DOM
(tests/console_dom.js); the full page in a browser is tests/test_console_browser.py."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

NODE = shutil.which("node") or shutil.which("nodejs")
PAGE = Path(__file__).parents[1] / "host" / "console" / "static" / "console.js"
HARNESS = Path(__file__).with_name("console_dom.js")

if NODE is None:
    pytest.skip("the page script tests need Node.js (apt-get install nodejs)", allow_module_level=True)


def page_after(messages: list[dict], ids: list[str]) -> dict:
    proc = subprocess.run([NODE, str(HARNESS), str(PAGE), json.dumps(messages), json.dumps(ids)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def health(**fields) -> dict:
    return {"type": "health", "points": {}, "health": {"rig": "sim", "rig_open": True, "rig_error": None,
                                                       "session": None, "last_session": None, **fields}}


def test_a_session_the_full_disk_stopped_is_shown_with_its_reason_and_the_pairs_kept():
    ended = {"state": "stopped", "reason": "recording stopped: disk nearly full: 490 MB free on /data, reserve 500 MB",
             "pairs": 15, "drops": 0, "log": "/data/logs/rig-20250101-120000.mcap"}
    shown = page_after([health(last_session=ended)], ["session-state", "session-pairs", "session-log"])
    assert shown["session-state"]["textContent"] == f"last session stopped: {ended['reason']}"
    assert "down" in shown["session-state"]["className"]
    assert shown["session-pairs"]["textContent"] == "15 pairs, 0 drops in the log"
    assert shown["session-log"]["textContent"] == ended["log"]


def test_a_finished_session_leaves_the_badge_at_no_session():
    ended = {"state": "finished", "pairs": 40, "drops": 0, "log": "/data/logs/a.mcap"}
    shown = page_after([health(last_session=ended)], ["session-state"])
    assert shown["session-state"]["textContent"] == "no session"


@pytest.mark.parametrize("fields, why", [
    ({}, "no session is running"),
    ({"rig_open": False, "rig_error": "trigger controller: no such port /dev/ttyACM0"},
     "the rig is not open (trigger controller: no such port /dev/ttyACM0)"),
])
def test_without_previews_the_page_says_why_instead_of_broken_images(fields, why):
    shown = page_after([health(**fields)], ["preview-left", "no-preview-left", "preview-right", "no-preview-right"])
    for cam in ("left", "right"):
        assert shown[f"preview-{cam}"]["hidden"]  # no empty image (a broken-image icon in a browser)
        assert not shown[f"no-preview-{cam}"]["hidden"] and why in shown[f"no-preview-{cam}"]["textContent"]


def test_a_preview_replaces_the_note():
    preview = {"type": "preview", "camera": "left", "sequence": 3, "width": 320, "height": 256, "jpeg": "AAAA"}
    shown = page_after([health(), preview, health()], ["preview-left", "no-preview-left", "no-preview-right"])
    assert not shown["preview-left"]["hidden"] and shown["no-preview-left"]["hidden"]
    assert not shown["no-preview-right"]["hidden"]  # the right camera has sent none yet
