"""pairs.csv: one row per stereo pair, what `phenorig export` writes and `phenorig import --pairs` reads.

Columns (only ``left`` and ``right`` are required on import; an empty cell is "not recorded"):

- ``sequence``: the pair's number in the session (integer, unique; default: the row's position, from 1)
- ``time_ns``: when the pair was captured (integer ns, the rig's clock; default: the left file's mtime)
- ``left``, ``right``: the image files, relative to the CSV's own folder (empty in a dropped row)
- ``view``: the view index (turntable position; default: the row's position, from 0)
- ``turntable_angle_deg``: the turntable's angle at the capture (degrees)
- ``distance_m``: the distance travelled along the row at the capture (metres)
- ``projection``: random-dot projectors on (true / false)
- ``exposure_s_left``, ``exposure_s_right``: each camera's exposure time (seconds)
- ``gain_left``, ``gain_right``: each camera's gain (linear factor)
- ``skew_us``: the right frame's time minus the left frame's (microseconds)
- ``dropped``: true for a trigger whose pair never came whole (no file names then)
- ``world_from_left``, ``world_from_right``: the camera's pose for this pair, 16 numbers of the 4x4
  camera-optical-frame-to-world transform, row-major, metres, separated by spaces (z up; for a
  turntable, the world is the turntable frame at angle 0)
- ``bayer``: the mosaic pattern of single-channel raw images (``RGGB``); empty for RGB images
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol.errors import UserError

COLUMNS = ("sequence", "time_ns", "left", "right", "view", "turntable_angle_deg", "distance_m", "projection",
           "exposure_s_left", "exposure_s_right", "gain_left", "gain_right", "skew_us", "dropped",
           "world_from_left", "world_from_right")
RAW_COLUMNS = (*COLUMNS, "bayer")
BAYER_PATTERNS = {"RGGB": "bayer_rggb8"}  # pattern -> the log's image encoding


class PairsCsvError(UserError, ValueError):
    """A pairs CSV that cannot be imported; the message names the file, row and column."""


@dataclass
class PairRow:
    """One row of pairs.csv; None where the cell is empty."""

    left: Path | None = None
    right: Path | None = None
    sequence: int | None = None
    time_ns: int | None = None
    view: int | None = None
    turntable_angle_deg: float | None = None
    distance_m: float | None = None
    projection: bool | None = None
    exposure_s_left: float | None = None
    exposure_s_right: float | None = None
    gain_left: float | None = None
    gain_right: float | None = None
    skew_us: float | None = None
    dropped: bool = False
    world_from_left: np.ndarray | None = None
    world_from_right: np.ndarray | None = None
    bayer: str | None = None
    extra: dict = field(default_factory=dict)


def format_pose(m) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(m))


def format_float(x) -> str:
    return "" if x is None else repr(float(x))


def format_bool(x) -> str:
    return "" if x is None else ("true" if x else "false")


def _bool(text: str, where: str) -> bool:
    t = text.lower()
    if t in ("true", "1", "yes"):
        return True
    if t in ("false", "0", "no"):
        return False
    raise PairsCsvError(f"{where} must be true or false, got {text!r}")


def _float(text: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise PairsCsvError(f"{where} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise PairsCsvError(f"{where} must be a finite number, got {text!r}")
    return v


def _int(text: str, where: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise PairsCsvError(f"{where} must be an integer, got {text!r}") from None


def _pose(text: str, where: str) -> np.ndarray:
    parts = text.split()
    if len(parts) != 16:
        raise PairsCsvError(f"{where} must be 16 numbers (a 4x4 row-major, space separated), got {len(parts)}")
    m = np.array([_float(p, where) for p in parts]).reshape(4, 4)
    R = m[:3, :3]
    if (not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
            or np.linalg.det(R) < 0):
        raise PairsCsvError(f"{where} is not a rigid transform (a rotation and a translation, last row 0 0 0 1)")
    return m


PARSERS = {"sequence": _int, "time_ns": _int, "view": _int, "turntable_angle_deg": _float, "distance_m": _float,
           "projection": _bool, "exposure_s_left": _float, "exposure_s_right": _float, "gain_left": _float,
           "gain_right": _float, "skew_us": _float, "dropped": _bool, "world_from_left": _pose,
           "world_from_right": _pose}


def read_pairs_csv(path: str | Path) -> list[PairRow]:
    """The rows of a pairs CSV, file names resolved against its folder; PairsCsvError naming row and column."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise PairsCsvError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError:
        raise PairsCsvError(f"{path}: not a UTF-8 text file") from None
    reader = csv.DictReader(text.splitlines())
    header = [h.strip() for h in (reader.fieldnames or [])]
    for needed in ("left", "right"):
        if needed not in header:
            raise PairsCsvError(f"{path}: no '{needed}' column (the header is: {','.join(header) or 'empty'})")
    unknown = [h for h in header if h not in RAW_COLUMNS]
    if unknown:
        raise PairsCsvError(f"{path}: unknown column '{unknown[0]}' (known: {', '.join(RAW_COLUMNS)})")
    rows, seen = [], set()
    for i, raw in enumerate(reader, start=2):
        cells = {k.strip(): (v or "").strip() for k, v in raw.items() if k is not None}
        row = PairRow()
        for name, parse in PARSERS.items():
            if cells.get(name):
                setattr(row, name, parse(cells[name], f"{path}: line {i}: {name}"))
        for side in ("left", "right"):
            if cells.get(side):
                setattr(row, side, path.parent / cells[side])
            elif not row.dropped:
                raise PairsCsvError(f"{path}: line {i}: no {side} image (only a dropped pair has none)")
        if cells.get("bayer"):
            if cells["bayer"].upper() not in BAYER_PATTERNS:
                raise PairsCsvError(f"{path}: line {i}: bayer pattern {cells['bayer']!r} is not supported "
                                    f"(known: {', '.join(BAYER_PATTERNS)})")
            row.bayer = cells["bayer"].upper()
        if row.sequence is not None:
            if row.sequence < 1 or row.sequence in seen:
                raise PairsCsvError(f"{path}: line {i}: sequence {row.sequence} is "
                                    f"{'not positive' if row.sequence < 1 else 'repeated'}")
            seen.add(row.sequence)
        rows.append(row)
    if not rows:
        raise PairsCsvError(f"{path}: no pairs (only a header)")
    return rows


def write_pairs_csv(path: str | Path, rows: list[dict], raw: bool = False) -> None:
    """rows: column -> formatted cell (missing: empty)."""
    columns = RAW_COLUMNS if raw else COLUMNS
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([r.get(c, "") for c in columns])
