"""Analysis settings a user can set: ``--settings FILE.toml``, ``--set KIND.NAME=VALUE``, ``--print-settings``.

Every analysis kind has one settings dataclass (KINDS). A settings file holds one table per kind
(``[row]``, ``[canopy]``, ...); ``--set`` overrides one setting and may be repeated. Values are
checked against the dataclass's defaults (a float setting takes a number, a tuple one a list of
the same length, an optional one also ``"none"``), and every error is one line naming the bad key
or value. A nested settings group (the turntable's ``leaf_test``) is a sub-table, or a dotted name
in ``--set`` (``turntable.leaf_test.size=1e-4``). The one-line description of each setting is the
comment beside (or just above) its field in the dataclass's source.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import json
import math
import re
import tomllib
from pathlib import Path

from protocol.errors import UserError

# kind -> "module:class" of its settings dataclass
KINDS = {
    "turntable": "analysis.turntable.settings:AnalysisSettings",
    "canopy": "analysis.canopy.settings:CanopySettings",
    "row": "analysis.row.settings:RowSettings",
    "seedling": "analysis.seedling.settings:SeedlingSettings",
    "multiview": "analysis.multiview.settings:MultiviewSettings",
}
NONE = "none"  # how an unset optional setting is written (TOML has no null)


class SettingsError(UserError, ValueError):
    """A settings file or --set that cannot be used; the message names the key or value."""


def settings_class(kind: str) -> type:
    if kind not in KINDS:
        raise SettingsError(f"unknown analysis kind '{kind}' (known: {', '.join(KINDS)})")
    module, name = KINDS[kind].split(":")
    return getattr(importlib.import_module(module), name)


def _group_fields(obj) -> dict[str, object] | None:
    """name -> default of a nested settings group (a dataclass or NamedTuple instance), else None."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        return obj._asdict()
    return None


def _comments(cls: type) -> dict[str, str]:
    """Field name -> its comment in the class's source: the one beside it, else the comment lines above it,
    with the comment-only lines that continue it below."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    above: list[str] = []
    last = None  # the previous field, if it had a comment beside it
    for line in lines:
        s = line.strip()
        if s.startswith("#"):
            above.append(s.lstrip("#").strip())
            continue
        m = re.match(r"(\w+)\s*:[^#]*?(?:#\s*(.*))?$", s)
        if m and not s.startswith(("def ", "class ", "@", '"', "'")):
            name, beside = m.group(1), m.group(2)
            # comment lines that follow a commented field and start in lower case continue its comment
            if last is not None and above and (above[0][:1].islower() or above[0][:1] in "(."):
                out[last] += " " + " ".join(above)
                above = []
            out[name] = beside.strip() if beside else " ".join(above)
            last = name if beside else None
        else:
            last = None
        above = []
    doc = inspect.getdoc(cls) or ""
    for name in re.findall(r"``(\w+)``:", doc):  # a NamedTuple group documents its fields in its docstring
        if not out.get(name):
            text = re.search(rf"``{name}``:\s*(.*?)(?:\.\s|$)", " ".join(doc.split()))
            out[name] = text.group(1) if text else ""
    return out


def describe(kind: str) -> list[tuple[str, object, str]]:
    """(name, default, comment) of every setting of a kind, nested groups' as dotted names."""
    cls = settings_class(kind)
    comments = _comments(cls)
    rows = []
    for f in dataclasses.fields(cls):
        default = _default(f)
        group = _group_fields(default)
        if group is None:
            rows.append((f.name, default, comments.get(f.name, "")))
            continue
        sub = _comments(type(default))
        for k, v in group.items():
            rows.append((f"{f.name}.{k}", v, sub.get(k) or f"{comments.get(f.name, '')} ({type(default).__name__}.{k})"))
    return rows


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[misc]


def _optional(f: dataclasses.Field) -> bool:
    return "None" in str(f.type)


def _example(annotation: str):
    """A value of the first type an optional setting's annotation names (float | None -> 0.0)."""
    first = str(annotation).split("|")[0].strip()
    return {"float": 0.0, "int": 0, "bool": False, "str": "", "tuple": ()}.get(first)


