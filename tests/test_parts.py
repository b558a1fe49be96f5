"""The part registry: the built-in parts, refusals, and a third-party part added through an entry point."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from device.rig import config, devices, parts
from tests.test_cli import assert_one_line_error
from tests.test_doctor import small_sim_config

ROOT = Path(__file__).resolve().parents[1]

FAKE_PART = '''
from device.rig.fields import Field
from device.rig.parts import Backend, Part


class Scale:
    def __init__(self, grams):
        self.grams = grams

    def close(self):
        pass


class ModbusRelay:
    unit = 3

    def close(self):
        pass


def _start_twin(sim, config):
    sim.scale_grams = config["scale"]["twin_grams"]


PART = Part("scale", "A bench scale.", describe=lambda device, dev: f"{dev.grams:.1f} g",
            fields={"twin_grams": Field((int, float), 12.5, None, "grams")},
            backends=(Backend("scale", "sim", lambda d, s, sim: Scale(sim.scale_grams), start_twin=_start_twin),
                      Backend("scale", "serial", lambda d, s, sim: Scale(0.0), lambda d, s: s["port"],
                              fields={"port": Field(str, "", None, "a serial device path")})))

PLAN = Part("plan", "A part named as a section of the configuration.", describe=str)

MODBUS = Backend("relay", "modbus", lambda d, s, sim: ModbusRelay(), lambda d, s: f"unit {s['unit']}",
                 fields={"unit": Field(int, 1, lambda v: 1 <= v <= 247, "a Modbus unit in 1 .. 247")},
                 describe=lambda device, dev: f"modbus unit {dev.unit} answers")
'''


def fake_distribution(tmp_path, entry_points: str) -> Path:
    """A package and its installed metadata (a dist-info with entry points) in a folder for sys.path."""
    site = tmp_path / "site"
    (site / "fake_parts-1.0.dist-info").mkdir(parents=True)
    (site / "fake_parts.py").write_text(FAKE_PART)
    (site / "fake_parts-1.0.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-parts\nVersion: 1.0\n")
    (site / "fake_parts-1.0.dist-info" / "entry_points.txt").write_text(f"[{parts.ENTRY_POINT_GROUP}]\n{entry_points}")
    return site


def doctor_with(site: Path, rig: Path):
    env = {**os.environ, "PYTHONPATH": f"{site}:{ROOT}"}
    return subprocess.run([sys.executable, "-m", "host.cli", "doctor", "--config", str(rig)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)


def test_the_builtin_parts_open_every_device_in_order():
    assert devices.all_devices() == ("camera_left", "camera_right", "trigger", "turntable", "relay", "odometry",
                                     "light_sensor", "usb")
    assert set(parts.backends("cameras")) >= {"sim", "aravis"}
    assert config.SCHEMA["odometry"]["backend"].what == "'none' or 'sim' or 'can'"  # the default first
    assert "none" not in config.SCHEMA["trigger"]["backend"].what  # a rig always has its trigger


def test_a_name_taken_twice_or_a_backend_without_its_part_is_refused():
    with pytest.raises(parts.PartError, match=r"part \[relay\] from test is already registered"):
        parts.register(parts.Part("relay", "again", describe=str), "test")
    with pytest.raises(parts.PartError, match=r"backend 'hid' of \[relay\] from test is already registered"):
        parts.register(parts.Backend("relay", "hid", open=lambda d, s, sim: None), "test")
    with pytest.raises(parts.PartError, match=r"backend 'x' from test: no part \[lasers\]"):
        parts.register(parts.Backend("lasers", "x", open=lambda d, s, sim: None), "test")


def test_a_part_and_a_backend_from_an_entry_point_are_configured_opened_and_checked(tmp_path):
    site = fake_distribution(tmp_path, "scale = fake_parts:PART\nrelay_modbus = fake_parts:MODBUS\n")
    rig = small_sim_config(tmp_path, relay={"backend": "sim"})
    text = rig.read_text().replace('[relay]\nbackend = "sim"', '[relay]\nbackend = "modbus"\nunit = 3')
    rig.write_text(text + '\n[scale]\nbackend = "sim"\ntwin_grams = 7.25\n')
    proc = doctor_with(site, rig)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = {r.split()[0]: r for r in proc.stdout.splitlines()[1:-1]}
    assert list(rows)[-1] == "scale"  # after the built-in parts
    assert rows["scale"].split()[1:4] == ["sim", "twin", "ok"] and rows["scale"].endswith("7.2 g")
    assert rows["relay"].split()[1:5] == ["modbus", "unit", "3", "ok"] and "modbus unit 3 answers" in rows["relay"]


def test_a_misconfigured_or_broken_entry_point_is_one_line(tmp_path):
    site = fake_distribution(tmp_path, "scale = fake_parts:PART\n")
    rig = small_sim_config(tmp_path)
    rig.write_text(rig.read_text() + '\n[scale]\nbackend = "serial"\nport = 4\n')
    assert_one_line_error(doctor_with(site, rig), "[scale] port must be a serial device path, got 4")
    broken = fake_distribution(tmp_path / "broken", "scale = fake_parts:NOPE\n")
    assert_one_line_error(doctor_with(broken, rig), "entry point phenorig.parts 'scale'", "fake_parts:NOPE")
    clash = fake_distribution(tmp_path / "clash", "plan = fake_parts:PLAN\n")
    assert_one_line_error(doctor_with(clash, rig), "part [plan]: a configuration section of that name exists")
