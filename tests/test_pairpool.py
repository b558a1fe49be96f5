"""analysis.pairpool: a log's pairs through spawned worker processes, in order, bounded, errors carried back."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from analysis.pairpool import WorkerDied, analysed_pairs
from protocol.errors import UserError


class Squarer:
    """A stand-in analyser: built once per worker, records which process did each pair."""

    def __init__(self, offset: int):
        self.offset = offset

    def __call__(self, pair, timings: dict):
        if pair == 13:
            raise UserError("pair 13 is unlucky")
        if pair == 17:
            os._exit(3)  # as if killed: no result, no exception
        timings.setdefault("square", []).append(0.001)
        return pair * pair + self.offset, os.getpid()


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_back_in_order_with_the_timings(workers):
    timings: dict = {}
    out = list(analysed_pairs(Squarer, (5,), iter(range(12)), workers, timings))
    assert [p for p, _ in out] == list(range(12))
    assert [r[0] for _, r in out] == [k * k + 5 for k in range(12)]
    assert len(timings["square"]) == 12  # every worker's step times merged
    pids = {r[1] for _, r in out}
    assert (os.getpid() in pids) == (workers == 1)  # with a pool, nothing runs in this process


def test_a_single_pair_is_analysed_here_without_a_pool():
    out = list(analysed_pairs(Squarer, (1,), iter([3]), 2, {}))
    assert out == [(3, (10, os.getpid()))]
    assert list(analysed_pairs(Squarer, (1,), iter([]), 2, {})) == []


def test_pairs_are_pulled_only_as_workers_free_up():
    pulled = []

    def pairs():
        for k in range(100):
            pulled.append(k)
            yield k

    gen = analysed_pairs(Squarer, (0,), pairs(), 2, {})
    assert next(gen)[0] == 0
    assert len(pulled) <= 4  # workers + 1 in flight, plus the one being handed over
    gen.close()


def test_an_error_in_a_worker_reaches_the_caller():
    with pytest.raises(UserError, match="pair 13 is unlucky"):
        list(analysed_pairs(Squarer, (0,), iter(range(20)), 2, {}))


def test_a_worker_that_dies_is_named_not_hung():
    with pytest.raises(WorkerDied, match="died analysing pair"):
        list(analysed_pairs(Squarer, (0,), iter(range(14, 30)), 2, {}))


class NeverStarts:
    """A stand-in analyser whose building never ends: a worker stuck starting breaks no pool."""

    def __init__(self):
        time.sleep(3600)

    def __call__(self, pair, timings: dict):
        return pair


def test_a_pool_whose_workers_cannot_start_is_named_not_waited_for():
    with pytest.raises(WorkerDied, match="no worker process could start its analyser within 1 s"):
        list(analysed_pairs(NeverStarts, (), iter(range(6)), 2, {}, start_timeout_s=1))


class Sleeper:
    """A stand-in analyser that says which process took the pair, then takes its time."""

    def __init__(self, folder: str):
        self.folder = Path(folder)

    def __call__(self, pair, timings: dict):
        (self.folder / f"{os.getpid()}.pid").write_text("")
        time.sleep(60)
        return pair


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_workers_die_with_their_parent(tmp_path):
    """A parent killed outright (SIGKILL, out of memory: no handler of its own runs) takes its pool's workers
    along."""
    repo = Path(__file__).resolve().parents[1]
    script = ("import sys; from analysis.pairpool import analysed_pairs; from tests.test_pairpool import Sleeper; "
              f"list(analysed_pairs(Sleeper, ({str(tmp_path)!r},), iter(range(6)), 2, {{}}))")
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=repo)
    deadline = time.monotonic() + 60
    while len(list(tmp_path.glob("*.pid"))) < 2:
        assert parent.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
    assert all(_alive(pid) for pid in workers)
    parent.kill()
    parent.wait(10)
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in workers):
        assert time.monotonic() < deadline, [pid for pid in workers if _alive(pid)]
        time.sleep(0.05)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_pool_at_once_and_its_workers_with_it(tmp_path, sig):
    """Ctrl-C or SIGTERM while workers are busy: KeyboardInterrupt in the caller within a wait turn, the pairs in
    flight dropped (their workers terminated, not waited for), the handlers given back afterwards."""
    repo = Path(__file__).resolve().parents[1]
    script = ("import signal, sys; from analysis.pairpool import analysed_pairs; from tests.test_pairpool import Sleeper\n"
              "try:\n"
              f"    list(analysed_pairs(Sleeper, ({str(tmp_path)!r},), iter(range(6)), 2, {{}}))\n"
              "except KeyboardInterrupt:\n"
              "    print('interrupted', signal.getsignal(signal.SIGINT) is signal.default_int_handler,\n"
              "          signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)\n"
              "    sys.exit(130)\n")
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=repo, stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while len(list(tmp_path.glob("*.pid"))) < 2:
        assert parent.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
    parent.send_signal(sig)
    out, _ = parent.communicate(timeout=15)  # the sleepers' 60 s are not waited for
    assert parent.returncode == 130 and out.split() == ["interrupted", "True", "True"]
    assert not any(_alive(pid) for pid in workers)


class SlowLast:
    """A stand-in analyser: every pair at once but the last of three, which takes a minute."""

    def __init__(self, *_):
        pass

    def __call__(self, pair, timings: dict):
        if pair == 2:
            time.sleep(60)
        return pair


def test_a_signal_while_waiting_for_the_last_pair_is_not_held_up_by_it():
    got = []
    with pytest.raises(KeyboardInterrupt):
        for pair, _ in analysed_pairs(SlowLast, (), iter(range(3)), 2, {}):
            got.append(pair)
            if pair == 1:  # the generator then waits for pair 2
                threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
                t0 = time.monotonic()
    assert got == [0, 1] and time.monotonic() - t0 < 5


def test_a_signal_while_the_caller_handles_the_last_result_reaches_the_caller():
    """While the caller has a result, Ctrl-C is the caller's as without a pool: it is not held for a wait loop
    that will not turn again."""
    with pytest.raises(KeyboardInterrupt):
        for pair, _ in analysed_pairs(Squarer, (0,), iter(range(6)), 2, {}):
            if pair == 5:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


class TimesOut:
    def __init__(self, *_):
        pass

    def __call__(self, pair, timings: dict):
        if pair == 3:
            raise TimeoutError("camera read timed out")
        return pair


def test_an_analysers_own_timeout_error_reaches_the_caller():
    """Not taken for the wait's own time-out (in Python 3.11 they are one class)."""
    repo = Path(__file__).resolve().parents[1]
    script = ("from analysis.pairpool import analysed_pairs; from tests.test_pairpool import TimesOut\n"
              "try:\n    list(analysed_pairs(TimesOut, (), iter(range(8)), 2, {}))\n"
              "except TimeoutError as e:\n    print('caught', e)\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=repo, capture_output=True, text=True, timeout=60, check=False)
    assert proc.stdout.strip() == "caught camera read timed out", proc.stderr


@pytest.mark.slow
def test_a_field_pass_gives_the_same_table_on_one_or_two_processes(tmp_path):
    import csv

    from analysis.pipeline import analyze
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    cfg = config.load(config.builtin("sim-field")).with_values(sim={"width": 640, "height": 512, "n_plants": 30},
                                                               plan={"pairs": 4})
    with Rig(cfg) as rig:
        run_scan(rig, tmp_path / "field.mcap")
    tables = []
    for workers in (1, 2):
        analyze(tmp_path / "field.mcap", tmp_path / f"out{workers}", rrd=False, workers=workers)
        with open(tmp_path / f"out{workers}" / "traits.csv") as f:
            tables.append(list(csv.DictReader(f)))
    one, two = tables
    assert [(r["sample"], r["trait"]) for r in one] == [(r["sample"], r["trait"]) for r in two] and one
    for a, b in zip(one, two):  # OpenCV's float32 steps may differ in the last digits with its thread count
        assert float(a["value"]) == pytest.approx(float(b["value"]), rel=1e-5, abs=1e-9)
