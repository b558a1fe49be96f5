"""What every analysis kind returns and writes: the traits table and, for simulated logs, the truth table.

truth.csv has one row per (sample, trait) that both the measurement and the
simulator's truth have: ``sample, trait, measured, truth, abs_error, rel_error``.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Result:
    traits: list  # analysis.traits.Trait rows
    truth_rows: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)  # step -> list of seconds
    pairs: int = 0
    diagnostics: dict = field(default_factory=dict)


def truth_rows(measured: list, truth: dict[str, dict[str, float]]) -> list[dict]:
    """Rows pairing each measured trait with the truth of the same sample and trait (truth: sample -> trait -> value)."""
    rows = []
    for tr in measured:
        t = truth.get(tr.sample, {}).get(tr.trait)
        if t is None:
            continue
        t = float(t)
        err = tr.value - t
        rows.append({"sample": tr.sample, "trait": tr.trait, "measured": tr.value, "truth": t, "abs_error": abs(err),
                     "rel_error": abs(err) / abs(t) if t else float("nan")})
    return rows


def write_truth_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sample", "trait", "measured", "truth", "abs_error", "rel_error"])
        for r in rows:
            w.writerow([r["sample"], r["trait"], f"{r['measured']:.6g}", f"{r['truth']:.6g}", f"{r['abs_error']:.6g}",
                        f"{r['rel_error']:.6g}"])


def tick(timings: dict, name: str, t0: float) -> float:
    """Append the seconds since ``t0`` to ``timings[name]`` (a step's time per pair, ``Result.timings``); now."""
    t1 = time.perf_counter()
    timings.setdefault(name, []).append(t1 - t0)
    return t1
