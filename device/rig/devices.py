"""Each device of a rig through the part registry: how to open its driver, where its link is, how to check it.

`Rig` opens them all for a session; `phenorig doctor` opens and checks each in
turn, so one broken device does not hide the state of the others. A `sim`
backend opens the same driver on the far end its twin provides (`SimRig`).
What each part does is its spec's business (`device/rig/parts/`); this module
only walks the registry.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from . import parts
from .config import RigConfig


def all_devices() -> tuple[str, ...]:
    """Every device name the registered parts open, in the order they are opened and reported."""
    return tuple(d for p in parts.parts() for d in p.device_names)


def section_of(device: str) -> str:
    return parts.part_of(device).name


def configured_parts(cfg: RigConfig) -> list[str]:
    """The devices this configuration has (every part whose backend is not `none`)."""
    return [d for p in parts.parts() if cfg[p.name]["backend"] != parts.NONE for d in p.device_names]


def _backend(cfg: RigConfig, device: str) -> tuple[parts.Part, parts.Backend, dict]:
    part = parts.part_of(device)
    section = cfg[part.name]
    return part, parts.backend(part.name, section["backend"]), section


def link_of(cfg: RigConfig, device: str) -> str:
    """Where the device is, as the operator would look for it."""
    _, backend, section = _backend(cfg, device)
    return backend.link(device, section)


def open_part(device: str, cfg: RigConfig, sim) -> Any:
    """The opened driver of one device; `sim` is the SimRig holding the twins (None for a real rig)."""
    _, backend, section = _backend(cfg, device)
    return backend.open(device, section, sim)


def describe(device: str, cfg: RigConfig, driver) -> str:
    """What the device says about itself: the proof that it answers."""
    part, backend, _ = _backend(cfg, device)
    return (backend.describe or part.describe)(device, driver)


@dataclass
class Check:
    part: str
    backend: str
    link: str
    ok: bool
    detail: str


def check_part(device: str, cfg: RigConfig, sim) -> Check:
    """Open, ask, close; any failure becomes a row saying why, never an exception."""
    dev = None
    try:
        dev = open_part(device, cfg, sim)
        detail, ok = describe(device, cfg, dev), True
    except Exception as e:  # a doctor reports every failure, whatever its type
        detail, ok = (str(e).splitlines() or [type(e).__name__])[0], False
    finally:
        close: Callable | None = getattr(dev, "close", None)
        if close:
            try:
                close()
            except Exception:
                pass
    return Check(device, cfg[section_of(device)]["backend"], link_of(cfg, device), ok, detail)
