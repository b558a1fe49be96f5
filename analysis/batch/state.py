"""DIR/batch-state: the finished logs' records that let a rerun skip them, written whole or not at all."""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

from protocol.errors import UserError

from .logs import LogJob

STATE_DIR = "batch-state"


class BatchState:
    """DIR/batch-state/<name>.json: a log's finished record, written whole or not at all."""

    def __init__(self, out: Path):
        self.dir = Path(out) / STATE_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = _lock_or_fail(self.dir / ".lock", out)
        for stale in self.dir.glob("*.tmp"):  # an interrupted write; its record was never in place
            stale.unlink(missing_ok=True)

    def path(self, job: LogJob) -> Path:
        return self.dir / f"{job.name}.json"

    def finished(self, job: LogJob) -> dict | None:
        """The record of an earlier run if it is of this very file (path, size, mtime), else None."""
        try:
            rec = json.loads(self.path(job).read_text())
        except (OSError, ValueError):
            return None
        if rec.get("log") != str(job.path) or rec.get("size") != job.size or rec.get("mtime_ns") != job.mtime_ns:
            return None
        return rec

    def commit(self, job: LogJob, record: dict) -> dict:
        rec = {"log": str(job.path), "name": job.name, "size": job.size, "mtime_ns": job.mtime_ns,
               "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **record}
        write_atomically(self.path(job), json.dumps(rec, indent=1).encode())
        return rec

    def forget(self, job: LogJob) -> None:
        self.path(job).unlink(missing_ok=True)

    def close(self) -> None:
        self._lock.close()


def _lock_or_fail(path: Path, out: Path):
    """Hold an exclusive lock on DIR for this process's life: two batches into one DIR would redo each other's work."""
    f = open(path, "a")
    try:
        import fcntl
    except ImportError:  # not POSIX: no guard
        return f
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise UserError(f"{out}: another phenorig batch is writing into this folder") from None
    return f


def write_atomically(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # the rename itself survives a power cut once the folder is synced
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
