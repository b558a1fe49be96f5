"""The row analysis's tracking and selection on recorded passes, in seconds: each pass's pairs are processed once
and kept, so variants of the settings that act after the pairs (RowSettings' track_tolerance_m, leaf_merge_m,
views_skip_highest, leaf_top_max_rise) are compared on the same pair results instead of on new recordings, whose
pairs' positions and instants differ (the row bench's figures move by about 0.6 point between recordings).

  .venv/bin/python -m tests.bench.row_reselect LOGS --seeds 100-119 [--set leaf_top_max_rise=-1 ...] [--cache DIR]

LOGS holds seed_<n>.mcap (bench_row keeps them with PHENORIG_BENCH_ROW_LOGS=LOGS). The cache (default
LOGS/pairs-cache) holds the pair results of the code and default settings that made them: delete it after changing
how a pair is processed. ``--set`` acts on tracking and selection only.
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
from pathlib import Path

import numpy as np

from protocol.errors import UserError


def pair_results(log: Path, cache: Path) -> tuple[list, list, dict, object]:
    """(pair results, odometry offsets, per-pair truth) of one recorded pass, processed once and then read back."""
    from analysis.row import analyze as ra
    from analysis.row.settings import RowSettings
    from analysis.logread import LogReader
    from analysis.pairpool import analysed_pairs

    kept = cache / (log.stem + ".pkl")
    if kept.exists():
        with open(kept, "rb") as f:
            return pickle.load(f)
    reader = LogReader(log)
    calibration = reader.info().calibration  # a LogError (one line) for a file that is not a readable log
    records, truths = ra.read_pass_records(log)
    settings = RowSettings()
    job = (calibration, settings, ra.keypoint_source(settings), {})
    results, offsets = [], []
    for pair, r in analysed_pairs(ra.RowPairJob, job, reader.pairs(), None, {}):
        results.append(r)
        offsets.append(float(records.get(pair.sequence, {}).get("distance_m", 0.0)))
    cache.mkdir(parents=True, exist_ok=True)
    with open(kept, "wb") as f:
        pickle.dump((results, offsets, truths, calibration), f)
    return results, offsets, truths, calibration


def truth_rows(results, offsets, truths, calibration, settings) -> list[dict]:
    """Measured against truth, per sample and trait, as `phenorig analyze` would write truth.csv."""
    from analysis.row import selection, truth as row_truth
    from analysis.results import truth_rows as pair_up
    from analysis.stereo import Rectifier

    _, measured, sources = selection.select_pass(results, offsets, "", settings)
    truth, _ = row_truth.truth_of(results, sources, truths, Rectifier.from_calibration(calibration))
    return pair_up(measured, truth)


def summary(rows: list[dict]) -> dict[str, float]:
    """The row bench's headline errors: plant height MAPE (%), leaf angle MAE (deg), node height and stem diameter
    MAE (mm)."""
    by: dict[str, list] = {}
    for r in rows:
        by.setdefault(r["trait"], []).append((r["measured"], r["truth"]))
    out = {}
    for trait, key, scale in (("plant_height", "plant_height_mape_pct", None), ("leaf_angle", "leaf_angle_mae_deg", 1),
                              ("node_height", "node_height_mae_mm", 1000), ("stem_diameter", "stem_diameter_mae_mm", 1000)):
        if trait in by:
            m, t = np.array(by[trait]).T
            out[key] = float(100 * np.mean(np.abs(m - t) / t) if scale is None else scale * np.mean(np.abs(m - t)))
    out["plants"] = len(by.get("plant_height", []))
    return out


def seed_list(text: str) -> list[int]:
    """'100-119' or '0,3,5-7'."""
    seeds = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        seeds += list(range(int(a), int(b or a) + 1))
    return seeds


def settings_with(pairs: list[str]):
    from analysis.row.settings import RowSettings

    s = RowSettings()
    names = {f.name for f in dataclasses.fields(s)}
    values = {}
    for item in pairs:
        name, _, value = item.partition("=")
        if name not in names:
            raise SystemExit(f"row_reselect: RowSettings has no setting {name!r}")
        default = getattr(s, name)
        try:
            values[name] = value == "true" if isinstance(default, bool) else type(default)(value)
        except ValueError:
            raise SystemExit(f"row_reselect: {name} takes a {type(default).__name__}, not {value!r}") from None
    return dataclasses.replace(s, **values)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.bench.row_reselect", description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", type=Path)
    ap.add_argument("--seeds", required=True, type=seed_list)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--cache", type=Path)
    args = ap.parse_args(argv)
    settings = settings_with(args.set)
    cache = args.cache or args.logs / "pairs-cache"
    rows = []
    for seed in args.seeds:
        log = args.logs / f"seed_{seed}.mcap"
        if not log.exists():
            raise SystemExit(f"row_reselect: no {log}")
        try:
            seed_rows = truth_rows(*pair_results(log, cache), settings)
        except UserError as e:
            raise SystemExit(f"row_reselect: {e}") from None
        rows += seed_rows
        print(f"seed {seed}: " + ", ".join(f"{k} {v:.4g}" for k, v in summary(seed_rows).items()), flush=True)
    print("all: " + ", ".join(f"{k} {v:.4g}" for k, v in summary(rows).items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
