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
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, wait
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


def _start(factory: Callable, args: tuple, ready) -> None:
    global _job
    init_worker()
    _job = factory(*args)
    ready.set()


def _run(pair):
    timings: dict = {}
    return _job(pair, timings), timings


class WorkerDied(UserError):
    """A worker process ended without a result (killed, out of memory, a crash in native code): one line
    for the operator, who can rerun in one process to see the cause."""


START_TIMEOUT_S = 120.0  # no worker ready (its analyser built) by then: the pool cannot start


class _Startup:
    """Whether any worker has built its analyser; WorkerDied if none has by the deadline (a worker that
    hangs while starting never breaks the pool, so nothing else would end the wait)."""

    def __init__(self, ctx, timeout_s: float):
        self.ready, self.timeout_s = ctx.Event(), timeout_s
        self.deadline = time.monotonic() + timeout_s

    def check(self) -> None:
        if not self.ready.is_set() and time.monotonic() > self.deadline:
            raise WorkerDied(f"no worker process could start its analyser within {self.timeout_s:g} s; rerun "
                             "with --workers 1 to see why")


def analysed_pairs(factory: Callable, args: tuple, pairs: Iterable, workers: int | None,
                   timings: dict, start_timeout_s: float | None = None) -> Iterator[tuple[object, object]]:
    """(pair, factory(*args)(pair, step_timings)) for each pair, in order; step timings merged into ``timings``.

    ``factory`` and its ``args`` must pickle (a module-level class or function). With ``workers``
    1 (or None on a one-core machine), or a single pair, everything runs in this process, without a pool.
    No worker started within ``start_timeout_s`` (default START_TIMEOUT_S) is a WorkerDied error.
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
    # The pool's own calls run under deferred_interrupts (which says why); the yields, and reading the pairs, do not:
    # a signal there reaches the caller as it would without a pool.
    ctx = multiprocessing.get_context("spawn")
    with deferred_interrupts():
        startup = _Startup(ctx, START_TIMEOUT_S if start_timeout_s is None else start_timeout_s)
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_start, initargs=(factory, args, startup.ready))
    pending: deque[tuple[object, Future]] = deque()
    finished = False
    try:
        for pair in pairs:
            with deferred_interrupts() as stop:
                pending.append((pair, pool.submit(_run, pair)))
                done = _collect(pending, timings, stop, startup) if len(pending) > workers else None
            if done is not None:
                yield done
        while pending:
            with deferred_interrupts() as stop:
                done = _collect(pending, timings, stop, startup)
            yield done
        finished = True
    except BrokenProcessPool:  # found when handing over the next pair: the oldest one in flight is named
        with deferred_interrupts() as stop:
            if pending:
                _collect(pending, timings, stop)  # raises WorkerDied naming it, unless it had finished
        raise WorkerDied("a worker process died (killed or out of memory?); rerun with --workers 1 to see "
                         "its error") from None
    finally:
        with deferred_interrupts():
            if finished:
                pool.shutdown(wait=True)
            else:  # stopped early (an error, Ctrl-C, SIGTERM, the caller done): the pairs in flight are dropped
                terminate_pool(pool)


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


class StopRequest:
    """The signal that asked a deferred_interrupts block to stop, or None. A plain attribute: the handler must
    take no lock, since it runs in the main thread between two bytecodes of whatever that thread is doing
    (an Event's set() deadlocked against the same thread's wait())."""

    def __init__(self) -> None:
        self.signal: int | None = None


@contextlib.contextmanager
def deferred_interrupts():
    """In this block Ctrl-C and SIGTERM only note themselves in the StopRequest yielded; the block's wait
    loops raise KeyboardInterrupt at their next turn (``stop_if_asked``, at most WAIT_TURN_S later), and a
    signal still noted when the block ends is delivered then, to the handler that was there before.

    Raised by the signal handler itself, the exception can land inside concurrent.futures' code with a
    future's lock held; the pool's manager thread then blocks on that lock for ever, and the interpreter's
    exit with it (a batch test hung so on CI). A second signal goes straight to the previous handler (a
    user who presses Ctrl-C twice means it); a signal that was ignored stays ignored. Outside the main
    thread, where no handler runs, nothing is deferred."""
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old: dict = {}

    def note(signum, frame):
        if stop.signal is None:
            stop.signal = signum
            return
        signal.signal(signum, old[signum])
        signal.raise_signal(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) not in (signal.SIG_IGN, None):  # ignored, or set outside Python: left alone
            old[sig] = signal.signal(sig, note)
    try:
        yield stop
    except BaseException:
        _restore(old)
        raise
    _restore(old)
    if stop.signal is not None:  # it came after the last turn of the block's loops: deliver it now
        signal.raise_signal(stop.signal)


def _restore(old: dict) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler)


def stop_if_asked(stop: StopRequest | None) -> None:
    if stop is not None and stop.signal is not None:
        raise KeyboardInterrupt


WAIT_TURN_S = 0.2  # how often a wait for a result looks at the stop request


def _collect(pending: deque, timings: dict, stop: StopRequest | None = None,
             startup: _Startup | None = None) -> tuple[object, object]:
    """The oldest pair in flight and its result, taken off ``pending`` once it has one."""
    pair, future = pending[0]
    try:
        while not wait([future], timeout=WAIT_TURN_S).done:
            stop_if_asked(stop)
            if startup is not None:
                startup.check()
        result, steps = future.result()
    except BrokenProcessPool:
        raise WorkerDied(f"a worker process died analysing pair {getattr(pair, 'sequence', '?')} (killed or out of "
                         "memory?); rerun with --workers 1 to see its error") from None
    pending.popleft()
    for name, values in steps.items():
        timings.setdefault(name, []).extend(values)
    return pair, result
