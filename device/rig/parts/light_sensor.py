"""The ambient light sensor: `[light_sensor]`, a VEML7700 on I2C, or its twin."""

from __future__ import annotations

from ..fields import Field
from . import Backend, Part


def _open(bus, section: dict):
    from ...drivers.veml7700 import Veml7700

    return Veml7700(bus, address=section["address"]).open()


def describe(device: str, dev) -> str:
    return f"{dev.read_lux(auto=True):.0f} lx"


def _start_twin(sim, config) -> None:
    from hil_sim.veml7700_twin import Veml7700Twin

    ambient = config["sim"]["ambient_lux"]
    world = sim.world
    lux = (lambda: world.ambient_lux) if world is not None else (lambda: ambient)
    sim.light_twin = Veml7700Twin(lux, address=config["light_sensor"]["address"], seed=config["sim"]["seed"])


PART = Part(
    name="light_sensor",
    summary="The VEML7700 ambient light sensor on I2C.",
    describe=describe,
    fields={"address": Field(int, 0x10, lambda v: 0x03 <= v <= 0x77, "a 7-bit I2C address")},
    backends=(
        Backend("light_sensor", "sim", lambda d, s, sim: _open(sim.light_twin, s), start_twin=_start_twin),
        Backend("light_sensor", "i2c", lambda d, s, sim: _open(s["bus"], s),
                lambda d, s: f"i2c-{s['bus']} 0x{s['address']:02x}",
                fields={"bus": Field(int, 1, lambda v: v >= 0, "an I2C bus number")}),
    ),
)
