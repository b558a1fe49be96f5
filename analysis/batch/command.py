"""`phenorig batch`: the logs not finished yet analysed, their records kept, then the tables and plots of all."""

from __future__ import annotations

import functools
import json
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from protocol.errors import UserError
from protocol.outpath import check_output

from ..logdamage import DAMAGED_CSV
from ..pairpool import cores
from .logs import LogJob, find_logs, make_jobs
from .runners import LOGS_DIR, interrupts, run_dask, run_in_process, run_pool
from .state import BatchState
from .tables import write_csv, write_log_tables, write_plots, write_tables
from .worker import analyse_one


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
            write_log_tables(out / LOGS_DIR / job.name, record)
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
        with interrupts(deferred=not in_process) as stop:
            if not todo:
                pass
            elif scheduler:
                run_dask(todo, out, scheduler, done, stop, task)
            elif in_process:
                run_in_process(todo, out, done, task)
            else:
                run_pool(todo, out, min(workers, len(todo)), done, task, stop=stop)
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
    write_csv(out / "failures.csv", ("log", "reason"), failed)
    plots = write_plots(out / "plots", trait_rows)
    summary.failures, summary.rows, summary.truth_rows = failed, len(trait_rows), len(truth_rows)
    summary.seconds = time.monotonic() - t0
    echo(f"batch: {_n(len(jobs), 'log')}: {summary.analysed} analysed, {summary.skipped} already done, "
         f"{len(failed)} failed{' (' + str(out / 'failures.csv') + ')' if failed else ''}; "
         f"{_n(len(trait_rows), 'row')} in {out / 'results.csv'}, {_n(len(plots), 'plot')}; {summary.seconds:.1f} s")
    return summary


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


def main(args) -> int:
    """`phenorig batch LOGS... --out DIR [--workers N] [--scheduler tcp://HOST:PORT]`"""
    from ..settings import gather

    values = gather(getattr(args, "settings", None), getattr(args, "set", None))  # checked before any work
    summary = run_batch(args.logs, args.out, workers=args.workers, scheduler=args.scheduler, settings_values=values,
                        allow_damaged=getattr(args, "allow_damaged", False))
    return 1 if summary.failures else 0
