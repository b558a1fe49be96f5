"""The USB devices the rig expects: `[usb]`, checked on the real bus through libusb, or on the twin's bus."""

from __future__ import annotations

from ...drivers.errors import DeviceError
from ..fields import NAME, Field
from . import Backend, Part


def _usb_devices(devices: list) -> bool:
    def ok(d):
        return (isinstance(d, dict) and set(d) <= {"name", "vid", "pid", "serial"}
                and isinstance(d.get("name"), str) and NAME.match(d["name"])
                and all(isinstance(d.get(k), int) and 0 <= d[k] <= 0xFFFF for k in ("vid", "pid"))
                and isinstance(d.get("serial", ""), str))
    return all(ok(d) for d in devices) and len({d["name"] for d in devices}) == len(devices)


def _open(section: dict, backend):
    from ...drivers.usb_inventory import UsbInventory

    return UsbInventory(section["devices"], backend=backend)


def describe(device: str, dev) -> str:
    missing = dev.missing()
    if missing:
        raise DeviceError(f"missing: {', '.join(missing)}")
    return f"all {len(dev.expected)} present"


def _start_twin(sim, config) -> None:
    from hil_sim.usb_twin import UsbTwinBackend, UsbTwinDevice

    sim.usb_backend = UsbTwinBackend([
        UsbTwinDevice(d["vid"], d["pid"], d.get("serial") or None, "phenorig sim", d["name"],
                      bus=1, address=i + 2, port_numbers=(i + 1,))
        for i, d in enumerate(config["usb"]["devices"])])


PART = Part(
    name="usb",
    summary="The USB devices the rig expects to find (`phenorig doctor` reports missing ones).",
    describe=describe,
    fields={"devices": Field(list, [], _usb_devices,
                             "a list of {name, vid, pid, serial} tables with distinct lower_case names")},
    backends=(
        Backend("usb", "sim", lambda d, s, sim: _open(s, sim.usb_backend), start_twin=_start_twin),
        Backend("usb", "libusb", lambda d, s, sim: _open(s, None), lambda d, s: f"{len(s['devices'])} devices"),
    ),
)
