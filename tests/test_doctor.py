"""`phenorig doctor`: one row per configured device, non-zero exit naming each that fails."""

import subprocess
import sys

from device import config


def small_sim_config(tmp_path, **changes):
    cfg = config.load(config.builtin("sim")).with_values(sim={"width": 320, "height": 256}, **changes)
    path = tmp_path / "rig.toml"
    path.write_text(cfg.text)
    return path


def doctor(path):
    return subprocess.run([sys.executable, "-m", "host.cli", "doctor", "--config", str(path)],
                          capture_output=True, text=True, timeout=120)


def test_every_twin_answers(tmp_path):
    proc = doctor(small_sim_config(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = proc.stdout.splitlines()[1:-1]
    assert [r.split()[0] for r in rows] == ["camera_left", "camera_right", "trigger", "turntable", "relay",
                                          "odometry", "light_sensor", "usb"]
    assert all(r.split()[3] == "ok" for r in rows)
    assert "firmware 0.1.0" in proc.stdout and "GRBL Idle" in proc.stdout and "lx" in proc.stdout


def test_missing_devices_are_named(tmp_path):
    path = small_sim_config(tmp_path, relay={"backend": "hid", "serial": "NOPE1"},
                            light_sensor={"backend": "i2c", "bus": 97}, odometry={"backend": "none"})
    proc = doctor(path)
    assert proc.returncode == 1
    fails = {r.split()[0] for r in proc.stdout.splitlines() if " FAIL " in r}
    assert fails == {"relay", "light_sensor"}
    assert "2 of 7 devices failed: relay, light_sensor" in proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
