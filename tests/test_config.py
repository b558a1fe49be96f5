import pytest

from device import config
from device.config import ConfigError


def test_builtin_sim_config_is_valid():
    cfg = config.load(config.builtin("sim"))
    assert cfg["plan"]["views"] == 8 and cfg["plan"]["step_deg"] == 45.0
    assert cfg.uses_sim()


@pytest.mark.parametrize("text, message", [
    ("[plan]\nviews = 0\n", r"\[plan\] views must be an integer in 1 .. 360, got 0"),
    ("[plan]\nviews = 'eight'\n", r"\[plan\] views must be"),
    ("[plan]\nspeed = 3\n", r"\[plan\] has unknown field 'speed'"),
    ("[lasers]\n", r"unknown section \[lasers\]"),
    ("[trigger]\nbackend = 'serial'\n", r"\[trigger\] backend 'serial' needs a port"),
    ("[sim]\nrecord_pixel_truth = 1\n", r"record_pixel_truth must be true or false"),
    ("[plan\n", "not valid TOML"),
])
def test_wrong_fields_get_named(text, message):
    with pytest.raises(ConfigError, match=message):
        config.parse(text, "rig.toml")


def test_with_values_revalidates():
    cfg = config.load(config.builtin("sim"))
    assert cfg.with_values(sim={"seed": 4})["sim"]["seed"] == 4
    with pytest.raises(ConfigError, match="seed"):
        cfg.with_values(sim={"seed": -1})
