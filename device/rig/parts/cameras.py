"""The stereo pair: `[cameras]`, its simulated heads and GenICam cameras through Aravis."""

from __future__ import annotations

from ..fields import NUM, Field
from . import Backend, Part

SIDES = ("left", "right")


def side_of(device: str) -> str:
    return device.split("_", 1)[1]


def opened(cam, section: dict):
    """The camera opened and set to the configured pixel format (if one is given)."""
    cam.open()
    if section["pixel_format"]:
        cam.set_pixel_format(section["pixel_format"])
    return cam


def describe(device: str, cam) -> str:
    cam.set_trigger("software")
    cam.start()
    try:
        cam.software_trigger()
        f = cam.get_frame(5.0)
    finally:
        cam.stop()
    return f"frame {f.image.shape[1]}x{f.image.shape[0]} id {f.frame_id}{link_tallies(getattr(cam, 'counters', {}))}"


def link_tallies(counters: dict) -> str:
    """What the link cost the frame, when it cost anything: incomplete frames, re-triggers, packet resends."""
    if not any(counters.get(k) for k in ("incomplete", "retriggers", "resend_requests")):
        return ""
    return (f" ({counters.get('incomplete', 0)} incomplete, {counters.get('retriggers', 0)} re-triggered; "
            f"{counters.get('resent_packets', 0)} packets resent of {counters.get('resend_requests', 0)} "
            "resend requests)")


def _open_sim(device: str, section: dict, sim):
    from ...cameras.sim import SimCamera

    return opened(SimCamera(side_of(device), sim.world.heads[side_of(device)]), section)


def _open_aravis(device: str, section: dict, sim):
    from ...cameras.aravis import AravisCamera

    head = section[side_of(device)]
    return opened(AravisCamera(side_of(device), device_id=head["device_id"] or None, serial=head["serial"] or None,
                               address=head["address"] or None), section)


def _aravis_link(device: str, section: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in section[side_of(device)].items() if v and k in _HEAD)


def _aravis_check(section: dict) -> str | None:
    for side in SIDES:
        if not any(section[side][k] for k in _HEAD):
            return f"[cameras.{side}] backend 'aravis' needs serial, address or device_id"
    return None


_HEAD = {
    "serial": Field(str, "", None, "the camera's serial number (aravis)"),
    "address": Field(str, "", None, "the camera's IP address (aravis)"),
    "device_id": Field(str, "", None, "the Aravis device id (aravis)"),
}

PART = Part(
    name="cameras",
    summary="The stereo pair. `[cameras.left]` and `[cameras.right]` find each camera on a real link.",
    describe=describe,
    devices=tuple(f"camera_{side}" for side in SIDES),
    optional=False,
    fields={
        "exposure_s": Field(NUM, 0.0003, lambda v: 1e-6 <= v <= 1.0, "seconds in 1e-6 .. 1"),
        "gain": Field(NUM, 1.0, lambda v: 1.0 <= v <= 16.0, "a gain in 1 .. 16"),
        "frame_timeout_s": Field(NUM, 10.0, lambda v: v > 0, "seconds > 0"),
        "pixel_format": Field(str, "", None, "a GenICam pixel format such as 'RGB8' or 'BayerRG8' (empty: keep)"),
    },
    backends=(
        Backend("cameras", "sim", _open_sim, start_twin=lambda sim, config: sim.ensure_world(config)),
        Backend("cameras", "aravis", _open_aravis, _aravis_link, fields={side: dict(_HEAD) for side in SIDES},
                check=_aravis_check),
    ),
)
