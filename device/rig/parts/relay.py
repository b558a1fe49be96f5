"""The relay board that switches the projectors and the LED supply: `[relay]`, a USB HID board, or its twin."""

from __future__ import annotations

from ..fields import NAME, Field
from . import Backend, Part, needs

TWIN_SERIAL = "PHNR1"


def _relay_names(names: dict) -> bool:
    return (all(isinstance(k, str) and NAME.match(k) for k in names)
            and all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 8 for v in names.values())
            and len(set(names.values())) == len(names))


def describe(device: str, dev) -> str:
    on = [n for n, v in dev.states().items() if v]
    return f"board {dev.serial}, {dev.channels} relays, on: {', '.join(on) or 'none'}"


def _open_sim(device: str, section: dict, sim):
    from ...drivers.hid_relay import HidRelay

    return HidRelay(serial=sim.relay_serial, names=section["names"], device_factory=sim.hid_bus.device,
                    enumerate_fn=sim.hid_bus.enumerate)


def _open_hid(device: str, section: dict, sim):
    from ...drivers.hid_relay import HidRelay

    return HidRelay(serial=section["serial"] or None, path=section["path"] or None, names=section["names"])


def _check_sim(section: dict) -> str | None:
    too_high = [n for n, ch in section["names"].items() if ch > section["channels"]]
    if too_high:
        return (f"[relay] names: '{too_high[0]}' is on channel {section['names'][too_high[0]]} "
                f"but the board has {section['channels']}")
    return None


def _start_twin(sim, config) -> None:
    from hil_sim.hid_relay_twin import HidRelayTwin, TwinBus

    sim.relay_serial = TWIN_SERIAL
    sim.hid_bus = TwinBus([HidRelayTwin(TWIN_SERIAL, channels=config["relay"]["channels"])])


PART = Part(
    name="relay",
    summary="The USB HID relay board that switches the projectors and the LED supply.",
    describe=describe,
    fields={
        "names": Field(dict, {"projector_top": 1, "projector_side": 2, "led_supply": 3, "strobe_power": 4},
                       _relay_names, "a table of relay names (lower_case) to distinct channels 1 .. 8"),
    },
    backends=(
        Backend("relay", "sim", _open_sim, start_twin=_start_twin, check=_check_sim, fields={
            "channels": Field(int, 4, lambda v: v in (1, 2, 4, 8), "1, 2, 4 or 8 (twin)"),
        }),
        Backend("relay", "hid", _open_hid, lambda d, s: f"serial {s['serial']}" if s["serial"] else s["path"],
                check=needs("relay", "hid", "serial", "path"), fields={
                    "serial": Field(str, "", None, "the board serial inside its feature report (hid)"),
                    "path": Field(str, "", None, "a hidraw path (hid)"),
                }),
    ),
)
