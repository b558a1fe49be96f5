"""`phenorig batch LOGS... --out DIR`: reprocess many logs into one results table, in parallel and resumable.

Each log is analysed on its own (`analysis.pipeline.analyze`, kind from the
log) by a pool of worker processes (one per core), or by the workers of a Dask
distributed cluster with `--scheduler tcp://HOST:PORT`. The command line
process alone writes the batch's bookkeeping, so an interruption (Ctrl-C,
SIGTERM, a killed worker) never leaves half a record. Layout of DIR:

    logs/<name>/           analyze's outputs for one log (traits.csv, truth.csv, cloud.ply; damaged.csv,
                           the pairs a damaged log lost, when analysed with --allow-damaged)
    batch-state/<name>.json  written atomically once the log is finished: the log's path, size and
                           mtime (a changed log is redone) and its trait and truth rows
    results.csv, results.parquet   log,sample,trait,value,unit,method of every finished log
    truth.csv, truth.parquet       log,sample,trait,measured,truth,abs_error,rel_error (simulated logs)
    failures.csv           log,reason: logs that failed (corrupt, no pairs, ...); retried by a rerun
    plots/<trait>.png      histogram of the trait over the samples (plots/<trait>.per_leaf.png for
                           per-leaf rows)

`<name>` is the log's folder and file name plus a hash of its absolute path:
readable, and unique for equal file names in different folders. A rerun of
the same command skips every log whose record matches the file on disk. The
tables cover the logs of this command line, in the order given (folders and
globs sorted). `--workers` sizes the local pool (1: analyse in this process).
With a Dask cluster the workers must be able to read the logs at the same
paths and import phenorig; DIR need not be shared: the records travel back to
this process, which writes every table (a worker's cloud.ply then stays on
the worker's disk).
"""

from __future__ import annotations

import contextlib
import csv
import functools
import glob
import hashlib
import json
import os
import re
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from protocol.errors import UserError
from protocol.outpath import check_output

from .logdamage import DAMAGED_CSV, read_damaged

from .pairpool import (
    WAIT_TURN_S,
    StopRequest,
    cores,
    deferred_interrupts,
    init_worker,
    stop_if_asked,
    terminate_pool,
)

TRAIT_COLUMNS = ("sample", "trait", "value", "unit", "method")
TRUTH_COLUMNS = ("sample", "trait", "measured", "truth", "abs_error", "rel_error")
STATE_DIR = "batch-state"
LOGS_DIR = "logs"


@dataclass(frozen=True)
class LogJob:
    """One log of the batch, as found on disk when the batch started."""

    path: Path  # absolute
    name: str  # folder name under DIR/logs and DIR/batch-state
    size: int
    mtime_ns: int


@dataclass
class BatchSummary:
    out: Path
    logs: int = 0
    analysed: int = 0
    skipped: int = 0  # already finished by an earlier run
    failures: list[tuple[str, str]] = field(default_factory=list)  # (log, reason)
    rows: int = 0
    truth_rows: int = 0
    seconds: float = 0.0


# ---------------------------------------------------------------------------------------------- finding logs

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


# ---------------------------------------------------------------------------------------------- worker side

def analyse_one(log: str, out_dir: str, single_thread: bool = True, settings_values: dict | None = None,
                allow_damaged: bool = False) -> dict:
    """Analyse one log into out_dir and return its record; a failure is a record too (with its one-line reason).
    ``settings_values``: the analysis settings given ({kind: {name: value}}, analysis.settings).

    Runs in a pool worker, a Dask worker or in-process. The record holds the rows, so the
    batch's tables never depend on files written where the work ran.
    """
    import shutil

    t0 = time.perf_counter()
    out = Path(out_dir)
    if out.is_dir():
        shutil.rmtree(out)  # what an interrupted or older run left of this log
    out.mkdir(parents=True, exist_ok=True)
    if single_thread:
        import cv2

        cv2.setNumThreads(1)
    try:
        from analysis.pipeline import analyze

        result = analyze(log, out, rrd=False, workers=1 if single_thread else None, settings_values=settings_values,
                         allow_damaged=allow_damaged)
    except UserError as e:
        with contextlib.suppress(OSError):
            out.rmdir()  # nothing written: no empty folder left behind
        reason = _one_line(str(e))
        reason = reason if log in reason else f"{log}: {reason}"
        return {"ok": False, "reason": reason, "seconds": time.perf_counter() - t0}
    except Exception as e:  # a bug or a resource failure: reported for this log, the batch goes on
        (out / "error.txt").write_text(traceback.format_exc())
        reason = _one_line(f"{log}: {type(e).__name__}: {e}") + f" (traceback in {out}/error.txt)"
        return {"ok": False, "reason": reason, "seconds": time.perf_counter() - t0}
    traits = [[str(t.sample), str(t.trait), float(t.value), str(t.unit), str(t.method)] for t in result.traits]
    truth = [_truth_row(r) for r in result.truth_rows]
    return {"ok": True, "traits": traits, "truth": truth, "pairs": int(result.pairs), "damaged": read_damaged(out),
            "settings": settings_values or {}, "seconds": time.perf_counter() - t0}


