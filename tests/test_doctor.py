"""`phenorig doctor`: one row per configured device, non-zero exit naming each that fails."""

import subprocess
import sys

from device.rig import config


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


def test_sections_without_a_backend_line_are_said_to_be_simulated(tmp_path):
    text = small_sim_config(tmp_path).read_text()
    for section in ("cameras", "trigger"):  # a rig file that forgot its backend lines
        head = text.index(f"[{section}]\n")
        line = text.index('backend = "sim"\n', head)
        text = text[:line] + text[line + len('backend = "sim"\n'):]
    (tmp_path / "forgot.toml").write_text(text)
    proc = doctor(tmp_path / "forgot.toml")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    note = proc.stdout.splitlines()[0]
    assert note.startswith("note: ") and "no backend line in [cameras], [trigger]: the simulator" in note
    assert "note:" not in doctor(small_sim_config(tmp_path)).stdout  # every backend written: nothing to say
