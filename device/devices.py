"""One place that knows, for each part of the rig, how to open its driver and how to check it.

`Rig` opens them all for a session; `phenorig doctor` opens and checks each in
turn, so one broken device does not hide the state of the others. A `sim`
backend opens the same driver on the far end its twin provides (`SimRig`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

from .config import RigConfig

# The rig's parts in the order they are opened and reported.
PARTS = ("camera_left", "camera_right", "trigger", "turntable", "relay", "odometry", "light_sensor", "usb")


def section_of(part: str) -> str:
    return "cameras" if part.startswith("camera_") else part


def configured_parts(cfg: RigConfig) -> list[str]:
    return [p for p in PARTS if cfg[section_of(p)]["backend"] != "none"]


def link_of(cfg: RigConfig, part: str) -> str:
    """Where the device is, as the operator would look for it."""
    s = cfg[section_of(part)]
    backend = s["backend"]
    if backend == "sim":
        return "twin"
    if part.startswith("camera_"):
        head = s[part.split("_", 1)[1]]
        return ", ".join(f"{k} {v}" for k, v in head.items() if v)
    return {
        "trigger": lambda: s["port"], "turntable": lambda: s["port"],
        "relay": lambda: f"serial {s['serial']}" if s["serial"] else s["path"],
        "odometry": lambda: f"{s['interface']}:{s['channel']}",
        "light_sensor": lambda: f"i2c-{s['bus']} 0x{s['address']:02x}",
        "usb": lambda: f"{len(s['devices'])} devices",
    }[part]()


def open_part(part: str, cfg: RigConfig, sim) -> Any:
    """The opened driver of one part; `sim` is the SimRig holding the twins (None for a real rig)."""
    s = cfg[section_of(part)]
    twin = s["backend"] == "sim"
    if part.startswith("camera_"):
        side = part.split("_", 1)[1]
        if twin:
            from .cameras.sim import SimCamera

            cam = SimCamera(side, sim.world.heads[side])
        else:
            from .cameras.aravis import AravisCamera

            head = s[side]
            cam = AravisCamera(side, device_id=head["device_id"] or None, serial=head["serial"] or None,
                               address=head["address"] or None)
        cam.open()
        if s["pixel_format"]:
            cam.set_pixel_format(s["pixel_format"])
        return cam
    if part == "trigger":
        from .drivers.trigger_controller import TriggerController

        return TriggerController(sim.trigger.port if twin else s["port"], keepalive_s=1.0).open()
    if part == "turntable":
        from .drivers.grbl_turntable import GrblTurntable

        return GrblTurntable(sim.grbl.port if twin else s["port"], steps_per_degree=s["steps_per_degree"]).open()
    if part == "relay":
        from .drivers.hid_relay import HidRelay

        if twin:
            return HidRelay(serial=sim.relay_serial, names=s["names"], device_factory=sim.hid_bus.device,
                            enumerate_fn=sim.hid_bus.enumerate)
        return HidRelay(serial=s["serial"] or None, path=s["path"] or None, names=s["names"])
    if part == "odometry":
        from .drivers.can_odometry import CanOdometry

        if twin:
            return CanOdometry(sim.can_channel, interface="virtual")
        return CanOdometry(s["channel"], interface=s["interface"], bitrate=s["bitrate"])
    if part == "light_sensor":
        from .drivers.veml7700 import Veml7700

        return Veml7700(sim.light_twin if twin else s["bus"], address=s["address"]).open()
    if part == "usb":
        from .drivers.usb_inventory import UsbInventory

        return UsbInventory(s["devices"], backend=sim.usb_backend if twin else None)
    raise KeyError(part)


@dataclass
class Check:
    part: str
    backend: str
    link: str
    ok: bool
    detail: str


def _describe(part: str, dev) -> str:
    """What the device says about itself: the proof that it answers."""
    if part.startswith("camera_"):
        dev.set_trigger("software")
        dev.start()
        try:
            dev.software_trigger()
            f = dev.get_frame(5.0)
        finally:
            dev.stop()
        return f"frame {f.image.shape[1]}x{f.image.shape[0]} id {f.frame_id}"
    if part == "trigger":
        h = dev.hello()
        st = dev.status()
        return f"firmware {h['firmware']} build {h['build']}, protocol {h['protocol']}, fault {st.get('fault', 0)}"
    if part == "turntable":
        state, pos = dev.status()
        return f"GRBL {state} at {pos:.2f} deg"
    if part == "relay":
        on = [n for n, v in dev.states().items() if v]
        return f"board {dev.serial}, {dev.channels} relays, on: {', '.join(on) or 'none'}"
    if part == "odometry":
        deadline = time.monotonic() + 2.0  # WBSD is broadcast every 100 ms
        while dev.last_update_ns is None and time.monotonic() < deadline:
            time.sleep(0.02)
        dev.check()
        return f"{dev.speed_m_s or 0.0:.2f} m/s {dev.direction}, {dev.distance_m:.2f} m travelled"
    if part == "light_sensor":
        return f"{dev.read_lux(auto=True):.0f} lx"
    if part == "usb":
        missing = dev.missing()
        if missing:
            raise _Missing(f"missing: {', '.join(missing)}")
        return f"all {len(dev.expected)} present"
    raise KeyError(part)


class _Missing(Exception):
    pass


def check_part(part: str, cfg: RigConfig, sim) -> Check:
    """Open, ask, close; any failure becomes a row saying why, never an exception."""
    s = cfg[section_of(part)]
    dev = None
    try:
        dev = open_part(part, cfg, sim)
        detail, ok = _describe(part, dev), True
    except Exception as e:  # a doctor reports every failure, whatever its type
        detail, ok = (str(e).splitlines() or [type(e).__name__])[0], False
    finally:
        close: Callable | None = getattr(dev, "close", None)
        if close:
            try:
                close()
            except Exception:
                pass
    return Check(part, s["backend"], link_of(cfg, part), ok, detail)
