"""docs/configuration.md from the rig configuration's schema (device/rig/config.py SCHEMA).

    python -m tests.config_reference [--out docs/configuration.md]

Every field of every section with its type, its default and the values it accepts come from the
schema itself; what each field means comes from MEANINGS below, which must name every field (a test
checks both that and that the committed page is what this script makes).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from device.rig import config, parts

SECTIONS = {
    "rig": "The rig as a whole.",
    **{p.name: p.summary for p in parts.parts()},  # each part says what it is in its spec
    "recorder": "The MCAP recorder: file rotation, the disk reserve and the buffer between capture and disk.",
    "plan": "What a session does: its trigger mode and that mode's parameters.",
    "light": "Lights and projectors as a session starts them, and the auto-exposure loop.",
    "sim": "The simulated scene the twins and the simulated cameras render (used by every `sim` backend).",
}

MEANINGS = {
    "rig.name": "the rig's name, recorded in every log",
    "rig.calibration": "the stereo calibration JSON (`phenorig calibrate`) of real cameras; the simulator knows its own",
    "cameras.backend": "`sim`: the simulated cameras; `aravis`: GenICam cameras through Aravis; `uvc`: two webcams "
                       "through OpenCV (software trigger, pairs by arrival time, logged as not synchronised)",
    "cameras.exposure_s": "exposure time of both cameras, seconds",
    "cameras.gain": "analogue gain of both cameras",
    "cameras.frame_timeout_s": "how long a trigger waits for its frames before the pair is a drop",
    "cameras.pixel_format": "the cameras' pixel format; `BayerRG8` logs the raw mosaic (a third of the bytes)",
    "cameras.pair_tolerance_s": "two webcam frames further apart in arrival time than this are not a pair",
    "cameras.capture_size": "the frame size asked of the webcams, e.g. `[1280, 720]`",
    "cameras.left.device": "the left webcam: `/dev/videoN`, an index, or a video file or image sequence",
    "cameras.right.device": "the right webcam, likewise",
    "cameras.left.serial": "the left camera's serial number",
    "cameras.left.address": "the left camera's IP address",
    "cameras.left.device_id": "the left camera's Aravis device id",
    "cameras.right.serial": "the right camera's serial number",
    "cameras.right.address": "the right camera's IP address",
    "cameras.right.device_id": "the right camera's Aravis device id",
    "trigger.backend": "`sim`: the controller's twin; `serial`: the Pico on `port`; `software`: triggers on "
                       "the host, for `uvc` webcams (no strobe)",
    "trigger.port": "the controller's serial device, e.g. `/dev/serial/by-id/usb-phenorig_trigger-...`",
    "trigger.pulse_us": "width of the camera trigger pulse",
    "trigger.strobe_delay_us": "strobe start after the trigger edge",
    "trigger.strobe_width_us": "strobe pulse width; it must enclose the exposure (checked before arming)",
    "turntable.backend": "`sim`: the GRBL twin; `serial`: GRBL on `port`; `none`: no turntable",
    "turntable.port": "GRBL's serial device, e.g. `/dev/ttyUSB0`",
    "turntable.steps_per_degree": "motor steps per degree of table rotation: GRBL's $100 is set to it on open",
    "turntable.settle_tolerance_deg": "the table has arrived when Idle within this of the target",
    "turntable.move_timeout_s": "a move that takes longer is a fault",
    "turntable.max_rate_deg_s": "the twin's top speed",
    "turntable.accel_deg_s2": "the twin's acceleration",
    "relay.backend": "`sim`: the relay board's twin; `hid`: the board found by `serial` or `path`; `none`",
    "relay.serial": "the board's serial, as its feature report gives it",
    "relay.path": "the board's hidraw path, e.g. `/dev/hidraw0`",
    "relay.channels": "the twin's number of relays",
    "relay.names": "a name for each relay channel used, e.g. `{ projector_top = 1 }`",
    "odometry.backend": "`none`, `sim`: the vehicle's twin, or `can`: a real CAN interface",
    "odometry.interface": "python-can's interface, e.g. `socketcan`",
    "odometry.channel": "the CAN channel, e.g. `can0`",
    "odometry.bitrate": "the bus's bit rate",
    "odometry.speed_m_s": "the twin vehicle's speed",
    "light_sensor.backend": "`sim`: the sensor's twin; `i2c`: the VEML7700 on `bus`; `none`",
    "light_sensor.bus": "the I2C bus number (`/dev/i2c-N`)",
    "light_sensor.address": "the sensor's I2C address (VEML7700: 0x10)",
    "usb.backend": "`sim`: the twin's bus; `libusb`: the real bus; `none`: no check",
    "usb.devices": "the devices expected, by vendor and product id (and serial)",
    "recorder.max_file_mb": "start a new file after this many MB",
    "recorder.max_file_s": "start a new file after this many seconds",
    "recorder.disk_reserve_mb": "recording stops cleanly, with a fault record, before free space falls below this",
    "recorder.queue_mb": "frames buffered between capture and disk; when full the newest image is dropped and counted "
                         "(1 GB: about 4 s of two 1280x1024 Bayer cameras at 90 pairs/s, enough to ride out a busy "
                         "machine's stalls)",
    "recorder.compression": "how log chunks are compressed, on two worker threads: none stores frames as they are "
                            "(the least CPU, which line-rate capture runs short of); zstd (level 1) takes about a "
                            "quarter off the simulator's frames at ~400 MB/s a core; auto uses zstd only while the "
                            "queue is over a quarter full (a disk slower than the frames, cores to spare); lz4 "
                            "saves next to nothing on sensor noise",
    "plan.mode": "`turntable`: step and shoot; `free_run`: at `rate_hz`; `distance`: every `spacing_m` of travel; "
                 "`single`: shots on request",
    "plan.views": "turntable views per scan",
    "plan.step_deg": "turntable step between views",
    "plan.start_deg": "angle of the first view",
    "plan.projection": "random-dot projectors per view: `off`, `on`, or `both` (each view with and without)",
    "plan.rate_hz": "pairs per second in `free_run`",
    "plan.spacing_m": "travel between pairs in `distance` mode",
    "plan.pairs": "stop after this many pairs",
    "plan.duration_s": "stop after this many seconds (paused time does not count)",
    "light.dimming": "LED level of each PWM channel of the controller",
    "light.projector_relays": "the relays (names of `[relay] names`) that switch the projectors",
    "light.auto_exposure": "the auto-exposure loop sets exposure, gain and dimming from the images",
    "sim.seed": "the scene's seed: the same seed, the same plants",
    "sim.width": "the simulated cameras' image width",
    "sim.height": "the simulated cameras' image height",
    "sim.n_leaves": "leaves of the turntable plant",
    "sim.record_pixel_truth": "log per-pixel depth and labels on `/sim/<camera>/...` (large)",
    "sim.ambient_lux": "room or sun light on the scene, read by the light sensor's twin",
    "sim.scene": "`turntable`: a potted plant; `field`: a maize row; `canopy`: a wheat plot; `seedling`: a rape seedling",
    "sim.wind_m_s": "wind swaying the field row's leaves",
    "sim.n_plants": "plants in the field row",
    "sim.canopy_lai": "the wheat plot's leaf area index",
    "sim.canopy_spikes": "ears on the wheat tillers",
    "sim.sun_elevation_deg": "the sun's elevation over the canopy",
    "sim.sun_azimuth_deg": "the sun's azimuth over the canopy",
    "sim.sun_lux": "direct sun on the canopy",
    "sim.leaf_shape": "the seedling's leaf shape class (paper 003's classes), `any`: drawn from the seed",
    "sim.look": "the scene's appearance: `main`, or `second` (other leaf shapes and colours, soil, light and "
                "camera, outside what any model was trained on; the canopy's own low sun)",
}

RULES = [
    "A `serial` trigger or turntable needs `port`; a `hid` relay needs `serial` or `path`; `aravis` cameras "
    "need `serial`, `address` or `device_id` in both `[cameras.left]` and `[cameras.right]`; `uvc` cameras "
    "need two different `device`s and go with the `software` trigger, which drives only them.",
    "`[light] projector_relays` must name relays of `[relay] names` (unless the relay is `none`); with the "
    "`sim` relay every named channel must exist on its `channels`.",
    "`[plan] mode = \"distance\"` needs odometry, and `mode = \"turntable\"` a turntable.",
]


def type_name(types: Any) -> str:
    if types is config._NUM:
        return "number"
    names = {str: "string", int: "integer", float: "number", bool: "boolean", list: "array", dict: "table"}
    if isinstance(types, tuple):
        return " or ".join(names.get(t, t.__name__) for t in types)
    return names.get(types, types.__name__)


def default_text(value: Any) -> str:
    if value is None:
        return "required"
    if value == "":
        return '`""`'
    return f"`{config._toml_value(value)}`"


def fields(spec: dict, where: str = "") -> list[tuple[str, str, Any]]:
    """(table, field, Field) for every field of a section, nested tables after the section's own."""
    own, nested = [], []
    for key, f in spec.items():
        if isinstance(f, dict):
            nested += fields(f, f"{where}.{key}")
        else:
            own.append((where, key, f))
    return own + nested


