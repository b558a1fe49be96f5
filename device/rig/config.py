"""Rig configuration (TOML): which device is real and which a twin, and the session's settings.

Every device section is a part of the registry (`device/rig/parts/`) and has a
`backend`: `sim` (its twin, started by `device/rig/sim_rig.py`), a real link
(`serial`, `aravis`, `hid`, `can`, `i2c`, `libusb`, ...), or `none` for a part
this rig does not have. Every field is checked against SCHEMA; a wrong field
gets one error naming the file, the section, the field and what was expected.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.errors import UserError

from . import parts
from .fields import NUM as _NUM
from .fields import Field
from .fields import choice as _choice


class ConfigError(UserError, ValueError):
    """An invalid rig configuration; the message names the file and the field."""


# The sections that are not parts of the rig (the parts come from the registry, device/rig/parts/).
_OTHER_SECTIONS: dict[str, dict[str, Any]] = {
    "rig": {
        "name": Field(str, "rig", None, "a name"),
        "calibration": Field(str, "", None, "a calibration JSON path, relative to this file (real cameras)"),
    },
    "recorder": {
        "max_file_mb": Field(_NUM, 0.0, lambda v: v >= 0, "megabytes per file before rotating (0: no limit)"),
        "max_file_s": Field(_NUM, 0.0, lambda v: v >= 0, "seconds per file before rotating (0: no limit)"),
        "disk_reserve_mb": Field(_NUM, 500.0, lambda v: v >= 0, "megabytes kept free: recording stops cleanly before"),
        "queue_mb": Field(_NUM, 1024.0, lambda v: 8 <= v <= 16384, "megabytes of frames buffered for the disk, 8 .. 16384"),
        "compression": _choice("none", "auto", "zstd", "lz4"),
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
        "look": _choice("main", "second"),  # every scene: hil_sim/looks.py's second appearance
    },
}


def _schema() -> dict[str, dict[str, Any]]:
    """[rig], then every registered part's section, then the session's sections."""
    part_sections = parts.schema()
    clash = sorted(set(part_sections) & set(_OTHER_SECTIONS))
    if clash:
        raise parts.PartError(f"part [{clash[0]}]: a configuration section of that name exists already; "
                              "give the part another name")
    return {"rig": _OTHER_SECTIONS["rig"], **part_sections, **{k: v for k, v in _OTHER_SECTIONS.items() if k != "rig"}}


SCHEMA = _schema()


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
    for part in parts.parts():
        name = sections[part.name]["backend"]
        check = parts.backend(part.name, name).check if name != parts.NONE else None
        wrong = check(sections[part.name]) if check else None
        if wrong:
            raise ConfigError(f"{source}: {wrong}")
        for other, want in (parts.backend(part.name, name).requires if name != parts.NONE else {}).items():
            if sections[other]["backend"] != want:
                raise ConfigError(f"{source}: [{part.name}] backend '{name}' needs [{other}] backend '{want}', "
                                  f"not '{sections[other]['backend']}'")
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
    return RigConfig(sections, source, text)


def load(path: str | Path) -> RigConfig:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start} is {e.object[e.start]:#04x})") from None
    return parse(text, str(path))


BUILTIN = Path(__file__).parents[1] / "configs"


def builtin(name: str) -> Path:
    return BUILTIN / f"{name}.toml"
