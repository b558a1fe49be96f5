"""The logger's control and telemetry protocol: JSON text messages over one WebSocket.

The rig's logger (`phenorig logger`) serves it; the operator console connects
to it. Every request is one JSON object; every request gets one reply with the
same `id`; telemetry is pushed to connections that subscribed.

    request   {"id": 7, "cmd": "set_exposure", "args": {"seconds": 0.0004}}
    reply     {"id": 7, "ok": true, "result": {...}}
              {"id": 7, "ok": false, "error": "set_exposure: seconds must be a number in 1e-06 .. 1"}
    telemetry {"type": "health", ...}            once a second, after {"cmd": "subscribe"}
              {"type": "preview", "camera": "left", "sequence": 12, "jpeg": "<base64>", "width": .., "height": ..}
              {"type": "event", "event": "fault" | "session" | ..., ...}

Sessions: start_session, pause_session (the log stays open, triggering stops, the
pause goes into the log on /rig/session), resume_session (the plan goes on where it
was), stop_session. Settings of a running session: set_exposure (refused while the
auto-exposure loop has it), set_gain, set_auto_exposure, set_strobe, set_dimming,
set_projectors. `calibration` returns the rig's stereo calibration (the file format of
protocol/calibration.py), or null: the console rectifies its previews with it.

Authentication: a logger bound to a non-loopback address requires a token,
given as `Authorization: Bearer TOKEN` or `?token=TOKEN` in the URL. A
handshake with an `Origin` header (a browser: any page could open a WebSocket
to 127.0.0.1) is refused; pages go through the console. A request that fails
validation is refused with a reason and changes nothing.
"""

from __future__ import annotations

import json
import math

PROTOCOL_VERSION = 1
DEFAULT_PORT = 7400

_NUMBER = (int, float)


def _num(lo: float, hi: float):
    return (_NUMBER, lambda v: lo <= v <= hi, f"a number in {lo:g} .. {hi:g}")


def _int(lo: int, hi: int):
    return (int, lambda v: lo <= v <= hi, f"an integer in {lo} .. {hi}")


_BOOL = (bool, None, "true or false")
_TEXT = (str, lambda v: 0 < len(v) <= 2000, "a text of 1 .. 2000 characters")
_MODES = ("turntable", "free_run", "distance", "single")
SESSION_NAME_BYTES = 80  # the log's file name adds a time stamp, a counter and a rotation index (255-byte limit)
SHOWN_CHARS = 80  # how much of a rejected value a refusal quotes


def _session_name(v: str) -> bool:
    """A plain, visible file name: 1 .. 80 bytes of UTF-8, no leading '.', no '/', '\\' or control characters."""
    try:
        size = len(v.encode("utf-8"))
    except UnicodeEncodeError:  # a lone surrogate from JSON's \ud800
        return False
    return (0 < size <= SESSION_NAME_BYTES and v.strip() == v and not v.startswith(".")
            and not any(c in "/\\" or ord(c) < 32 or ord(c) == 127 for c in v))


def _shown(v) -> str:
    """repr(v), cut to SHOWN_CHARS: a refusal names the value without echoing megabytes of it."""
    text = repr(v)
    return text if len(text) <= SHOWN_CHARS else f"{text[:SHOWN_CHARS]}... ({len(text)} characters)"
_PROJECTION = ("off", "on", "both")  # random-dot projectors per view or shot: off, on, or one pair of each

