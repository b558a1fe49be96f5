"""The turntable: `[turntable]`, a GRBL 1.1 controller on a serial port, or its twin."""

from __future__ import annotations

from ..fields import NUM, Field
from . import Backend, Part, needs


def _open(port: str, section: dict):
    from ...drivers.grbl_turntable import GrblTurntable

    return GrblTurntable(port, steps_per_degree=section["steps_per_degree"]).open()


def describe(device: str, dev) -> str:
    state, pos = dev.status()
    return f"GRBL {state} at {pos:.2f} deg"


def _start_twin(sim, config) -> None:
    from hil_sim.grbl_twin import GrblTwin

    tt = config["turntable"]
    sim.grbl = GrblTwin(steps_per_unit=tt["steps_per_degree"], max_rate_deg_s=tt["max_rate_deg_s"],
                        accel_deg_s2=tt["accel_deg_s2"])
    sim.on_close(sim.grbl.close)


PART = Part(
    name="turntable",
    summary="The turntable, a GRBL 1.1 controller on a serial port.",
    describe=describe,
    fields={
        "steps_per_degree": Field(NUM, 80.0, lambda v: v > 0, "a number > 0"),
        "settle_tolerance_deg": Field(NUM, 0.05, lambda v: v > 0, "degrees > 0"),
        "move_timeout_s": Field(NUM, 30.0, lambda v: v > 0, "seconds > 0"),
    },
    backends=(
        Backend("turntable", "sim", lambda d, s, sim: _open(sim.grbl.port, s), start_twin=_start_twin, fields={
            "max_rate_deg_s": Field(NUM, 90.0, lambda v: v > 0, "degrees per second > 0 (twin)"),
            "accel_deg_s2": Field(NUM, 180.0, lambda v: v > 0, "degrees per second squared > 0 (twin)"),
        }),
        Backend("turntable", "serial", lambda d, s, sim: _open(s["port"], s), lambda d, s: s["port"],
                fields={"port": Field(str, "", None, "a serial device path")},
                check=needs("turntable", "serial", "port")),
    ),
)
