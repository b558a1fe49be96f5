"""Rig configuration (TOML): which device is real and which a twin, and the session's settings.

Every field is checked against the table below; a wrong field gets one error
naming the file, the section, the field and what was expected.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.errors import UserError


class ConfigError(UserError, ValueError):
    """An invalid rig configuration; the message names the file and the field."""


def _positive(x) -> bool:
    return x > 0


def _non_negative(x) -> bool:
    return x >= 0


# section -> field -> (types, default (None = required), check, what)
_NUM = (int, float)
SCHEMA: dict[str, dict[str, tuple]] = {
    "rig": {
        "name": (str, "rig", None, "a name"),
    },
    "cameras": {
        "backend": (str, "sim", lambda v: v in ("sim",), "'sim' (Aravis arrives with the drivers issue)"),
        "exposure_s": (_NUM, 0.0003, lambda v: 1e-6 <= v <= 1.0, "seconds in 1e-6 .. 1"),
        "gain": (_NUM, 1.0, lambda v: 1.0 <= v <= 16.0, "a gain in 1 .. 16"),
        "frame_timeout_s": (_NUM, 10.0, _positive, "seconds > 0"),
    },
    "trigger": {
        "backend": (str, "sim", lambda v: v in ("sim", "serial"), "'sim' or 'serial'"),
        "port": (str, "", None, "a serial device path"),
        "pulse_us": (int, 100, lambda v: 1 <= v <= 100_000, "microseconds in 1 .. 100000"),
        "strobe_delay_us": (int, 0, _non_negative, "microseconds >= 0"),
        "strobe_width_us": (int, 1500, lambda v: 1 <= v <= 100_000, "microseconds in 1 .. 100000"),
    },
    "turntable": {
        "backend": (str, "sim", lambda v: v in ("sim", "serial"), "'sim' or 'serial'"),
        "port": (str, "", None, "a serial device path"),
        "steps_per_degree": (_NUM, 80.0, _positive, "a number > 0"),
        "settle_tolerance_deg": (_NUM, 0.05, _positive, "degrees > 0"),
        "move_timeout_s": (_NUM, 30.0, _positive, "seconds > 0"),
        "max_rate_deg_s": (_NUM, 90.0, _positive, "degrees per second > 0 (twin)"),
        "accel_deg_s2": (_NUM, 180.0, _positive, "degrees per second squared > 0 (twin)"),
    },
    "plan": {
        "views": (int, 8, lambda v: 1 <= v <= 360, "an integer in 1 .. 360"),
        "step_deg": (_NUM, 45.0, lambda v: 0 < v <= 360, "degrees in (0, 360]"),
        "start_deg": (_NUM, 0.0, None, "degrees"),
    },
    "sim": {
        "seed": (int, 0, _non_negative, "an integer >= 0"),
        "width": (int, 1280, lambda v: 64 <= v <= 8192 and v % 2 == 0, "an even number of pixels in 64 .. 8192"),
        "height": (int, 1024, lambda v: 64 <= v <= 8192 and v % 2 == 0, "an even number of pixels in 64 .. 8192"),
        "n_leaves": (int, 8, lambda v: 1 <= v <= 16, "an integer in 1 .. 16"),
        "record_pixel_truth": (bool, True, None, "true or false"),
    },
}


@dataclass
class RigConfig:
    sections: dict[str, dict[str, Any]]
    source: str
    text: str  # the TOML as written, recorded in the log's metadata

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.sections[section]

    def with_values(self, **changes: dict[str, Any]) -> "RigConfig":
        """A validated copy with fields changed, e.g. with_values(sim={"seed": 3})."""
        sections = {name: {**fields, **changes.get(name, {})} for name, fields in self.sections.items()}
        text = "".join(f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in fields.items()) + "\n"
                       for name, fields in sections.items())
        return parse(text, f"{self.source} (with {changes})")

    def uses_sim(self) -> bool:
        return any(self.sections[s]["backend"] == "sim" for s in ("cameras", "trigger", "turntable"))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)


def parse(text: str, source: str = "config") -> RigConfig:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML ({e})") from None
    unknown = sorted(set(raw) - set(SCHEMA))
    if unknown:
        raise ConfigError(f"{source}: unknown section [{unknown[0]}] (known: {', '.join(SCHEMA)})")
    sections: dict[str, dict[str, Any]] = {}
    for name, fields in SCHEMA.items():
        given = raw.get(name, {})
        if not isinstance(given, dict):
            raise ConfigError(f"{source}: '{name}' must be a [{name}] section")
        bad = sorted(set(given) - set(fields))
        if bad:
            raise ConfigError(f"{source}: [{name}] has unknown field '{bad[0]}' (known: {', '.join(fields)})")
        out = {}
        for field, (types, default, check, what) in fields.items():
            value = given.get(field, default)
            if value is None:
                raise ConfigError(f"{source}: [{name}] {field} is required ({what})")
            ok_type = isinstance(value, types) and not (isinstance(value, bool) and types is not bool)
            if not ok_type or (check is not None and not check(value)):
                raise ConfigError(f"{source}: [{name}] {field} must be {what}, got {value!r}")
            out[field] = float(value) if types is _NUM else value
        sections[name] = out
    for dev in ("trigger", "turntable"):
        if sections[dev]["backend"] == "serial" and not sections[dev]["port"]:
            raise ConfigError(f"{source}: [{dev}] backend 'serial' needs a port")
    return RigConfig(sections, source, text)


def load(path: str | Path) -> RigConfig:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    return parse(text, str(path))


BUILTIN = Path(__file__).parent / "configs"


def builtin(name: str) -> Path:
    return BUILTIN / f"{name}.toml"
