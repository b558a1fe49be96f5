"""Random and mutated bytes from a GRBL port: the driver never crashes or hangs; it counts, drops, or refuses."""

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from device.drivers.errors import DeviceError
from device.drivers.grbl_turntable import GrblTurntable, parse_status
from tests.scripted_serial import ScriptedSerial
from tests.test_grbl import BANNER, OPEN_SCRIPT


def scripted(script):
    fake = ScriptedSerial(OPEN_SCRIPT + script, BANNER)
    return GrblTurntable("fake://grbl", timeout_s=0.1, serial_factory=lambda p, b: fake), fake

VALID = b"<Idle|MPos:45.000,0.000,0.000|FS:0,0>\r\n"


@given(st.binary(max_size=200))
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_noise_before_a_status_report(noise):
    """Noise lines then a valid report: the driver answers with the report or a clear DeviceError."""
    tt, fake = scripted([(b"?", noise + b"\r\n" + VALID)])
    with tt:
        try:
            state, pos = tt.status()
        except DeviceError:
            return  # refused with a message naming the device: acceptable for noise that looks like GRBL
        assert (state, pos) == ("Idle", 45.0)


@given(st.binary(min_size=1, max_size=len(VALID)), st.integers(0, len(VALID) - 1))
@settings(max_examples=80, deadline=None)
def test_mutated_status_report(replacement, at):
    """One corrupted report: a clear DeviceError or a parsed report, never another exception or a hang."""
    line = VALID[:at] + replacement + VALID[at + len(replacement):]
    tt, fake = scripted([(b"?", line)])
    with tt:
        try:
            state, pos = tt.status()
        except DeviceError as e:
            assert "turntable" in str(e)
            return
        assert isinstance(state, str) and isinstance(pos, float)


@given(st.text(max_size=80))
def test_parse_status_only_raises_value_error(line):
    try:
        state, fields = parse_status(line)
    except ValueError:
        return
    assert isinstance(state, str) and isinstance(fields, dict)
