"""Evaluation only: a measured organ sequence against hand measurements (ROMI's measures.json).

The measured sequence may start or end an organ or a few off the hand one (an organ missed, or one the hand
did not count), so the two are compared at every shift of at most ``max_shift`` organs and the shift with
the lowest sum of the two errors, each as a share of what a constant guess scores, is taken.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def read_measures(path: str | Path) -> tuple[list[float], list[float]]:
    """(angles in degrees, internodes in mm) of a measures.json; angles in radians are converted (ROMI's
    evaluation detects the unit the same way: no angle above 2 pi means radians)."""
    m = json.loads(Path(path).read_text())
    angles = [float(a) for a in m["angles"]]
    if max(angles) <= 2 * math.pi + 1e-9:
        angles = [math.degrees(a) for a in angles]
    return angles, [float(d) for d in m["internodes"]]


def circular_difference(a, b) -> np.ndarray:
    d = np.abs(np.asarray(a, float) - np.asarray(b, float)) % 360.0
    return np.minimum(d, 360.0 - d)


def _constant_errors(angles, internodes) -> tuple[float, float]:
    """The errors of the best constant guess (the circular median angle, the median internode)."""
    grid = np.arange(0, 360, 1.0)
    a = min(float(np.mean(circular_difference(angles, g))) for g in grid)
    d = float(np.mean(np.abs(np.asarray(internodes) - np.median(internodes))))
    return a, d


def score(angles_deg, internodes_mm, truth_angles_deg, truth_internodes_mm, max_shift: int = 3) -> dict:
    """Angle MAE (deg, circular), internode MAE (mm), the shift taken (measured index - hand index), the
    organs compared and the number of angles found."""
    ca, cd = _constant_errors(truth_angles_deg, truth_internodes_mm)
    best = None
    for shift in range(-max_shift, max_shift + 1):
        pairs = [(i + shift, i) for i in range(len(truth_angles_deg)) if 0 <= i + shift < len(angles_deg)]
        if not pairs:
            continue
        m, h = zip(*pairs)
        ae = float(np.mean(circular_difference(np.asarray(angles_deg)[list(m)], np.asarray(truth_angles_deg)[list(h)])))
        de = float(np.mean(np.abs(np.asarray(internodes_mm)[list(m)] - np.asarray(truth_internodes_mm)[list(h)])))
        cost = ae / ca + de / cd
        if best is None or cost < best["cost"]:
            best = {"cost": cost, "angle_mae_deg": ae, "internode_mae_mm": de, "shift": shift, "compared": len(pairs)}
    if best is None:
        return {"angle_mae_deg": float("nan"), "internode_mae_mm": float("nan"), "shift": 0, "compared": 0,
                "angles_found": len(angles_deg), "constant_angle_mae_deg": ca, "constant_internode_mae_mm": cd}
    best.pop("cost")
    return {**best, "angles_found": len(angles_deg), "constant_angle_mae_deg": ca, "constant_internode_mae_mm": cd}
