"""Rig configuration (TOML): which device is real and which a twin, and the session's settings.

Every device section has a `backend`: `sim` (its twin, started by
`device/sim_rig.py`), the real link (`serial`, `aravis`, `hid`, `can`, `i2c`,
`libusb`), or `none` for a part this rig does not have. Every field is checked
against SCHEMA; a wrong field gets one error naming the file, the section, the
field and what was expected.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple

from protocol.errors import UserError


class ConfigError(UserError, ValueError):
    """An invalid rig configuration; the message names the file and the field."""


class Field(NamedTuple):
    types: type | tuple
    default: Any  # None: required
    check: Callable[[Any], bool] | None
    what: str  # what a valid value is, for the error message


_NUM = (int, float)
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def _choice(*values: str) -> Field:
    return Field(str, values[0], lambda v: v in values, " or ".join(repr(v) for v in values))


def _relay_names(names: dict) -> bool:
    return (all(isinstance(k, str) and _NAME.match(k) for k in names)
            and all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 8 for v in names.values())
            and len(set(names.values())) == len(names))


def _usb_devices(devices: list) -> bool:
    def ok(d):
        return (isinstance(d, dict) and set(d) <= {"name", "vid", "pid", "serial"}
                and isinstance(d.get("name"), str) and _NAME.match(d["name"])
                and all(isinstance(d.get(k), int) and 0 <= d[k] <= 0xFFFF for k in ("vid", "pid"))
                and isinstance(d.get("serial", ""), str))
    return all(ok(d) for d in devices) and len({d["name"] for d in devices}) == len(devices)


def _camera_head() -> dict[str, Field]:
    return {
        "serial": Field(str, "", None, "the camera's serial number (aravis)"),
        "address": Field(str, "", None, "the camera's IP address (aravis)"),
        "device_id": Field(str, "", None, "the Aravis device id (aravis)"),
    }


SCHEMA: dict[str, dict[str, Any]] = {
    "rig": {
        "name": Field(str, "rig", None, "a name"),
        "calibration": Field(str, "", None, "a calibration JSON path, relative to this file (real cameras)"),
    },
    "cameras": {
        "backend": _choice("sim", "aravis"),
        "exposure_s": Field(_NUM, 0.0003, lambda v: 1e-6 <= v <= 1.0, "seconds in 1e-6 .. 1"),
        "gain": Field(_NUM, 1.0, lambda v: 1.0 <= v <= 16.0, "a gain in 1 .. 16"),
        "frame_timeout_s": Field(_NUM, 10.0, lambda v: v > 0, "seconds > 0"),
        "pixel_format": Field(str, "", None, "a GenICam pixel format such as 'RGB8' or 'BayerRG8' (empty: keep)"),
        "left": _camera_head(),
        "right": _camera_head(),
    },
    "trigger": {
        "backend": _choice("sim", "serial"),
        "port": Field(str, "", None, "a serial device path"),
        "pulse_us": Field(int, 100, lambda v: 1 <= v <= 100_000, "microseconds in 1 .. 100000"),
        "strobe_delay_us": Field(int, 0, lambda v: v >= 0, "microseconds >= 0"),
        "strobe_width_us": Field(int, 1500, lambda v: 1 <= v <= 100_000, "microseconds in 1 .. 100000"),
    },
    "turntable": {
        "backend": _choice("sim", "serial", "none"),
        "port": Field(str, "", None, "a serial device path"),
        "steps_per_degree": Field(_NUM, 80.0, lambda v: v > 0, "a number > 0"),
        "settle_tolerance_deg": Field(_NUM, 0.05, lambda v: v > 0, "degrees > 0"),
        "move_timeout_s": Field(_NUM, 30.0, lambda v: v > 0, "seconds > 0"),
        "max_rate_deg_s": Field(_NUM, 90.0, lambda v: v > 0, "degrees per second > 0 (twin)"),
        "accel_deg_s2": Field(_NUM, 180.0, lambda v: v > 0, "degrees per second squared > 0 (twin)"),
    },
    "relay": {
        "backend": _choice("sim", "hid", "none"),
        "serial": Field(str, "", None, "the board serial inside its feature report (hid)"),
        "path": Field(str, "", None, "a hidraw path (hid)"),
        "channels": Field(int, 4, lambda v: v in (1, 2, 4, 8), "1, 2, 4 or 8 (twin)"),
        "names": Field(dict, {"projector_top": 1, "projector_side": 2, "led_supply": 3, "strobe_power": 4},
                       _relay_names, "a table of relay names (lower_case) to distinct channels 1 .. 8"),
    },
    "odometry": {
        "backend": _choice("none", "sim", "can"),
        "interface": Field(str, "socketcan", None, "a python-can interface name"),
        "channel": Field(str, "can0", None, "a CAN channel"),
        "bitrate": Field(int, 250_000, lambda v: v > 0, "bits per second > 0"),
        "speed_m_s": Field(_NUM, 1.5, lambda v: 0 <= v <= 10, "metres per second in 0 .. 10 (twin)"),
    },
    "light_sensor": {
        "backend": _choice("sim", "i2c", "none"),
        "bus": Field(int, 1, lambda v: v >= 0, "an I2C bus number"),
        "address": Field(int, 0x10, lambda v: 0x03 <= v <= 0x77, "a 7-bit I2C address"),
    },
    "usb": {
        "backend": _choice("sim", "libusb", "none"),
        "devices": Field(list, [], _usb_devices,
                         "a list of {name, vid, pid, serial} tables with distinct lower_case names"),
    },
    "recorder": {
        "max_file_mb": Field(_NUM, 0.0, lambda v: v >= 0, "megabytes per file before rotating (0: no limit)"),
        "max_file_s": Field(_NUM, 0.0, lambda v: v >= 0, "seconds per file before rotating (0: no limit)"),
        "disk_reserve_mb": Field(_NUM, 500.0, lambda v: v >= 0, "megabytes kept free: recording stops cleanly before"),
        "queue_mb": Field(_NUM, 256.0, lambda v: 8 <= v <= 16384, "megabytes of frames buffered for the disk, 8 .. 16384"),
    },
    "plan": {
        "mode": _choice("turntable", "free_run", "distance", "single"),
        # turntable: step and shoot
        "views": Field(int, 8, lambda v: 1 <= v <= 360, "an integer in 1 .. 360"),
        "step_deg": Field(_NUM, 45.0, lambda v: 0 < v <= 360, "degrees in (0, 360]"),
        "start_deg": Field(_NUM, 0.0, None, "degrees"),
        "projection": _choice("off", "on", "both"),  # random-dot projectors per view (paper 004)
        # free_run: pairs at a rate; distance: one pair every spacing_m of travel (odometry)
        "rate_hz": Field(_NUM, 14.0, lambda v: 0 < v <= 200, "pairs per second in (0, 200]"),
        "spacing_m": Field(_NUM, 0.2, lambda v: 0 < v <= 100, "metres in (0, 100]"),
        "pairs": Field(int, 0, lambda v: v >= 0, "a number of pairs (0: until stopped or duration_s)"),
        "duration_s": Field(_NUM, 0.0, lambda v: v >= 0, "seconds (0: until stopped or pairs)"),
    },
    "light": {
        "dimming": Field(list, [1.0, 1.0], lambda v: 1 <= len(v) <= 8 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1 for x in v),
            "a list of 1 .. 8 LED levels in 0 .. 1, one per PWM channel"),
        "projector_relays": Field(list, ["projector_top", "projector_side"],
                                  lambda v: all(isinstance(x, str) for x in v), "a list of relay names"),
        "auto_exposure": Field(bool, False, None, "true or false"),
    },
    "sim": {
        "seed": Field(int, 0, lambda v: v >= 0, "an integer >= 0"),
        "width": Field(int, 1280, lambda v: 64 <= v <= 8192 and v % 2 == 0, "an even number of pixels in 64 .. 8192"),
        "height": Field(int, 1024, lambda v: 64 <= v <= 8192 and v % 2 == 0, "an even number of pixels in 64 .. 8192"),
        "n_leaves": Field(int, 8, lambda v: 1 <= v <= 16, "an integer in 1 .. 16"),
        "record_pixel_truth": Field(bool, True, None, "true or false"),
        "ambient_lux": Field(_NUM, 500.0, lambda v: 0 <= v <= 150_000, "lux in 0 .. 150000 (sun or room light)"),
        "scene": _choice("turntable", "field", "canopy", "seedling"),
        "wind_m_s": Field(_NUM, 0.0, lambda v: 0 <= v <= 20, "metres per second in 0 .. 20 (field scene)"),
        "n_plants": Field(int, 12, lambda v: 1 <= v <= 200, "an integer in 1 .. 200 (field scene)"),
        "canopy_lai": Field(_NUM, 0.0, lambda v: v == 0 or 0.05 <= v <= 8, "0 (drawn from the seed) or 0.05 .. 8 (canopy scene)"),
        "canopy_spikes": Field(bool, False, None, "true or false (canopy scene: ears on the tillers)"),
        "sun_elevation_deg": Field(_NUM, 50.0, lambda v: 5 <= v <= 90, "degrees in 5 .. 90 (canopy scene)"),
        "sun_azimuth_deg": Field(_NUM, 30.0, lambda v: -360 <= v <= 360, "degrees in -360 .. 360 (canopy scene)"),
        "sun_lux": Field(_NUM, 85_000.0, lambda v: 0 <= v <= 150_000, "lux of direct sun in 0 .. 150000, 0: overcast (canopy scene)"),
        "leaf_shape": _choice("any", "mosaic", "semi_mosaic", "round"),  # seedling scene: paper 003's classes
    },
}

# The real backends that need an address of some kind, and which field gives it.
_NEEDS = {
    ("trigger", "serial"): ("port",),
    ("turntable", "serial"): ("port",),
    ("relay", "hid"): ("serial", "path"),
}


@dataclass
class RigConfig:
    sections: dict[str, dict[str, Any]]
    source: str
    text: str  # the TOML as written, recorded in the log's metadata

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.sections[section]

    def uses_sim(self) -> bool:
        return any(s.get("backend") == "sim" for s in self.sections.values())

    def calibration_path(self) -> Path | None:
        rel = self.sections["rig"]["calibration"]
        return (Path(self.source).parent / rel) if rel else None

    def with_values(self, **changes: dict[str, Any]) -> "RigConfig":
        """A validated copy with fields changed, e.g. with_values(sim={"seed": 3})."""
        sections = {name: {**fields, **changes.get(name, {})} for name, fields in self.sections.items()}
        return parse(to_toml(sections), self.source)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def to_toml(sections: dict[str, dict[str, Any]]) -> str:
    out = []
    for name, fields in sections.items():
        out.append(f"[{name}]")
        out += [f"{k} = {_toml_value(v)}" for k, v in fields.items()]
        out.append("")
    return "\n".join(out)


def _validate(spec: dict, given: Any, where: str, source: str) -> dict:
    if not isinstance(given, dict):
        raise ConfigError(f"{source}: '{where}' must be a [{where}] table")
    bad = sorted(set(given) - set(spec))
    if bad:
        raise ConfigError(f"{source}: [{where}] has unknown field '{bad[0]}' (known: {', '.join(spec)})")
    out = {}
    for key, f in spec.items():
        if isinstance(f, dict):
            out[key] = _validate(f, given.get(key, {}), f"{where}.{key}", source)
            continue
        value = given.get(key, f.default)
        if value is None:
            raise ConfigError(f"{source}: [{where}] {key} is required ({f.what})")
        ok_type = isinstance(value, f.types) and not (isinstance(value, bool) and f.types is not bool)
        if not ok_type or (f.check is not None and not f.check(value)):
            raise ConfigError(f"{source}: [{where}] {key} must be {f.what}, got {value!r}")
        out[key] = float(value) if f.types is _NUM else value
    return out


def parse(text: str, source: str = "config") -> RigConfig:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML ({e})") from None
    unknown = sorted(set(raw) - set(SCHEMA))
    if unknown:
        raise ConfigError(f"{source}: unknown section [{unknown[0]}] (known: {', '.join(SCHEMA)})")
    sections = {name: _validate(spec, raw.get(name, {}), name, source) for name, spec in SCHEMA.items()}
    for (section, backend), fields in _NEEDS.items():
        s = sections[section]
        if s["backend"] == backend and not any(s[f] for f in fields):
            raise ConfigError(f"{source}: [{section}] backend '{backend}' needs {' or '.join(fields)}")
    if sections["cameras"]["backend"] == "aravis":
        for side in ("left", "right"):
            if not any(sections["cameras"][side].values()):
                raise ConfigError(f"{source}: [cameras.{side}] backend 'aravis' needs serial, address or device_id")
    light, relay = sections["light"], sections["relay"]
    if relay["backend"] != "none":
        unknown = [r for r in light["projector_relays"] if r not in relay["names"]]
        if unknown:
            raise ConfigError(f"{source}: [light] projector_relays: no relay named '{unknown[0]}' in [relay] names")
    plan = sections["plan"]
    if plan["mode"] == "distance" and sections["odometry"]["backend"] == "none":
        raise ConfigError(f"{source}: [plan] mode 'distance' needs odometry ([odometry] backend is 'none')")
    if plan["mode"] == "turntable" and sections["turntable"]["backend"] == "none":
        raise ConfigError(f"{source}: [plan] mode 'turntable' needs a turntable ([turntable] backend is 'none')")
    if relay["backend"] != "none":
        too_high = [n for n, ch in relay["names"].items() if relay["backend"] == "sim" and ch > relay["channels"]]
        if too_high:
            raise ConfigError(f"{source}: [relay] names: '{too_high[0]}' is on channel "
                              f"{relay['names'][too_high[0]]} but the board has {relay['channels']}")
    return RigConfig(sections, source, text)


def load(path: str | Path) -> RigConfig:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start} is {e.object[e.start]:#04x})") from None
    return parse(text, str(path))


BUILTIN = Path(__file__).parent / "configs"


def builtin(name: str) -> Path:
    return BUILTIN / f"{name}.toml"