def _coerce(where: str, value, default, optional: bool, annotation: str = ""):
    """value checked and converted to the type of default (or None, for an optional setting)."""
    if optional and (value is None or (isinstance(value, str) and value.lower() == NONE)):
        return None
    ref = default if default is not None else _example(annotation)
    if ref is None:
        raise SettingsError(f"{where}: cannot be set (no default to check the value against)")
    if isinstance(ref, tuple) and default is None:  # an optional list: any length, numbers
        if not isinstance(value, (list, tuple)) or not value:
            raise SettingsError(f"{where} must be a list of numbers or \"{NONE}\", got {value!r}")
        return tuple(_coerce(f"{where}[{i}]", v, 0.0, False) for i, v in enumerate(value))
    if isinstance(ref, bool):
        if isinstance(value, bool):
            return value
        raise SettingsError(f"{where} must be true or false, got {value!r}")
    if isinstance(ref, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise SettingsError(f"{where} must be an integer, got {value!r}")
    if isinstance(ref, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        raise SettingsError(f"{where} must be a number, got {value!r}")
    if isinstance(ref, str):
        if isinstance(value, str):
            return value
        raise SettingsError(f"{where} must be a string, got {value!r}")
    if isinstance(ref, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(ref):
            raise SettingsError(f"{where} must be a list of {len(ref)} values like {list(ref)}, got {value!r}")
        return tuple(_coerce(f"{where}[{i}]", v, r, False) for i, (v, r) in enumerate(zip(value, ref)))
    raise SettingsError(f"{where}: a {type(ref).__name__} setting cannot be set")


def _parse_value(text: str):
    """A --set value: a TOML value (1, 0.5, true, [1, 2], "x"), else the bare text as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_set(items: list[str] | None) -> dict[str, dict]:
    """``KIND.NAME=VALUE`` items -> {kind: {name: value}} (names may be dotted), not yet checked."""
    out: dict[str, dict] = {}
    for item in items or []:
        key, eq, text = item.partition("=")
        kind, dot, name = key.strip().partition(".")
        if not eq or not dot or not name:
            raise SettingsError(f"--set {item!r}: expected KIND.NAME=VALUE (e.g. row.voxel_m=0.008)")
        out.setdefault(kind, {})[name.strip()] = _parse_value(text.strip())
    return out


def _flatten(table: dict, prefix: str = "") -> dict:
    flat = {}
    for k, v in table.items():
        if isinstance(v, dict):
            flat.update(_flatten(v, f"{prefix}{k}."))
        else:
            flat[f"{prefix}{k}"] = v
    return flat


def load_file(path: str | Path) -> dict[str, dict]:
    """A settings file -> {kind: {name: value}}, not yet checked against the kinds' settings."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_bytes().decode("utf-8"))
    except OSError as e:
        raise SettingsError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError:
        raise SettingsError(f"{path}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as e:
        raise SettingsError(f"{path}: not valid TOML ({e})") from None
    out = {}
    for kind, table in raw.items():
        if not isinstance(table, dict):
            raise SettingsError(f"{path}: '{kind}' must be a [{kind}] table of settings")
        out[kind] = _flatten(table)
    return out


def gather(settings_file: str | None = None, set_items: list[str] | None = None) -> dict[str, dict]:
    """The file's tables with the --set items over them, every kind's checked: {kind: {name: value}}."""
    layers = [(str(settings_file), load_file(settings_file))] if settings_file else []
    layers.append(("--set", parse_set(set_items)))
    merged: dict[str, dict] = {}
    for source, tables in layers:
        for kind, values in tables.items():
            if kind not in KINDS:
                raise SettingsError(f"{source}: unknown analysis kind [{kind}] (known: {', '.join(KINDS)})")
            build(kind, values, source)
            merged.setdefault(kind, {}).update(values)
    return merged


def build(kind: str, values: dict | None = None, source: str = "settings"):
    """The kind's settings dataclass with values (flat, dotted names for groups) over its defaults."""
    cls = settings_class(kind)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    changes: dict = {}
    groups: dict[str, dict] = {}
    for name, value in (values or {}).items():
        top, _, sub = name.partition(".")
        if top not in fields:
            raise SettingsError(f"{source}: [{kind}] has no setting '{name}' (see phenorig analyze "
                                f"--print-settings --kind {kind})")
        f = fields[top]
        default = _default(f)
        group = _group_fields(default)
        where = f"{source}: [{kind}] {name}"
        if group is None:
            if sub:
                raise SettingsError(f"{source}: [{kind}] has no setting '{name}' ({top} is not a group)")
            changes[top] = _coerce(where, value, default, _optional(f), str(f.type))
        elif not sub or sub not in group:
            raise SettingsError(f"{source}: [{kind}] has no setting '{name}' (the group {top} has "
                                f"{', '.join(f'{top}.{k}' for k in group)})")
        else:
            groups.setdefault(top, {})[sub] = _coerce(where, value, group[sub], False)
    for top, sub in groups.items():
        default = _default(fields[top])
        changes[top] = (default._replace(**sub) if hasattr(default, "_replace")
                        else dataclasses.replace(default, **sub))
    return cls(**changes)


def _toml_value(v) -> str:
    if v is None:
        return json.dumps(NONE)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if not isinstance(v, float) or math.isfinite(v) else json.dumps(str(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))


def to_toml(kind: str, settings) -> str:
    """The settings of one kind as a settings file that `--settings` reads back, with each comment."""
    comments = {name: c for name, _, c in describe(kind)}
    lines = [f"[{kind}]"]
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        group = _group_fields(value)
        items = [(f.name, value)] if group is None else [(f"{f.name}.{k}", v) for k, v in group.items()]
        for name, v in items:
            comment = comments.get(name, "")
            lines.append(f"{name} = {_toml_value(v)}" + (f"  # {comment}" if comment else ""))
    return "\n".join(lines) + "\n"


def print_settings(kind: str) -> str:
    """Every setting of a kind with its default and comment, as a settings file one can edit."""
    return to_toml(kind, build(kind))
