"""The trigger and strobe controller: `[trigger]`, a Raspberry Pi Pico on a serial port, or its twin."""

from __future__ import annotations

from ..fields import Field
from . import Backend, Part, needs


def _open(port: str):
    from ...drivers.trigger_controller import TriggerController

    return TriggerController(port, keepalive_s=1.0).open()


def describe(device: str, dev) -> str:
    h = dev.hello()
    st = dev.status()
    return f"firmware {h['firmware']} build {h['build']}, protocol {h['protocol']}, fault {st.get('fault', 0)}"


def _open_software(device: str, section: dict, sim):
    from ...drivers.software_trigger import SoftwareTrigger

    return SoftwareTrigger().open()


def _describe_software(device: str, dev) -> str:
    return "on the host: no trigger line or strobe; each trigger asks the webcams for a frame"


def _start_twin(sim, config) -> None:
    from hil_sim.trigger_twin import DEFAULT_CLOCK_OFFSET_US, TriggerControllerTwin

    world = sim.ensure_world(config)
    world.controller_offset_us = DEFAULT_CLOCK_OFFSET_US  # the cameras are exposed at the edge's instant
    sim.trigger = TriggerControllerTwin(on_fire=world.on_fire, clock_offset_us=DEFAULT_CLOCK_OFFSET_US)
    sim.on_close(sim.trigger.close)


PART = Part(
    name="trigger",
    summary="The trigger and strobe controller (a Raspberry Pi Pico running `device/firmware/`).",
    describe=describe,
    optional=False,
    fields={
        "pulse_us": Field(int, 100, lambda v: 1 <= v <= 100_000, "microseconds in 1 .. 100000"),
        "strobe_delay_us": Field(int, 0, lambda v: v >= 0, "microseconds >= 0"),
        "strobe_width_us": Field(int, 1500, lambda v: 1 <= v <= 100_000, "microseconds in 1 .. 100000"),
    },
    backends=(
        Backend("trigger", "sim", lambda d, s, sim: _open(sim.trigger.port), start_twin=_start_twin),
        Backend("trigger", "serial", lambda d, s, sim: _open(s["port"]), lambda d, s: s["port"],
                fields={"port": Field(str, "", None, "a serial device path")},
                check=needs("trigger", "serial", "port")),
        Backend("trigger", "software", _open_software, lambda d, s: "host", describe=_describe_software,
                requires={"cameras": "uvc"}),
    ),
)
