"""`phenorig analyze`: one log in, traits out.

The log's kind (from its session, or ``--kind``) picks the analysis, each in a package of its own through
KINDS; this module checks the log (damage, the inputs the kind needs), builds the kind's settings, writes
them beside the traits and hands the log over.
"""

from __future__ import annotations

import sys
from pathlib import Path


from protocol.errors import UserError
from protocol.outpath import check_output

from .logdamage import DAMAGED_CSV, read_damaged
from .logread import LogDamaged, LogError, LogReader
from .results import Result


# What a log shows -> the module whose analyze_log(reader, info, out, rrd) -> Result handles it.
KINDS = {
    "turntable": "analysis.turntable.analyze:analyze_log",  # paper 004: one plant, views merged by turntable angle
    "canopy": "analysis.canopy.analyze:analyze_log",  # paper 000: nadir pairs over a plot, traits per pair
    "row": "analysis.row.analyze:analyze_log",  # papers 001/002: side view along a row, traits per plant
    "seedling": "analysis.seedling.analyze:analyze_log",  # paper 003: seedlings from above, traits per plant/leaf
    "multiview": "analysis.multiview.analyze:analyze_log",  # a camera moved around the plant (ROMI): carved, organs
}
# Kinds a log can record that no analysis handles yet, and what to do with such a log instead
NOT_ANALYSED: dict[str, str] = {}
PAIR_PARALLEL_KINDS = ("canopy", "row", "seedling", "turntable")  # their analyze_log takes workers=
_SIM_SCENE_KIND = {"turntable": "turntable", "field": "row", "canopy": "canopy", "seedling": "seedling"}


def detect_kind(info) -> str:
    """The analysis a log needs, from its session config; a log without one (imported pairs) is a canopy."""
    import tomllib

    try:
        cfg = tomllib.loads(info.session.get("config", ""))
    except tomllib.TOMLDecodeError:
        cfg = {}
    if info.session.get("kind"):
        return info.session["kind"]
    cameras_sim = cfg.get("cameras", {}).get("backend") == "sim"
    if cameras_sim and "sim" in cfg:
        return _SIM_SCENE_KIND.get(cfg["sim"].get("scene", "turntable"), "turntable")
    if cameras_sim:
        return "turntable"
    return "turntable" if cfg.get("plan", {}).get("mode") == "turntable" else "canopy"


def analyze(log: str | Path, out: str | Path, settings=None, rrd: bool = True, kind: str = "auto",
            workers: int | None = None, settings_values: dict | None = None, allow_damaged: bool = False) -> Result:
    """Traits of one log into OUT (traits.csv, truth.csv where the log has simulator truth, and the
    settings in force as settings.toml).

    ``settings``: the kind's settings dataclass; else built from ``settings_values`` ({kind: {name:
    value}}, analysis.settings) over the kind's defaults. ``workers``: processes for the kinds whose
    pairs are analysed one by one (canopy, row, seedling, turntable; analysis.pairpool), default every core; 1
    keeps everything in this process (batch's workers). A log with damaged chunks is a LogDamaged error
    naming the lost pairs, unless ``allow_damaged``: then its intact pairs are analysed and the lost ones
    listed in OUT/damaged.csv."""
    import importlib

    from . import inputs
    from . import settings as user_settings

    reader = LogReader(log, allow_damaged=allow_damaged)
    try:
        damage = reader.check()  # first: info() then comes from the intact records only
    except LogDamaged as e:
        raise LogDamaged(f"{e}; --allow-damaged analyses the intact pairs") from None
    info = reader.info()
    out = Path(out)
    kind = detect_kind(info) if kind == "auto" else kind
    if kind in NOT_ANALYSED:
        raise LogError(f"{reader.path}: no analysis of {kind} logs yet ({NOT_ANALYSED[kind]})")
    if kind not in KINDS:
        raise LogError(f"{reader.path}: unknown analysis kind '{kind}' (known: {', '.join(KINDS)})")
    if settings is None:
        settings = user_settings.build(kind, (settings_values or {}).get(kind))
    elif not isinstance(settings, user_settings.settings_class(kind)):
        raise TypeError(f"a {kind} analysis takes {user_settings.KINDS[kind]}, not {type(settings).__name__}")
    inputs.check(reader, info, kind)
    out.mkdir(parents=True, exist_ok=True)
    if damage.damaged:
        damage.write_csv(out)
    elif (out / DAMAGED_CSV).is_file():
        (out / DAMAGED_CSV).unlink()  # an earlier analysis's, of a log since mended
    (out / "settings.toml").write_text(user_settings.to_toml(kind, settings))
    module, func = KINDS[kind].split(":")
    extra = {"workers": workers} if kind in PAIR_PARALLEL_KINDS else {}
    return getattr(importlib.import_module(module), func)(reader, info, out, rrd=rrd, settings=settings, **extra)


OUTPUT_FILES = ("traits.csv", "truth.csv", "cloud.ply", "analysis.rrd", "settings.toml", DAMAGED_CSV)


def main(args) -> int:
    """`phenorig analyze LOG --out DIR [--force] [--allow-damaged] [--settings FILE.toml] [--set KIND.NAME=VALUE]...`, or
    `phenorig analyze --print-settings --kind K`."""
    from . import settings as user_settings

    kind = getattr(args, "kind", "auto")
    if getattr(args, "print_settings", False):
        if kind == "auto":
            raise UserError(f"--print-settings needs --kind ({', '.join(KINDS)})")
        print(user_settings.print_settings(kind), end="")
        return 0
    if not args.log or not args.out:
        raise UserError("a LOG and --out DIR are needed (or --print-settings --kind K)")
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    set_items = list(getattr(args, "set", None) or [])
    if getattr(args, "keypoints", None):
        set_items.append(f"row.keypoints={args.keypoints}")
    values = user_settings.gather(getattr(args, "settings", None), set_items)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: is a file, not a folder; --out names the folder the analysis writes into")
    for name in OUTPUT_FILES:  # an earlier analysis is replaced only when asked; a FIFO or device never
        check_output(out / name, inputs=[args.log], force=getattr(args, "force", False))
    allow = getattr(args, "allow_damaged", False)
    res = analyze(args.log, out, rrd=not args.no_rrd, kind=kind, workers=workers, settings_values=values,
                  allow_damaged=allow)
    if allow and (out / DAMAGED_CSV).is_file():
        print(f"phenorig analyze: warning: {args.log} is damaged: {len(read_damaged(out))} pairs lost, listed in "
              f"{out / DAMAGED_CSV}", file=sys.stderr)
    print(f"analysed {res.pairs} pairs of {args.log} -> {args.out}/traits.csv")
    return 0
