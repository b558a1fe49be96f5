"""The registry of rig parts: each kind of part is one `Part`, each way to reach it one `Backend`.

In the manner of python-can's interface registry. A `Part` is a section of the
rig configuration (its fields, the devices it opens, how `doctor` describes an
opened device); a `Backend` is one value of that section's `backend` field
(its own fields, how it opens the driver on a real link or on its twin, how
the link reads in `doctor`, what its configuration must hold). phenorig's own
specs are listed in BUILTIN as ``module:attribute``; another package adds
parts or backends of existing parts through the entry point group
``phenorig.parts``, each entry point naming a Part, a Backend or a list of
them. The configuration schema, the rig, the simulated rig and `doctor` all
iterate over the registry, so a new part is its own module (and its twin).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, Callable

from protocol.errors import UserError

from ..fields import Field, choice

ENTRY_POINT_GROUP = "phenorig.parts"

# In configuration, `doctor` and opening order.
BUILTIN = (
    "device.rig.parts.cameras:PART",
    "device.cameras.uvc:BACKEND",
    "device.rig.parts.trigger:PART",
    "device.rig.parts.turntable:PART",
    "device.rig.parts.relay:PART",
    "device.rig.parts.odometry:PART",
    "device.rig.parts.light_sensor:PART",
    "device.rig.parts.usb:PART",
)

NONE = "none"  # the backend of a part this rig does not have


class PartError(UserError, ValueError):
    """A part or backend that cannot be registered; the message names it and where it came from."""


def twin_link(device: str, section: dict) -> str:
    return "twin"


@dataclass(frozen=True)
class Backend:
    """One way to reach a part: `open(device, section, sim)` returns the opened driver; `sim` is the SimRig
    (None on a rig without twins). The twin backend is named `sim` and also has `start_twin(sim, config)`,
    which starts its far end in the SimRig before any driver opens."""

    part: str
    name: str
    open: Callable[[str, dict, Any], Any]
    link: Callable[[str, dict], str] = twin_link
    fields: dict = field(default_factory=dict)
    check: Callable[[dict], str | None] | None = None  # what the section lacks for this backend, else None
    describe: Callable[[str, Any], str] | None = None  # instead of the part's
    start_twin: Callable[[Any, Any], None] | None = None
    requires: dict[str, str] = field(default_factory=dict)  # other parts' backends it works with only


@dataclass(frozen=True)
class Part:
    """A section of the rig configuration and the devices it opens (`devices`, default: one named as the
    section). `describe(device, driver)` is what `doctor` shows: the proof that the device answers."""

    name: str
    summary: str
    describe: Callable[[str, Any], str]
    fields: dict = field(default_factory=dict)
    backends: tuple[Backend, ...] = ()
    devices: tuple[str, ...] = ()
    default: str = "sim"
    optional: bool = True  # `backend = "none"` allowed

    @property
    def device_names(self) -> tuple[str, ...]:
        return self.devices or (self.name,)


_parts: dict[str, Part] = {}
_backends: dict[str, dict[str, Backend]] = {}
_origin: dict[tuple[str, str], str] = {}
_loaded = False


def register(spec: Part | Backend, origin: str = "") -> None:
    """Add a part (with its backends) or a backend of a registered part; a name taken twice is refused.

    For code that runs before `device.rig.config` is first imported (its SCHEMA is built then); another
    package registers through the entry point group instead."""
    _load()
    _register(spec, origin)


def _register(spec: Part | Backend, origin: str) -> None:
    if isinstance(spec, Part):
        if spec.name in _parts:
            raise PartError(f"part [{spec.name}] from {origin or 'register()'} is already registered "
                            f"by {_origin[(spec.name, '')]}")
        _parts[spec.name] = spec
        _backends.setdefault(spec.name, {})
        _origin[(spec.name, "")] = origin or "register()"
        for b in spec.backends:
            _register(b, origin)
    elif isinstance(spec, Backend):
        if spec.part not in _parts:
            raise PartError(f"backend '{spec.name}' from {origin or 'register()'}: no part [{spec.part}] "
                            f"(known: {', '.join(_parts)})")
        if spec.name == NONE or spec.name in _backends[spec.part]:
            raise PartError(f"backend '{spec.name}' of [{spec.part}] from {origin or 'register()'} is already "
                            f"registered by {_origin.get((spec.part, spec.name), 'phenorig')}")
        _backends[spec.part][spec.name] = spec
        _origin[(spec.part, spec.name)] = origin or "register()"
    else:
        raise PartError(f"{origin or 'register()'}: {spec!r} is neither a Part nor a Backend")


def _load_object(ref: str, origin: str):
    module, _, attr = ref.partition(":")
    try:
        obj = importlib.import_module(module)
        for name in attr.split("."):
            obj = getattr(obj, name)
    except Exception as e:  # a part package that fails to import is named, whatever the failure
        raise PartError(f"{origin}: cannot load {ref} ({type(e).__name__}: {e})") from None
    return obj


def _register_all(obj, origin: str) -> None:
    for spec in obj if isinstance(obj, (list, tuple)) else [obj]:
        _register(spec, origin)


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    try:
        _load_all()
    except BaseException:
        _parts.clear()
        _backends.clear()
        _origin.clear()
        _loaded = False
        raise


def _load_all() -> None:
    for ref in BUILTIN:
        _register_all(_load_object(ref, ref), ref)
    found = sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda ep: ep.name)
    # parts before backends, so a package may extend a part another package adds
    loaded = [(ep, _load_object(ep.value, f"entry point {ENTRY_POINT_GROUP} '{ep.name}'")) for ep in found]
    loaded.sort(key=lambda item: not isinstance(item[1], Part))
    for ep, obj in loaded:
        _register_all(obj, f"entry point {ENTRY_POINT_GROUP} '{ep.name}' ({ep.value})")


def parts() -> list[Part]:
    """Every registered part, in registration order."""
    _load()
    return list(_parts.values())


def backends(part: str) -> dict[str, Backend]:
    _load()
    return dict(_backends[part])


def backend(part: str, name: str) -> Backend:
    """The backend `name` of `part` (KeyError naming both if there is none)."""
    _load()
    try:
        return _backends[part][name]
    except KeyError:
        raise KeyError(f"[{part}] has no backend {name!r}") from None


def part_of(device: str) -> Part:
    """The part a device name (camera_left, trigger, ...) belongs to."""
    for p in parts():
        if device in p.device_names:
            return p
    raise KeyError(f"no part opens a device named {device!r}")


def _merge(into: dict, more: dict, where: str) -> None:
    for key, f in more.items():
        if isinstance(f, dict) and isinstance(into.get(key), dict):
            _merge(into[key], f, f"{where}.{key}")
        elif key in into and into[key] != f:
            raise PartError(f"[{where}] {key}: declared twice, differently, by the part and a backend")
        else:
            into[key] = dict(f) if isinstance(f, dict) else f


def schema() -> dict[str, dict[str, Any]]:
    """Each part's configuration fields: `backend` (the default first, `none` if the part may be absent),
    the part's own fields, then each backend's."""
    out = {}
    for p in parts():
        names = [p.default] + [n for n in backends(p.name) if n != p.default]
        if p.optional and NONE not in names:
            names.append(NONE)
        spec: dict[str, Any] = {"backend": choice(*names)}
        _merge(spec, {k: (dict(v) if isinstance(v, dict) else v) for k, v in p.fields.items()}, p.name)
        for b in backends(p.name).values():
            _merge(spec, b.fields, p.name)
        out[p.name] = spec
    return out


def needs(part: str, backend_name: str, *fields: str) -> Callable[[dict], str | None]:
    """A check: the backend needs at least one of fields to be set."""
    def check(section: dict) -> str | None:
        if not any(section[f] for f in fields):
            return f"[{part}] backend '{backend_name}' needs {' or '.join(fields)}"
        return None
    return check


__all__ = ["Backend", "Field", "Part", "PartError", "backend", "backends", "needs", "part_of", "parts",
           "register", "schema", "twin_link", "ENTRY_POINT_GROUP"]