# cmd -> {arg: (types, check, what, required)}
COMMANDS: dict[str, dict[str, tuple]] = {
    "hello": {},
    "status": {},
    "subscribe": {"preview": (*_BOOL, False), "health": (*_BOOL, False)},
    "start_session": {"mode": (str, lambda v: v in _MODES, " or ".join(_MODES), False),
                      "pairs": (*_int(0, 10_000_000), False), "duration_s": (*_num(0, 7 * 86400), False),
                      "rate_hz": (*_num(0.01, 200), False), "spacing_m": (*_num(0.001, 100), False),
                      "views": (*_int(1, 360), False), "step_deg": (*_num(0.01, 360), False),
                      "start_deg": (*_num(-3600, 3600), False),
                      "projection": (str, lambda v: v in _PROJECTION, " or ".join(_PROJECTION), False),
                      "name": (str, _session_name, f"a visible file name of 1 .. {SESSION_NAME_BYTES} bytes (UTF-8), "
                               "not starting with '.', without '/', '\\', control characters or spaces at the ends",
                               False)},
    "stop_session": {},
    "pause_session": {"note": (*_TEXT, False)},
    "resume_session": {},
    "shoot_once": {},
    "set_exposure": {"seconds": (*_num(1e-6, 1.0), True)},
    "set_gain": {"gain": (*_num(1.0, 16.0), True)},
    "set_auto_exposure": {"on": (*_BOOL, True)},
    "set_strobe": {"delay_us": (*_int(0, 100_000), True), "width_us": (*_int(1, 100_000), True)},
    "set_dimming": {"levels": (list, lambda v: 1 <= len(v) <= 8 and all(
        isinstance(x, _NUMBER) and not isinstance(x, bool) and 0 <= x <= 1 for x in v),
        "a list of 1 .. 8 levels in 0 .. 1", True)},
    "set_projectors": {"on": (*_BOOL, True)},
    "turntable_move": {"angle_deg": (*_num(-3600, 3600), True)},
    "turntable_step": {"delta_deg": (*_num(-360, 360), True)},
    "turntable_home": {},
    "mark_event": {"note": (*_TEXT, True)},
    "calibration": {},
}


class ProtocolError(ValueError):
    """A request that is not valid; the message says what is wrong, for the reply's `error`."""

    def __init__(self, message: str, request_id=None):
        super().__init__(message)
        self.request_id = request_id  # echoed in the reply when the request had a readable id


def parse_request(text: str | bytes) -> dict:
    """A validated request {"id", "cmd", "args"}; ProtocolError naming what is wrong otherwise."""
    try:
        msg = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ProtocolError(f"malformed request: not JSON ({e})") from None
    except RecursionError:
        raise ProtocolError("malformed request: nested too deeply") from None
    if not isinstance(msg, dict):
        raise ProtocolError("malformed request: not a JSON object")
    req_id = msg.get("id")
    if req_id is not None and (not isinstance(req_id, (int, str)) or isinstance(req_id, bool)):
        raise ProtocolError("malformed request: 'id' must be an integer or a string")
    cmd = msg.get("cmd")
    if cmd not in COMMANDS:
        raise ProtocolError(f"unknown command {_shown(cmd)} (known: {', '.join(COMMANDS)})", req_id)
    args = msg.get("args", {})
    if not isinstance(args, dict):
        raise ProtocolError(f"{cmd}: 'args' must be a JSON object", req_id)
    spec = COMMANDS[cmd]
    unknown = sorted(set(args) - set(spec))
    if unknown:
        raise ProtocolError(f"{cmd}: unknown argument {_shown(unknown[0])} (known: {', '.join(spec) or 'none'})",
                            req_id)
    for name, (types, check, what, required) in spec.items():
        if name not in args:
            if required:
                raise ProtocolError(f"{cmd}: missing argument '{name}' ({what})", req_id)
            continue
        v = args[name]
        ok = isinstance(v, types) and not (isinstance(v, bool) and types is not bool)
        if ok and isinstance(v, float) and not math.isfinite(v):
            ok = False
        if not ok or (check is not None and not check(v)):
            raise ProtocolError(f"{cmd}: {name} must be {what}, got {_shown(v)}", req_id)
    return {"id": req_id, "cmd": cmd, "args": args}


def reply_ok(req_id, result=None) -> str:
    return json.dumps({"id": req_id, "ok": True, "result": result if result is not None else {}})


def reply_error(req_id, error: str) -> str:
    return json.dumps({"id": req_id, "ok": False, "error": error})


def telemetry(kind: str, **fields) -> str:
    return json.dumps({"type": kind, **fields})
