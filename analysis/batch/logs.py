"""The logs of a batch: found from files, folders and globs, each named for its folders under DIR."""

from __future__ import annotations

import glob
import hashlib
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from protocol.errors import UserError


@dataclass(frozen=True)
class LogJob:
    """One log of the batch, as found on disk when the batch started."""

    path: Path  # absolute
    name: str  # folder name under DIR/logs and DIR/batch-state
    size: int
    mtime_ns: int




def find_logs(items: Iterable[str]) -> list[Path]:
    """Absolute paths of the logs named by files, folders (every *.mcap below) or globs, without repeats."""
    found: list[Path] = []
    seen: set[Path] = set()
    for item in items:
        p = Path(item)
        if p.is_dir():
            matches = sorted(x for x in p.rglob("*.mcap") if x.is_file())
            if not matches:
                raise UserError(f"{item}: the folder holds no .mcap logs")
        elif p.is_file():
            matches = [p]
        elif any(c in item for c in "*?["):
            matches = sorted(Path(m) for m in glob.glob(item, recursive=True) if Path(m).is_file())
            if not matches:
                raise UserError(f"{item}: the pattern matches no log file")
        else:
            raise UserError(f"{item}: no such log file or folder")
        for m in matches:
            r = m.resolve()
            if r not in seen:
                seen.add(r)
                found.append(r)
    return found


def log_name(path: Path) -> str:
    """Stable, unique folder name of a log: parent_stem-<8 hex of the absolute path's hash>."""
    path = Path(path).resolve()
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:8]
    base = f"{path.parent.name}_{path.stem}" if path.parent.name else path.stem
    base = re.sub(r"[^A-Za-z0-9._-]+", "_", base).strip("._")[:60] or "log"
    return f"{base}-{digest}"


def make_jobs(paths: Iterable[Path]) -> list[LogJob]:
    jobs = []
    for p in paths:
        st = p.stat()
        jobs.append(LogJob(p, log_name(p), st.st_size, st.st_mtime_ns))
    return jobs
