import pytest

from device.rig import config
from device.rig.config import ConfigError


def test_builtin_aravis_fake_config_is_valid():
    cfg = config.load(config.builtin("aravis-fake"))
    assert cfg["cameras"]["backend"] == "aravis"
    assert cfg["cameras"]["left"]["address"] == "127.0.0.1" and cfg["cameras"]["right"]["address"] == "127.0.0.2"
    assert all(cfg[s]["backend"] == "sim" for s in ("trigger", "turntable", "relay", "odometry", "light_sensor", "usb"))


def test_builtin_sim_config_is_valid():
    cfg = config.load(config.builtin("sim"))
    assert cfg["plan"]["views"] == 8 and cfg["plan"]["step_deg"] == 45.0
    assert cfg.uses_sim()


@pytest.mark.parametrize("text, message", [
    ("[plan]\nviews = 0\n", r"\[plan\] views must be an integer in 1 .. 360, got 0"),
    ("[plan]\nviews = 'eight'\n", r"\[plan\] views must be"),
    ("[plan]\nspeed = 3\n", r"\[plan\] has unknown field 'speed'"),
    ("[lasers]\n", r"unknown section \[lasers\]"),
    ("[trigger]\nbackend = 'serial'\n", r"\[trigger\] backend 'serial' needs port"),
    ("[sim]\nrecord_pixel_truth = 1\n", r"record_pixel_truth must be true or false"),
    ("[plan\n", "not valid TOML"),
    ("[cameras]\nbackend = 'aravis'\n", r"\[cameras.left\] backend 'aravis' needs serial, address or device_id"),
    ("[cameras.left]\nserial = 3\n", r"\[cameras.left\] serial must be"),
    ("[relay]\nbackend = 'hid'\n", r"\[relay\] backend 'hid' needs serial or path"),
    ("[relay]\nnames = { projector_top = 1, led_supply = 1 }\n", r"\[relay\] names must be .*distinct"),
    ("[relay]\nchannels = 2\n", r"'led_supply' is on channel 3 but the board has 2"),
    ("[odometry]\nbackend = 'gps'\n", r"\[odometry\] backend must be 'none' or 'sim' or 'can', got 'gps'"),
    ("[light_sensor]\naddress = 0x90\n", r"\[light_sensor\] address must be a 7-bit I2C address"),
    ("[usb]\ndevices = [{ name = 'x', vid = 70000, pid = 1 }]\n", r"\[usb\] devices must be"),
    ("[plan]\nmode = 'distance'\n", r"mode 'distance' needs odometry"),
    ("[plan]\nmode = 'turntable'\n[turntable]\nbackend = 'none'\n", r"mode 'turntable' needs a turntable"),
    ("[light]\nprojector_relays = ['laser']\n", r"no relay named 'laser'"),
    ("[light]\ndimming = [1.5]\n", r"\[light\] dimming must be a list of 1 .. 8 LED levels"),
    ("[sim]\nscene = 'forest'\n", r"\[sim\] scene must be 'turntable' or 'field'"),
])
def test_wrong_fields_get_named(text, message):
    with pytest.raises(ConfigError, match=message):
        config.parse(text, "rig.toml")


def test_with_values_revalidates():
    cfg = config.load(config.builtin("sim"))
    assert cfg.with_values(sim={"seed": 4})["sim"]["seed"] == 4
    with pytest.raises(ConfigError, match="seed"):
        cfg.with_values(sim={"seed": -1})


def test_a_config_that_is_not_utf8_is_one_line(tmp_path):
    from tests.test_cli import assert_one_line_error, phenorig

    (tmp_path / "rig.toml").write_bytes("[rig]\nname = \"serre\"\n".encode() + b"# caf\xe9 (Latin-1)\n")
    with pytest.raises(ConfigError, match=r"rig.toml: not UTF-8 text \(byte 26 is 0xe9\)"):
        config.load(tmp_path / "rig.toml")
    proc = phenorig("scan", "--config", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "x.mcap"))
    assert_one_line_error(proc, "rig.toml", "not UTF-8")