def _truth_row(r: dict) -> list:
    # truth.csv gained a sample column; the older rows were all of the plant.
    return [str(r.get("sample", "plant")), str(r["trait"]), float(r["measured"]), float(r["truth"]),
            float(r["abs_error"]), float(r["rel_error"])]


def _one_line(text: str) -> str:
    lines = [s.strip() for s in str(text).splitlines() if s.strip()]
    return lines[0] if lines else "unknown error"


# ---------------------------------------------------------------------------------------------- bookkeeping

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
        _write_atomically(self.path(job), json.dumps(rec, indent=1).encode())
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


def _write_atomically(path: Path, data: bytes) -> None:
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


def _write_log_tables(out_dir: Path, record: dict) -> None:
    """traits.csv / truth.csv of a log in DIR/logs/<name>, when its worker wrote them elsewhere (a Dask node)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (out_dir / "traits.csv").is_file():
        _write_csv(out_dir / "traits.csv", TRAIT_COLUMNS, record["traits"])
    if record["truth"] and not (out_dir / "truth.csv").is_file():
        _write_csv(out_dir / "truth.csv", TRUTH_COLUMNS, record["truth"])
    if record.get("damaged") and not (out_dir / DAMAGED_CSV).is_file():
        _write_csv(out_dir / DAMAGED_CSV, ("pair", "reason"), record["damaged"])


def _fmt(v) -> str:
    return repr(float(v)) if isinstance(v, float) else str(v)


def _write_csv(path: Path, columns: Iterable[str], rows: Iterable[Iterable]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(v) for v in r])
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------- running

Done = Callable[[LogJob, dict], None]


def _run_in_process(jobs: list[LogJob], out: Path, done: Done, task=None) -> None:
    task = task or analyse_one
    for job in jobs:
        done(job, task(str(job.path), str(out / LOGS_DIR / job.name), single_thread=False))


def _run_pool(jobs: list[LogJob], out: Path, workers: int, done: Done, task=None,
              stop: StopRequest | None = None) -> None:
    """A pool of spawned processes (no fork of a threaded parent); stopped, its workers are terminated.

    ``stop`` set (by `_interrupts`) raises KeyboardInterrupt between results, not inside the pool's code.

    A worker that dies (killed, out of memory) breaks the pool and fails every job in it. The jobs
    that can have been running then are the first workers + 1 unfinished ones in submission order
    (the pool feeds its workers in order): each of those is retried alone, and fails only if it
    kills its own worker again; the others go on in a fresh pool.
    """
    task = task or analyse_one
    queue = list(jobs)
    while queue:
        broken = _pool_round(queue, out, workers, done, task, stop)
        suspects, queue = broken[:workers + 1], broken[workers + 1:]
        for job in suspects:
            if _pool_round([job], out, 1, done, task, stop):
                done(job, {"ok": False, "reason": f"{job.path}: the worker process died while analysing it "
                           "(killed, or out of memory?)", "seconds": 0.0})


def _pool_round(jobs: list[LogJob], out: Path, workers: int, done: Done, task,
                stop: StopRequest | None) -> list[LogJob]:
    """Run jobs in one pool; the jobs lost to a broken pool, in submission order."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=multiprocessing.get_context("spawn"),
                               initializer=init_worker)
    broken: list[LogJob] = []
    try:
        pending = {pool.submit(task, str(j.path), str(out / LOGS_DIR / j.name)): j for j in jobs}
        while pending:
            stop_if_asked(stop)
            finished, _ = wait(pending, timeout=WAIT_TURN_S, return_when=FIRST_COMPLETED)
            for fut in finished:
                job = pending.pop(fut)
                try:
                    record = fut.result()
                except BrokenProcessPool:
                    broken.append(job)
                    continue
                done(job, record)
    except BaseException:
        terminate_pool(pool)
        raise
    pool.shutdown(wait=True)
    order = {j.name: i for i, j in enumerate(jobs)}
    return sorted(broken, key=lambda j: order[j.name])


