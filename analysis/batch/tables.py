"""The batch's outputs: per-log and combined CSV/Parquet tables and the per-trait histograms."""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Iterable
from pathlib import Path

from ..logdamage import DAMAGED_CSV

TRAIT_COLUMNS = ("sample", "trait", "value", "unit", "method")
TRUTH_COLUMNS = ("sample", "trait", "measured", "truth", "abs_error", "rel_error")


def write_log_tables(out_dir: Path, record: dict) -> None:
    """traits.csv / truth.csv of a log in DIR/logs/<name>, when its worker wrote them elsewhere (a Dask node)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (out_dir / "traits.csv").is_file():
        write_csv(out_dir / "traits.csv", TRAIT_COLUMNS, record["traits"])
    if record["truth"] and not (out_dir / "truth.csv").is_file():
        write_csv(out_dir / "truth.csv", TRUTH_COLUMNS, record["truth"])
    if record.get("damaged") and not (out_dir / DAMAGED_CSV).is_file():
        write_csv(out_dir / DAMAGED_CSV, ("pair", "reason"), record["damaged"])


def _fmt(v) -> str:
    return repr(float(v)) if isinstance(v, float) else str(v)


def write_csv(path: Path, columns: Iterable[str], rows: Iterable[Iterable]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(v) for v in r])
    os.replace(tmp, path)



def write_tables(out: Path, trait_rows: list[list], truth_rows: list[list]) -> None:
    """results.csv/.parquet always; truth.csv/.parquet when any log had simulator truth."""
    write_csv(out / "results.csv", ("log", *TRAIT_COLUMNS), trait_rows)
    _write_parquet(out / "results.parquet", ("log", *TRAIT_COLUMNS), trait_rows, floats={"value"})
    truth_cols = ("log", *TRUTH_COLUMNS)
    if truth_rows:
        write_csv(out / "truth.csv", truth_cols, truth_rows)
        _write_parquet(out / "truth.parquet", truth_cols, truth_rows,
                       floats={"measured", "truth", "abs_error", "rel_error"})
    else:
        for name in ("truth.csv", "truth.parquet"):
            (out / name).unlink(missing_ok=True)


def _write_parquet(path: Path, columns: tuple[str, ...], rows: list[list], floats: set[str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema([(c, pa.float64() if c in floats else pa.string()) for c in columns])
    table = pa.table({c: [r[i] for r in rows] for i, c in enumerate(columns)}, schema=schema)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def _level(sample: str) -> str:
    """'' for a whole sample (plant, pair_0003), 'leaf' for plant/leaf_02: per-leaf rows get their own plot."""
    if "/" not in sample:
        return ""
    return re.sub(r"[_\d]+$", "", sample.rsplit("/", 1)[1]) or "part"


def write_plots(plots_dir: Path, trait_rows: list[list]) -> list[Path]:
    """One histogram per trait (and per sample level) over every sample of the batch."""
    import math

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    groups: dict[tuple[str, str, str], list[float]] = {}
    logs: dict[tuple[str, str, str], set] = {}
    for log, sample, trait, value, unit, _ in trait_rows:
        if not math.isfinite(value):
            continue
        key = (trait, _level(sample), unit)
        groups.setdefault(key, []).append(value)
        logs.setdefault(key, set()).add(log)
    units: dict[tuple[str, str], int] = {}
    for trait, level, _ in groups:
        units[(trait, level)] = units.get((trait, level), 0) + 1
    plots_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for (trait, level, unit), values in sorted(groups.items()):
        name = trait + (f".per_{level}" if level else "") + (f".{unit}" if units[(trait, level)] > 1 else "")
        fig = Figure(figsize=(6, 4), dpi=100)
        fig.subplots_adjust(left=0.12, right=0.96, bottom=0.14, top=0.9)  # tight_layout's look, for less
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        ax.hist(values, bins=max(5, min(30, len(values) // 2)), color="#4a8c3a", edgecolor="white")
        ax.set_xlabel(f"{trait} ({unit})")
        ax.set_ylabel("count")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(f"{trait}{' per ' + level if level else ''}: {len(values)} values from "
                     f"{len(logs[(trait, level, unit)])} logs")
        path = plots_dir / f"{re.sub(r'[^A-Za-z0-9._-]+', '_', name)}.png"
        fig.savefig(path)
        written.append(path)
    for old in plots_dir.glob("*.png"):  # plots of traits no longer in the table
        if old not in written:
            old.unlink()
    return written
