"""MCAP log layout: topic names, rig message schemas and their encoding.

Images, calibration and transforms use the Foxglove well-known schemas in
Protobuf encoding (so Foxglove and rerun open the file). Rig-specific messages
are JSON-encoded with a JSON Schema stored in the file, which Foxglove reads and
any reader can decode with the standard library. Changing a field here is a
change of the log format: add fields, never repurpose one.

Message times: MCAP ``log_time`` is the rig's monotonic clock in nanoseconds;
each message carries the device's own clock where it has one. A trigger's
event, its images (and simulator truth) and its ``/rig/pair`` record share the
MCAP ``sequence`` number: the session's pair number, counted from 1, unique in
the log even when the controller restarts its own trigger ids (which the
records carry as ``trigger_id``). A reader pairs images by it, never by arrival
order.
"""

from __future__ import annotations

import json

LOG_FORMAT_VERSION = "1"

# Metadata record names (MCAP metadata, string -> string maps)
META_SESSION = "phenorig.session"  # config (TOML text), software versions, plan
ATTACH_CALIBRATION = "calibration.json"  # protocol.calibration format, MCAP attachment


def image_topic(camera: str) -> str:
    return f"/cam/{camera}/image"


def calibration_topic(camera: str) -> str:
    return f"/cam/{camera}/calibration"


def exposure_topic(camera: str) -> str:
    return f"/rig/exposure/{camera}"


def sim_depth_topic(camera: str) -> str:
    return f"/sim/{camera}/depth"


def sim_labels_topic(camera: str) -> str:
    return f"/sim/{camera}/labels"


TF = "/tf"
TRIGGER = "/rig/trigger"
PAIR = "/rig/pair"
TURNTABLE = "/rig/turntable"
FAULT = "/rig/fault"
LIGHT = "/rig/light"
RECORDER = "/rig/recorder"  # the recorder's own health: queue, drops, bytes, free disk (about once a second)
SIM_TRUTH = "/sim/truth"
SIM_PAIR_TRUTH = "/sim/pair_truth"  # the simulator's truth at one pair's instant (same sequence as the pair)
MARK = "/rig/mark"  # an operator's note, with its time
SESSION = "/rig/session"  # the session's state changes: paused / resumed (with the pairs done so far)

CAMERA_FRAMES = {"left": "cam_left", "right": "cam_right"}

_num = {"type": "number"}
_int = {"type": "integer"}
_str = {"type": "string"}

