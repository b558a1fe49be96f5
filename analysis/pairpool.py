"""One log's stereo pairs analysed on every core, in log order.

The per-pair steps of the canopy, row and seedling analyses are numpy, OpenCV
and scikit-learn code that runs on one core for most of a pair's time, and
pairs do not depend on each other; so ``analysed_pairs`` hands them to worker
processes, each of which builds its analyser once. Processes are spawned, not
forked: a fork of a parent with OpenCV's or OpenBLAS's threads running can
deadlock. At most ``workers + 1`` pairs are in flight, so memory stays bounded
however long the log, and results come back in the log's order. A log of one
pair is analysed in this process: a pool's start-up would cost more than it.
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import multiprocessing
import os
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from protocol.errors import UserError

_job = None  # the worker's analyser: factory(*args), built once per process


def cores() -> int:
    """Cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return os.cpu_count() or 1


def limit_threads() -> None:
    """One thread per library in a worker process: the pool is the parallelism.

    The BLAS limit goes through threadpoolctl, since numpy is loaded (its OpenBLAS threads started) before
    an initializer runs: unpickling the worker's job imports it, so the environment variables come too late.
    Two workers with two OpenBLAS threads each made the seedlings' surface fits 3x slower."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # for libraries loaded after this
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)


def init_worker() -> None:
    """Pool worker set-up: one thread per library (the pool is the parallelism); Ctrl-C is the parent's job;
    the worker dies with its parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    limit_threads()


PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Have the kernel kill this process when its parent dies (Linux's parent-death signal).

    A pool's workers otherwise outlive a parent killed by a scheduler's SIGTERM, SIGKILL or the out-of-memory
    killer: they wait on their queue for ever, holding their memory (seen: `phenorig analyze` sent SIGTERM left
    both workers running). A parent that died before this call is caught by its pid."""
    parent = multiprocessing.parent_process()
    if not sys.platform.startswith("linux") or parent is None:
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent.pid:
        os._exit(1)


def _start(factory: Callable, args: tuple) -> None:
    global _job
    init_worker()
    _job = factory(*args)


def _run(pair):
    timings: dict = {}
    return _job(pair, timings), timings


class WorkerDied(UserError):
    """A worker process ended without a result (killed, out of memory, a crash in native code): one line
    for the operator, who can rerun in one process to see the cause."""


def analysed_pairs(factory: Callable, args: tuple, pairs: Iterable, workers: int | None,
                   timings: dict) -> Iterator[tuple[object, object]]:
    """(pair, factory(*args)(pair, step_timings)) for each pair, in order; step timings merged into ``timings``.

    ``factory`` and its ``args`` must pickle (a module-level class or function). With ``workers``
    1 (or None on a one-core machine), or a single pair, everything runs in this process, without a pool.
    """
    workers = cores() if workers is None else workers
    pairs = iter(pairs)
    ahead = list(itertools.islice(pairs, 2))
    pairs = itertools.chain(ahead, pairs)
    if workers <= 1 or len(ahead) < 2:
        job = factory(*args)
        for pair in pairs:
            yield pair, job(pair, timings)
        return
    with deferred_interrupts() as stop:
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_start,
                                   initargs=(factory, args))
        pending: deque[tuple[object, Future]] = deque()
        try:
            for pair in pairs:
                stop_if_asked(stop)
                pending.append((pair, pool.submit(_run, pair)))
                if len(pending) > workers:
                    yield _collect(pending.popleft(), timings, stop)
            while pending:
                yield _collect(pending.popleft(), timings, stop)
        except BrokenProcessPool:  # found when handing over the next pair: the oldest one in flight is named
            if pending:
                _collect(pending[0], timings, stop)  # raises WorkerDied naming it, unless it had finished
            raise WorkerDied("a worker process died (killed or out of memory?); rerun with --workers 1 to see "
                             "its error") from None
        finally:
            if pending:  # stopped early (an error, Ctrl-C, SIGTERM, the caller done): the pairs in flight are dropped
                terminate_pool(pool)
            else:
                pool.shutdown(wait=True)


def terminate_pool(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: its queued work cancelled, its workers terminated mid-job (what they were doing is
    dropped) rather than waited for."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(5)


@contextlib.contextmanager
def deferred_interrupts():
    """While a pool runs, Ctrl-C and SIGTERM only set the event yielded here; the waiting loop raises
    KeyboardInterrupt at its next turn (``stop_if_asked``), at most 0.2 s later.

    Raised by the signal handler itself, the exception can land inside concurrent.futures' code with a
    future's lock held; the pool's manager thread then blocks on that lock for ever, and the interpreter's
    exit with it (a batch test hung so on CI). Outside the main thread, where no handler runs, the event
    is never set."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def stop_if_asked(stop: threading.Event | None) -> None:
    if stop is not None and stop.is_set():
        raise KeyboardInterrupt


WAIT_TURN_S = 0.2  # how often a wait for a result looks at the stop event


def _collect(item: tuple[object, Future], timings: dict, stop: threading.Event | None = None) -> tuple[object, object]:
    pair, future = item
    try:
        while True:
            stop_if_asked(stop)
            try:
                result, steps = future.result(timeout=WAIT_TURN_S)
                break
            except TimeoutError:
                continue
    except BrokenProcessPool:
        raise WorkerDied(f"a worker process died analysing pair {getattr(pair, 'sequence', '?')} (killed or out of "
                         "memory?); rerun with --workers 1 to see its error") from None
    for name, values in steps.items():
        timings.setdefault(name, []).extend(values)
    return pair, result
