"""The logger's control protocol: every malformed request is refused with a reason naming what is wrong."""

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import control
from protocol.control import ProtocolError, parse_request


def test_a_valid_request():
    req = parse_request(json.dumps({"id": 3, "cmd": "set_strobe", "args": {"delay_us": 0, "width_us": 1500}}))
    assert req == {"id": 3, "cmd": "set_strobe", "args": {"delay_us": 0, "width_us": 1500}}
    assert parse_request('{"cmd": "status"}')["args"] == {}


@pytest.mark.parametrize("text, message", [
    ("{", "malformed request: not JSON"),
    ("[1, 2]", "not a JSON object"),
    ('{"id": true, "cmd": "status"}', "'id' must be an integer or a string"),
    ('{"cmd": "launch"}', "unknown command 'launch'"),
    ('{"cmd": "set_exposure"}', "set_exposure: missing argument 'seconds'"),
    ('{"cmd": "set_exposure", "args": {"seconds": 5}}', "set_exposure: seconds must be a number in 1e-06 .. 1, got 5"),
    ('{"cmd": "set_exposure", "args": {"seconds": "fast"}}', "seconds must be a number"),
    ('{"cmd": "set_exposure", "args": {"seconds": NaN}}', "seconds must be a number"),
    ('{"cmd": "set_projectors", "args": {"on": 1}}', "on must be true or false, got 1"),
    ('{"cmd": "set_strobe", "args": {"delay_us": 0, "width_us": 1.5}}', "width_us must be an integer"),
    ('{"cmd": "set_dimming", "args": {"levels": [0.5, 2]}}', "levels must be a list of 1 .. 8 levels in 0 .. 1"),
    ('{"cmd": "status", "args": {"verbose": true}}', "status: unknown argument 'verbose'"),
    ('{"cmd": "start_session", "args": {"mode": "warp"}}', "mode must be turntable or free_run"),
    ('{"cmd": "start_session", "args": {"name": "../etc/passwd"}}', "name must be a visible file name"),
    ("[" * 30_000 + "]" * 30_000, "malformed request: nested too deeply"),
    ('{"cmd": "mark_event", "args": {"note": ""}}', "note must be a text"),
])
def test_malformed_requests_are_refused_with_a_reason(text, message):
    with pytest.raises(ProtocolError, match=message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        parse_request(text)


@given(st.one_of(st.binary(max_size=200), st.text(max_size=200),
                 st.dictionaries(st.text(max_size=10), st.recursive(
                     st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
                     lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=4),
                     max_leaves=10), max_size=5).map(json.dumps)))
def test_any_input_is_a_request_or_a_protocol_error(text):
    try:
        req = parse_request(text)
    except ProtocolError as e:
        assert str(e)
        return
    assert req["cmd"] in control.COMMANDS


def test_replies_are_json_with_the_request_id():
    assert json.loads(control.reply_ok(4, {"a": 1})) == {"id": 4, "ok": True, "result": {"a": 1}}
    assert json.loads(control.reply_error(4, "no")) == {"id": 4, "ok": False, "error": "no"}
    assert json.loads(control.telemetry("health", disk_free_bytes=1)) == {"type": "health", "disk_free_bytes": 1}


def test_a_refusal_echoes_the_request_id():
    with pytest.raises(ProtocolError) as e:
        parse_request('{"id": 9, "cmd": "set_exposure", "args": {"seconds": -1}}')
    assert e.value.request_id == 9


@pytest.mark.parametrize("text, message", [
    ('{"cmd": "set_gain", "args": {"gain": 0.5}}', "set_gain: gain must be a number in 1 .. 16, got 0.5"),
    ('{"cmd": "set_gain"}', "set_gain: missing argument 'gain'"),
    ('{"cmd": "set_auto_exposure", "args": {"on": "yes"}}', "set_auto_exposure: on must be true or false"),
    ('{"cmd": "pause_session", "args": {"note": ""}}', "pause_session: note must be a text"),
    ('{"cmd": "resume_session", "args": {"now": true}}', "resume_session: unknown argument 'now'"),
])
def test_the_console_commands_are_checked_like_the_others(text, message):
    with pytest.raises(ProtocolError, match=message.replace(".", r"\.")):
        parse_request(text)


def test_the_console_commands_parse():
    for cmd, args in (("pause_session", {}), ("pause_session", {"note": "rain"}), ("resume_session", {}),
                      ("set_gain", {"gain": 2.5}), ("set_auto_exposure", {"on": True}), ("calibration", {}),
                      ("turntable_step", {"delta_deg": -45.0})):
        assert parse_request(json.dumps({"id": 1, "cmd": cmd, "args": args}))["args"] == args


@pytest.mark.parametrize("name", ["\U0001f331" * 21, "..", ".", ".hidden", " plot", "plot ", "a\\b", "bell\x07",
                                  "x" * 81, "\ud800"])
def test_a_session_name_must_be_a_visible_file_name_of_at_most_80_bytes(name):
    with pytest.raises(ProtocolError, match="name must be a visible file name of 1 .. 80 bytes"):
        parse_request(json.dumps({"cmd": "start_session", "args": {"name": name}}))


@pytest.mark.parametrize("name", ["\U0001f331" * 20, "plot 12", "x" * 80, "r\u00e9p\u00e9tition-2"])
def test_session_names_that_make_plain_files_are_accepted(name):
    assert parse_request(json.dumps({"cmd": "start_session", "args": {"name": name}}))["args"]["name"] == name


@pytest.mark.parametrize("request_", [{"cmd": "set_gain", "args": {"gain": "x" * 60_000}},
                                      {"cmd": "c" * 60_000}, {"cmd": "status", "args": {"a" * 60_000: 1}}])
def test_a_refusal_quotes_only_the_start_of_a_huge_value(request_):
    with pytest.raises(ProtocolError) as refused:
        parse_request(json.dumps(request_))
    assert len(str(refused.value)) < 400 and "(60002 characters)" in str(refused.value)
