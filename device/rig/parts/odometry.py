"""The vehicle's odometry: `[odometry]`, J1939 PGN 65096 on a CAN bus, or the vehicle's twin."""

from __future__ import annotations

import itertools
import os
import time

from ..fields import NUM, Field
from . import Backend, Part

_channels = itertools.count()


def _open(channel: str, **kw):
    from ...drivers.can_odometry import CanOdometry

    return CanOdometry(channel, **kw)


def describe(device: str, dev) -> str:
    deadline = time.monotonic() + 2.0  # WBSD is broadcast every 100 ms
    while dev.last_update_ns is None and time.monotonic() < deadline:
        time.sleep(0.02)
    dev.check()
    return f"{dev.speed_m_s or 0.0:.2f} m/s {dev.direction}, {dev.distance_m:.2f} m travelled"


def _start_twin(sim, config) -> None:
    from hil_sim.vehicle_twin import VehicleTwin

    sim.can_channel = f"phenorig-sim-{os.getpid()}-{next(_channels)}"
    # Parked at the start of the row, its ECU already broadcasting (speed 0, the counter where it is),
    # until a distance pass begins (SimRig.start_pass): a pass built on a loaded machine would otherwise
    # begin wherever the vehicle had got to meanwhile, past the end of a short simulated row.
    sim.pass_speed_m_s = float(config["odometry"]["speed_m_s"])
    sim.vehicle = VehicleTwin(sim.can_channel, speed_m_s=0.0, seed=config["sim"]["seed"])
    sim.on_close(sim.vehicle.close)


PART = Part(
    name="odometry",
    summary="The vehicle's odometry on a CAN bus (J1939 PGN 65096, `protocol/odometry.dbc`).",
    describe=describe,
    default="none",
    backends=(
        Backend("odometry", "sim", lambda d, s, sim: _open(sim.can_channel, interface="virtual"),
                start_twin=_start_twin, fields={
                    "speed_m_s": Field(NUM, 1.5, lambda v: 0 <= v <= 10, "metres per second in 0 .. 10 (twin)"),
                }),
        Backend("odometry", "can", lambda d, s, sim: _open(s["channel"], interface=s["interface"],
                                                           bitrate=s["bitrate"]),
                lambda d, s: f"{s['interface']}:{s['channel']}", fields={
                    "interface": Field(str, "socketcan", None, "a python-can interface name"),
                    "channel": Field(str, "can0", None, "a CAN channel"),
                    "bitrate": Field(int, 250_000, lambda v: v > 0, "bits per second > 0"),
                }),
    ),
)