def _run_dask(jobs: list[LogJob], out: Path, address: str, done: Done, stop: StopRequest, task=None) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as e:
        raise UserError(f"--scheduler {address}: cannot reach the Dask scheduler ({_one_line(str(e))})") from None
    futures = {}
    try:
        run = hashlib.sha1(f"{os.getpid()} {time.time_ns()}".encode()).hexdigest()[:8]
        for j in jobs:
            fut = client.submit(task or analyse_one, str(j.path), str(out / LOGS_DIR / j.name),
                                key=f"phenorig-batch-{run}-{j.name}", pure=False, retries=0)
            futures[fut] = j
        pending = as_completed(list(futures))
        while not pending.is_empty():
            stop_if_asked(stop)
            ready = pending.next_batch(block=False)
            if not ready:
                time.sleep(WAIT_TURN_S)
            for fut in ready:
                job = futures[fut]
                try:
                    record = fut.result()
                except Exception as e:  # e.g. KilledWorker: the log brought its workers down
                    record = {"ok": False, "reason": _one_line(f"{job.path}: {type(e).__name__}: {e}"),
                              "seconds": 0.0}
                done(job, record)
    finally:
        with contextlib.suppress(Exception):
            client.cancel(list(futures), force=True)
        client.close()


@contextlib.contextmanager
def _interrupts(deferred: bool):
    """Ctrl-C and SIGTERM stop the batch: finished logs keep their records, the work in flight is dropped.

    SIGTERM is made a KeyboardInterrupt, as Ctrl-C is. Analysing in this process, either signal raises it at
    once; with a pool or a cluster (``deferred``) the wait loop raises it at its next turn
    (pairpool.deferred_interrupts says why).
    """
    if threading.current_thread() is not threading.main_thread():
        yield None
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        if deferred:
            with deferred_interrupts() as stop:
                yield stop
        else:
            yield None
    finally:
        signal.signal(signal.SIGTERM, old)


def _say(text: str) -> None:
    print(text, flush=True)  # before the bar on stderr, and in order when piped


def run_batch(logs: Iterable[str], out: str | Path, workers: int | None = None, scheduler: str | None = None,
              echo=_say, settings_values: dict | None = None, allow_damaged: bool = False) -> BatchSummary:
    """Analyse every log not finished yet (with these analysis settings), then write the combined tables and
    plots of all of them. A damaged log fails unless ``allow_damaged``; then its lost pairs are in
    logs/<name>/damaged.csv."""
    t0 = time.monotonic()
    out = Path(out)
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    jobs = make_jobs(find_logs(logs))
    if not jobs:
        raise UserError("no logs given")
    out.mkdir(parents=True, exist_ok=True)
    for name in ("results.csv", "results.parquet", "truth.csv", "truth.parquet", "failures.csv"):
        check_output(out / name, inputs=[j.path for j in jobs], force=True)  # its own, but never a FIFO or a log
    state = BatchState(out)
    try:
        return _run(jobs, out, state, workers, scheduler, echo, t0, settings_values or {}, allow_damaged)
    finally:
        state.close()