# JSON Schemas of the rig messages, by schema name.
SCHEMAS: dict[str, dict] = {
    "phenorig.TriggerEvent": {
        "type": "object",
        "description": "One trigger fired by the controller; both cameras exposed on this edge.",
        "properties": {
            "trigger_id": _int,
            "controller_us": _int,
            "strobe_delay_us": _int,
            "strobe_width_us": _int,
            "lines_mask": _int,
        },
        "required": ["trigger_id", "controller_us"],
    },
    "phenorig.StereoPair": {
        "type": "object",
        "description": "A stereo pair assembled by trigger id; dropped=true when a frame never came.",
        "properties": {
            "trigger_id": _int,
            "left_log_time_ns": _int,
            "right_log_time_ns": _int,
            "left_frame_id": _int,
            "right_frame_id": _int,
            "skew_ns": _int,
            "dropped": {"type": "boolean"},
            "sync": {**_str, "description": "how the two frames were matched when not by one trigger edge: "
                     "'arrival' (free cameras such as webcams, paired by host arrival time: not synchronised); "
                     "absent: both exposed by the same trigger edge"},
            "turntable_angle_rad": _num,
            "view": _int,
            "projection": {"type": "boolean", "description": "random-dot projectors on for this capture"},
            "distance_m": {**_num, "description": "odometry distance travelled at the trigger (distance mode)"},
            "distance_step": {**_int, "description": "n: the n-th spacing of travel this pair answers (distance mode)"},
            "odometry_distance_m": {**_num, "description": "the last distance the odometry reported (distance mode)"},
            "odometry_start_m": {**_num, "description": "the odometry's distance when the session began: distance_m counts from it (distance mode)"},
            "mode": _str,
            "controller_us": _int,
            "left_residual_ns": _int,
            "right_residual_ns": _int,
            "missing": {"type": "array", "items": _str},
            "reason": _str,
            "left_file": {**_str, "description": "the image file this pair's left image came from (imported logs)"},
            "right_file": {**_str, "description": "the image file this pair's right image came from (imported logs)"},
            "world_from_left": {"type": "array", "items": _num, "description": "this pair's left camera pose: 4x4 "
                                "optical frame -> world, row-major, metres (a camera moved around the plant)"},
            "world_from_right": {"type": "array", "items": _num, "description": "the right camera's, likewise; with "
                                 "world_from_left it gives the pair's stereo geometry (one camera moved between shots)"},
            "left_exposure_s": {**_num, "description": "the left camera's exposure time (imported logs)"},
            "right_exposure_s": {**_num, "description": "the right camera's exposure time (imported logs)"},
            "left_gain": {**_num, "description": "the left camera's gain (imported logs)"},
            "right_gain": {**_num, "description": "the right camera's gain (imported logs)"},
        },
        "required": ["trigger_id", "dropped"],
    },
    "phenorig.LightState": {
        "type": "object",
        "description": "The light as set: strobe timing against the exposure, LED dimming, relay states.",
        "properties": {
            "strobe_delay_us": _int,
            "strobe_width_us": _int,
            "exposure_s": _num,
            "gain": {"type": ["number", "null"], "description": "the cameras' gain as set (null before the engine has set one)"},
            "trigger_latency_us": _num,
            "dimming": {"type": "array", "items": _num},
            "dimming_raw": {"type": "array", "items": _int},
            "relays": {"type": "object"},
            "projectors_on": {"type": ["boolean", "null"]},
        },
        "required": ["strobe_delay_us", "strobe_width_us", "dimming", "relays"],
    },
    "phenorig.TurntableState": {
        "type": "object",
        "description": "Turntable pose and motion state as the controller reported it.",
        "properties": {"angle_rad": _num, "target_rad": _num, "state": _str, "settled": {"type": "boolean"}},
        "required": ["angle_rad", "state"],
    },
    "phenorig.Fault": {
        "type": "object",
        "description": "A fault on the rig, with the device and the reason.",
        "properties": {"device": _str, "reason": _str, "recovered": {"type": "boolean"}},
        "required": ["device", "reason"],
    },
    "phenorig.RecorderState": {
        "type": "object",
        "description": "The recorder's queue, drops and disk, written by its writer thread about once a second.",
        "properties": {
            "queue_depth": _int,
            "queue_bytes": _int,
            "queue_capacity_bytes": _int,
            "dropped": _int,
            "dropped_by_topic": {"type": "object"},
            "bytes_written": _int,
            "file_bytes": _int,
            "file_index": _int,
            "free_disk_bytes": _int,
            "stopped": _str,
        },
        "required": ["queue_depth", "dropped", "bytes_written"],
    },
    "phenorig.ExposureDecision": {
        "type": "object",
        "description": "One auto-exposure decision for the pair, with this camera's inputs.",
        "properties": {"camera": _str, "exposure_s": _num, "gain": _num, "dimming": _num, "reason": _str,
                       "inputs": {"type": "object"}, "stats": {"type": "object"}},
        "required": ["exposure_s", "gain", "reason"],
    },
    "phenorig.Mark": {
        "type": "object",
        "description": "A note the operator marked during the session.",
        "properties": {"note": _str, "time_unix_s": _num},
        "required": ["note"],
    },
    "phenorig.SessionState": {
        "type": "object",
        "description": "A change of the session's state: paused (triggering stops, the log stays open) or resumed.",
        "properties": {"state": _str, "pairs_done": _int, "paused_s": _num, "note": _str, "time_unix_s": _num},
        "required": ["state"],
    },
    "phenorig.SimPairTruth": {
        "type": "object",
        "description": "Simulator ground truth at one pair's trigger instant: time, the rig's true travel, the plants near the head.",
        "properties": {"time_s": _num, "travel_m": _num, "plants": {"type": "array"}},
        "required": ["time_s"],
    },
    "phenorig.SimTruth": {
        "type": "object",
        "description": "Simulator ground truth: the scene's true traits and parameters.",
        "properties": {"traits": {"type": "object"}, "scene": {"type": "object"}},
        "required": ["traits"],
    },
}

# Which schema each rig topic carries.
TOPIC_SCHEMAS = {
    TRIGGER: "phenorig.TriggerEvent",
    PAIR: "phenorig.StereoPair",
    TURNTABLE: "phenorig.TurntableState",
    FAULT: "phenorig.Fault",
    LIGHT: "phenorig.LightState",
    RECORDER: "phenorig.RecorderState",
    SIM_TRUTH: "phenorig.SimTruth",
    SIM_PAIR_TRUTH: "phenorig.SimPairTruth",
    MARK: "phenorig.Mark",
    SESSION: "phenorig.SessionState",
    **{exposure_topic(c): "phenorig.ExposureDecision" for c in ("left", "right")},
}


def schema_bytes(name: str) -> bytes:
    return json.dumps({"title": name, **SCHEMAS[name]}).encode()


def encode_json(message: dict) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode()


def decode_json(data: bytes) -> dict:
    return json.loads(data)