def missing_meanings() -> list[str]:
    names = [f"{table}.{key}" for section, spec in config.SCHEMA.items() for table, key, _ in fields(spec, section)]
    return [n for n in names if n not in MEANINGS] + [s for s in config.SCHEMA if s not in SECTIONS]


def page() -> str:
    out = [
        "# Rig configuration reference",
        "",
        "Made by `python -m tests.config_reference --out docs/configuration.md` from the schema in",
        "`device/rig/config.py` and the parts in `device/rig/parts/`; do not edit by hand.",
        "",
        "A rig is one TOML file (examples in `device/configs/`). Every section is optional and every field",
        "has a default unless it says \"required\"; a field that is unknown, of the wrong type or out of range",
        "is refused in one line naming the file, the section, the field and what it must be.",
        "`phenorig doctor --config RIG.toml` then checks that every configured device answers.",
        "",
    ]
    out += ["Sections: " + ", ".join(f"[`[{s}]`](#{s})" for s in config.SCHEMA) + ".", ""]
    for section, spec in config.SCHEMA.items():
        out += [f"## {section}", "", SECTIONS.get(section, ""), ""]
        table = None
        for where, key, f in fields(spec, section):
            if where != table:
                if table is not None:
                    out.append("")
                if where != section:
                    out += [f"`[{where}]`", ""]
                out += ["| field | type | default | accepts | meaning |", "|---|---|---|---|---|"]
                table = where
            meaning = MEANINGS.get(f"{where}.{key}", "")
            out.append(f"| `{key}` | {type_name(f.types)} | {default_text(f.default)} | "
                       f"{f.what.replace('|', '/')} | {meaning} |")
        out.append("")
    out += ["## Rules across fields", ""] + [f"- {r}" for r in RULES]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.config_reference", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, help="write the page here (default: print it)")
    args = ap.parse_args(argv)
    missing = missing_meanings()
    if missing:
        print(f"error: no meaning in tests/config_reference.py for: {', '.join(missing)}", file=sys.stderr)
        return 2
    text = page()
    if args.out:
        args.out.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