def _run(jobs: list[LogJob], out: Path, state: BatchState, workers: int | None, scheduler: str | None, echo,
         t0: float, settings_values: dict, allow_damaged: bool = False) -> BatchSummary:
    summary = BatchSummary(out, logs=len(jobs))
    records: dict[str, dict] = {}
    failures: dict[str, str] = {}
    todo = []
    for job in jobs:
        rec = state.finished(job)
        if rec is not None and rec.get("settings", {}) == json.loads(json.dumps(settings_values)):
            records[job.name] = rec
        else:
            state.forget(job)  # a record of an older version of the file
            todo.append(job)
    summary.skipped = len(records)
    options = {**({"settings_values": settings_values} if settings_values else {}),
               **({"allow_damaged": True} if allow_damaged else {})}
    task = functools.partial(analyse_one, **options) if options else analyse_one

    workers = workers or cores()
    where = (f"on the Dask cluster at {scheduler}" if scheduler else
             f"with {_n(min(workers, len(todo)), 'worker')}")
    echo(f"batch: {_n(len(jobs), 'log')}, {summary.skipped} already done, {len(todo)} to analyse"
         + (f" {where}" if todo else ""))
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), initial=summary.skipped, unit="log", desc="batch", file=sys.stderr, disable=None,
               dynamic_ncols=True)

    def done(job: LogJob, record: dict) -> None:
        if record["ok"]:
            records[job.name] = state.commit(job, record)
            _write_log_tables(out / LOGS_DIR / job.name, record)
            summary.analysed += 1
            line = (f"{job.path}: {len(record['traits'])} traits from {record['pairs']} pairs "
                    f"({record['seconds']:.1f} s)")
            if record.get("damaged"):
                line += (f"; DAMAGED: {len(record['damaged'])} pairs lost "
                         f"({out / LOGS_DIR / job.name / DAMAGED_CSV})")
        else:
            failures[job.name] = record["reason"]
            line = f"FAILED: {record['reason']}"
        bar.update(1)
        count = summary.skipped + summary.analysed + len(failures)
        if bar.disable:  # no terminal: one line per log instead of the bar
            echo(f"  [{count}/{len(jobs)}] {line}")
        elif not record["ok"]:
            bar.write(f"  {line}", file=sys.stderr)

    in_process = not scheduler and (workers == 1 or len(todo) == 1)
    try:
        with _interrupts(deferred=not in_process) as stop:
            if not todo:
                pass
            elif scheduler:
                _run_dask(todo, out, scheduler, done, stop, task)
            elif in_process:
                _run_in_process(todo, out, done, task)
            else:
                _run_pool(todo, out, min(workers, len(todo)), done, task, stop=stop)
    except KeyboardInterrupt:
        bar.close()
        n = len(records)
        echo(f"batch: interrupted with {n} of {len(jobs)} logs finished; run the same command again to "
             "finish the rest")
        raise
    bar.close()

    finished = [job for job in jobs if job.name in records]
    trait_rows = [[str(job.path), *r] for job in finished for r in records[job.name]["traits"]]
    truth_rows = [[str(job.path), *r] for job in finished for r in records[job.name].get("truth", [])]
    write_tables(out, trait_rows, truth_rows)
    failed = [(str(job.path), failures[job.name]) for job in jobs if job.name in failures]
    _write_csv(out / "failures.csv", ("log", "reason"), failed)
    plots = write_plots(out / "plots", trait_rows)
    summary.failures, summary.rows, summary.truth_rows = failed, len(trait_rows), len(truth_rows)
    summary.seconds = time.monotonic() - t0
    echo(f"batch: {_n(len(jobs), 'log')}: {summary.analysed} analysed, {summary.skipped} already done, "
         f"{len(failed)} failed{' (' + str(out / 'failures.csv') + ')' if failed else ''}; "
         f"{_n(len(trait_rows), 'row')} in {out / 'results.csv'}, {_n(len(plots), 'plot')}; {summary.seconds:.1f} s")
    return summary


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


# ---------------------------------------------------------------------------------------------- outputs

def write_tables(out: Path, trait_rows: list[list], truth_rows: list[list]) -> None:
    """results.csv/.parquet always; truth.csv/.parquet when any log had simulator truth."""
    _write_csv(out / "results.csv", ("log", *TRAIT_COLUMNS), trait_rows)
    _write_parquet(out / "results.parquet", ("log", *TRAIT_COLUMNS), trait_rows, floats={"value"})
    truth_cols = ("log", *TRUTH_COLUMNS)
    if truth_rows:
        _write_csv(out / "truth.csv", truth_cols, truth_rows)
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


def main(args) -> int:
    """`phenorig batch LOGS... --out DIR [--workers N] [--scheduler tcp://HOST:PORT]`"""
    from .settings import gather

    values = gather(getattr(args, "settings", None), getattr(args, "set", None))  # checked before any work
    summary = run_batch(args.logs, args.out, workers=args.workers, scheduler=args.scheduler, settings_values=values,
                        allow_damaged=getattr(args, "allow_damaged", False))
    return 1 if summary.failures else 0
