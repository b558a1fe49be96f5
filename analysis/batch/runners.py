"""Where the logs are analysed: in this process, a pool of spawned workers, or a Dask cluster; and how a stop
request reaches them."""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

from protocol.errors import UserError

from ..pairpool import (
    WAIT_TURN_S,
    StopRequest,
    deferred_interrupts,
    init_worker,
    stop_if_asked,
    terminate_pool,
)
from .logs import LogJob
from .worker import analyse_one, one_line

LOGS_DIR = "logs"

Done = Callable[[LogJob, dict], None]


def run_in_process(jobs: list[LogJob], out: Path, done: Done, task=None) -> None:
    task = task or analyse_one
    for job in jobs:
        done(job, task(str(job.path), str(out / LOGS_DIR / job.name), single_thread=False))


def run_pool(jobs: list[LogJob], out: Path, workers: int, done: Done, task=None,
              stop: StopRequest | None = None) -> None:
    """A pool of spawned processes (no fork of a threaded parent); stopped, its workers are terminated.

    ``stop`` set (by `interrupts`) raises KeyboardInterrupt between results, not inside the pool's code.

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


def run_dask(jobs: list[LogJob], out: Path, address: str, done: Done, stop: StopRequest, task=None) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as e:
        raise UserError(f"--scheduler {address}: cannot reach the Dask scheduler ({one_line(str(e))})") from None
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
                    record = {"ok": False, "reason": one_line(f"{job.path}: {type(e).__name__}: {e}"),
                              "seconds": 0.0}
                done(job, record)
    finally:
        with contextlib.suppress(Exception):
            client.cancel(list(futures), force=True)
        client.close()


@contextlib.contextmanager
def interrupts(deferred: bool):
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
