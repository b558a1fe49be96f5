"""`phenorig batch`: many logs into one table, in parallel, resumable, and the same on a Dask cluster.

Two small simulated scans (one 640x512 view each: the batch's machinery is
under test, not the multi-view merge; equal file names in different folders),
a truncated log and a log without pairs are made once per session; the
reference batch of them runs once through the real command line.
"""

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from analysis.batch import run_batch
from analysis.batch.logs import find_logs, log_name
from protocol.errors import UserError

REPO = Path(__file__).resolve().parents[1]


def phenorig(*args, **kw):
    return subprocess.run([sys.executable, "-m", "host.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=REPO, **kw)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def table(path):
    """results.csv / truth.csv rows with numbers as floats, in file order."""
    rows = read_csv(path)
    for r in rows:
        for k in ("value", "measured", "truth", "abs_error", "rel_error"):
            if k in r:
                r[k] = float(r[k])
    return rows


FLOATS = ("value", "measured", "truth", "abs_error", "rel_error")


def assert_same_table(rows, expected):
    """Same rows in the same order, text exactly, numbers to 1e-9 (the last bit may follow the thread count)."""
    assert [{k: v for k, v in r.items() if k not in FLOATS} for r in rows] == \
        [{k: v for k, v in r.items() if k not in FLOATS} for r in expected]
    for r, e in zip(rows, expected):
        for k in FLOATS:
            if k in e:
                assert r[k] == pytest.approx(e[k], rel=1e-9, abs=1e-15, nan_ok=True), (r, e)


@pytest.fixture(scope="session")
def logs(tmp_path_factory):
    from analysis.logread import LogReader
    from device.rig import config
    from device.acquisition.recorder import McapRecorder
    from device.rig import Rig
    from device.acquisition.scan import run_scan
    from protocol import topics

    root = tmp_path_factory.mktemp("batch-logs")
    good = []
    for folder, seed in (("a", 3), ("b", 5)):
        cfg = config.load(config.builtin("sim")).with_values(
            sim={"seed": seed, "width": 640, "height": 512, "record_pixel_truth": False},
            plan={"views": 1})
        with Rig(cfg) as rig:
            summary = run_scan(rig, root / folder / "scan.mcap")
        assert summary.pairs == 1
        good.append(root / folder / "scan.mcap")
    bad = root / "bad"
    bad.mkdir()
    (bad / "cut.mcap").write_bytes(good[0].read_bytes()[:100_000])
    info = LogReader(good[0]).info()
    with McapRecorder(bad / "nopairs.mcap") as rec:  # a real session's config and calibration, no pairs
        rec.metadata(topics.META_SESSION, info.session)
        rec.write_calibration(info.calibration)
    return {"good": good, "cut": bad / "cut.mcap", "nopairs": bad / "nopairs.mcap", "root": root}


@pytest.fixture(scope="session")
def reference(logs, tmp_path_factory):
    """The uninterrupted batch of all four logs, through `python -m host.cli` (spawned pool workers)."""
    out = tmp_path_factory.mktemp("batch-ref") / "out"
    proc = phenorig("batch", str(logs["good"][0].parent), str(logs["good"][1]), str(logs["root"] / "bad" / "*.mcap"),
                    "--out", str(out))
    return out, proc


def test_one_table_of_every_log_and_a_line_per_failure(logs, reference):
    out, proc = reference
    assert proc.returncode == 1, proc.stderr  # two logs failed
    assert "Traceback" not in proc.stderr
    summary = proc.stdout.strip().splitlines()[-1]
    assert "4 logs: 2 analysed, 0 already done, 2 failed" in summary
    a, b = (str(p) for p in logs["good"])
    rows = table(out / "results.csv")
    assert list(rows[0]) == ["log", "sample", "trait", "value", "unit", "method"]
    assert [r["log"] for r in rows] == sorted((r["log"] for r in rows), key=[a, b].index)  # in the order given
    for log in (a, b):
        # each log's rows are exactly what its own analysis wrote, in its own folder
        own = table(out / "logs" / log_name(Path(log)) / "traits.csv")
        assert [{k: v for k, v in r.items() if k != "log"} for r in rows if r["log"] == log] == own
        assert {"plant_height", "leaf_area", "mean_tilt_angle", "leaf_count"} <= {r["trait"] for r in own}
    assert log_name(Path(a)) != log_name(Path(b))  # both are scan.mcap
    truth = table(out / "truth.csv")
    assert list(truth[0]) == ["log", "sample", "trait", "measured", "truth", "abs_error", "rel_error"]
    assert {r["log"] for r in truth} == {a, b}
    height = [r for r in truth if r["trait"] == "plant_height"]  # one view sees part of the plant: no accuracy here
    assert len(height) == 2 and all(r["sample"] == "plant" and 0.5 < r["measured"] / r["truth"] < 1.5
                                    for r in height)
    failures = {r["log"]: r["reason"] for r in read_csv(out / "failures.csv")}
    assert set(failures) == {str(logs["cut"]), str(logs["nopairs"])}
    assert "damaged log (truncated" in failures[str(logs["cut"])]
    assert "no complete stereo pairs" in failures[str(logs["nopairs"])]
    assert all("\n" not in reason and str(log) in reason for log, reason in failures.items())
    assert sorted(p.stem for p in (out / "batch-state").glob("*.json")) == sorted(log_name(p) for p in logs["good"])
    assert not list((out / "batch-state").glob("*.tmp"))


def test_parquet_reads_back_equal_to_the_csv(reference):
    import pyarrow.parquet as pq

    out, _ = reference
    for name in ("results", "truth"):
        # exactly (repr: every digit, and NaN equal to NaN)
        assert [repr(r) for r in pq.read_table(out / f"{name}.parquet").to_pylist()] == \
            [repr(r) for r in table(out / f"{name}.csv")]


def test_a_histogram_per_trait(reference):
    import matplotlib.image

    out, _ = reference
    plots = {p.name for p in (out / "plots").glob("*.png")}
    assert {"plant_height.png", "leaf_area.png", "leaf_area.per_leaf.png", "mean_tilt_angle.per_leaf.png"} <= plots
    image = matplotlib.image.imread(out / "plots" / "plant_height.png")
    assert image.ndim == 3 and image.shape[0] > 100 and image.std() > 0  # a drawn figure, not a blank file


def _snapshot(out):
    """mtime_ns of every finished record and of every per-log traits.csv (rewritten by each analysis)."""
    files = list((out / "batch-state").glob("*.json")) + list((out / "logs").glob("*/traits.csv"))
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in files}


def test_a_rerun_skips_finished_logs_and_retries_failed_ones(logs, reference, tmp_path):
    ref_out, _ = reference
    out = tmp_path / "out"
    shutil.copytree(ref_out, out)  # keeps the mtimes
    before = _snapshot(out)
    lines = []
    summary = run_batch([str(p) for p in [*logs["good"], logs["cut"], logs["nopairs"]]], out, workers=1,
                        echo=lines.append)
    assert (summary.analysed, summary.skipped, len(summary.failures)) == (0, 2, 2)
    assert _snapshot(out) == before  # no analysis ran for the finished logs
    assert (out / "results.csv").read_text() == (ref_out / "results.csv").read_text()
    assert "2 already done, 2 to analyse" in lines[0]


def test_a_changed_log_is_redone(logs, tmp_path):
    log = tmp_path / "plot" / "scan.mcap"
    log.parent.mkdir()
    shutil.copy2(logs["good"][1], log)
    out = tmp_path / "out"
    first = run_batch([str(log)], out, workers=1, echo=lambda *a: None)
    assert (first.analysed, first.skipped) == (1, 0)
    results = table(out / "results.csv")
    assert run_batch([str(log)], out, workers=1, echo=lambda *a: None).skipped == 1
    st = log.stat()
    os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # rewritten (same bytes here)
    again = run_batch([str(log)], out, workers=1, echo=lambda *a: None)
    assert (again.analysed, again.skipped) == (1, 0)
    assert_same_table(table(out / "results.csv"), results)  # in-process, with every cv2 thread
    record = json.loads((out / "batch-state" / f"{log_name(log)}.json").read_text())
    assert record["mtime_ns"] == st.st_mtime_ns + 10**9


def _live_processes_in_group(pgid):
    """Processes (not zombies) still in a process group, from /proc."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text.rsplit(")", 1)[1].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            live.append(int(stat.parent.name))
    return live


def _interrupt_after_next_record(args, state, signalled, how):
    """Start the batch, wait for one more finished record than `signalled`, interrupt it; its stdout."""
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not (state.is_dir() and len(list(state.glob("*.json"))) > signalled):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    if how == "SIGTERM":
        proc.send_signal(signal.SIGTERM)  # to the batch alone: it terminates its workers
    else:
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the terminal signals the whole process group
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stdout and "Traceback" not in stderr
    deadline = time.monotonic() + 10
    while _live_processes_in_group(proc.pid):  # the pool's workers went with it
        assert time.monotonic() < deadline, _live_processes_in_group(proc.pid)
        time.sleep(0.05)
    assert not list(state.glob("*.tmp"))
    for m in state.glob("*.json"):  # whole records only
        record = json.loads(m.read_text())
        assert Path(record["log"]).stat().st_size == record["size"] and record["traits"]
    return stdout


COPIES = 4


def _copies(logs, folder):
    """COPIES of each good log under folder, so a batch of them is still busy when a log is finished;
    {copy: its source}."""
    sources = {}
    for i in range(COPIES):
        for src in logs["good"]:
            copy = folder / f"{src.parent.name}{i}" / "scan.mcap"
            copy.parent.mkdir(parents=True)
            shutil.copy(src, copy)
            sources[str(copy)] = str(src)
    return sources


@pytest.mark.slow
def test_an_interrupted_batch_resumes_to_the_same_table(logs, reference, tmp_path):
    """SIGTERM after the first finished log, Ctrl-C after the next, then a rerun finishes the rest."""
    ref_out, _ = reference
    ref_rows = table(ref_out / "results.csv")
    sources = _copies(logs, tmp_path / "logs")
    out = tmp_path / "out"
    state = out / "batch-state"
    args = [sys.executable, "-m", "host.cli", "batch", str(tmp_path / "logs"), "--out", str(out), "--workers", "2"]
    _interrupt_after_next_record(args, state, 0, "SIGTERM")
    first = _snapshot(out)
    n_first = len(list(state.glob("*.json")))
    stdout = _interrupt_after_next_record(args, state, n_first, "SIGINT")
    assert f"{n_first} already done" in stdout.splitlines()[0]
    finished = {k: v for k, v in _snapshot(out).items() if k.startswith("batch-state")}
    assert {k: finished[k] for k in first if k.startswith("batch-state")} == \
        {k: v for k, v in first.items() if k.startswith("batch-state")}  # not redone by the second run
    done = len(finished)
    assert done < 2 * COPIES, "the batch finished before it was interrupted: nothing left to resume"

    rerun = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{2 * COPIES} logs: {2 * COPIES - done} analysed, {done} already done, 0 failed" in \
        rerun.stdout.strip().splitlines()[-1]
    after = _snapshot(out)
    assert {k: after[k] for k in finished} == finished  # finished logs not redone
    # the same table as the uninterrupted reference run: each copy's rows are its source's rows
    rows = table(out / "results.csv")
    assert len(rows) == COPIES * len(ref_rows)
    order = [str(p) for p in find_logs([str(tmp_path / "logs")])]
    assert [r["log"] for r in rows] == sorted((r["log"] for r in rows), key=order.index)
    for copy, src in sources.items():
        assert_same_table([{**r, "log": src} for r in rows if r["log"] == copy],
                          [r for r in ref_rows if r["log"] == src])


def _signal_at_first_log(sig):
    """A batch echo that signals this process when the first finished log is reported, from inside the
    batch's own result handling: where the CI hang began (a KeyboardInterrupt raised inside
    concurrent.futures.wait() left a future's lock held, and the pool's manager thread waited on it at exit)."""
    lines = []

    def echo(line):
        lines.append(line)
        if line.startswith("  [1/"):
            os.kill(os.getpid(), sig)
            lines.append("went on after the signal")
    return echo, lines


def _executor_threads():
    from concurrent.futures.process import _ExecutorManagerThread
    return [t for t in threading.enumerate() if isinstance(t, _ExecutorManagerThread)]


@pytest.mark.slow
@pytest.mark.parametrize("where", ["in process", "pool", "dask"])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_the_batch_between_logs(logs, tmp_path, where, sig):
    """In one process the signal interrupts at once; with a pool or a cluster it is noted, and the work
    is stopped (the pool's workers terminated and its threads ended) at the next turn of the wait loop."""
    echo, lines = _signal_at_first_log(sig)
    out = tmp_path / "out"
    with contextlib.ExitStack() as stack:
        kw = {"workers": 1 if where == "in process" else 2}
        if where == "dask":
            distributed = pytest.importorskip("distributed")
            kw["scheduler"] = stack.enter_context(distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                silence_logs=40)).scheduler_address
        with pytest.raises(KeyboardInterrupt):
            run_batch(list(_copies(logs, tmp_path / "logs")), out, echo=echo, **kw)
    assert ("went on after the signal" in lines) == (where != "in process")
    assert any("interrupted with" in line for line in lines)
    records = list((out / "batch-state").glob("*.json"))
    assert 1 <= len(records) < 2 * COPIES and not list((out / "batch-state").glob("*.tmp"))
    for t in _executor_threads():
        t.join(10)
    assert not _executor_threads()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the batch's handlers are gone
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.slow
def test_a_dask_cluster_gives_the_same_tables(logs, reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    ref_out, _ = reference
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        summary = run_batch([str(logs["good"][0].parent), str(logs["good"][1]), str(logs["root"] / "bad" / "*.mcap")],
                            out, scheduler=cluster.scheduler_address, echo=lambda *a: None)
    assert (summary.analysed, len(summary.failures)) == (2, 2)
    assert_same_table(table(out / "results.csv"), table(ref_out / "results.csv"))
    assert_same_table(table(out / "truth.csv"), table(ref_out / "truth.csv"))
    assert read_csv(out / "failures.csv") == read_csv(ref_out / "failures.csv")
    assert (out / "results.parquet").stat().st_size > 0


def test_user_mistakes_are_one_line_errors(tmp_path):
    with pytest.raises(UserError, match="nope.mcap: no such log file or folder"):
        run_batch([str(tmp_path / "nope.mcap")], tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="empty: the folder holds no .mcap logs"):
        run_batch([str(tmp_path / "empty")], tmp_path / "out")
    with pytest.raises(UserError, match=r"\*.mcap: the pattern matches no log file"):
        run_batch([str(tmp_path / "*.mcap")], tmp_path / "out")
    proc = phenorig("batch", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "nope.mcap" in proc.stderr


def test_log_names_are_stable_readable_and_unique(tmp_path):
    a, b = tmp_path / "x" / "scan.mcap", tmp_path / "y" / "scan.mcap"
    assert log_name(a) == log_name(tmp_path / "x" / ".." / "x" / "scan.mcap")
    assert log_name(a) != log_name(b)
    assert log_name(a).startswith("x_scan-") and log_name(b).startswith("y_scan-")


def test_two_batches_into_one_folder_are_refused(tmp_path):
    from analysis.batch.state import BatchState

    state = BatchState(tmp_path / "out")
    try:
        with pytest.raises(UserError, match="another phenorig batch is writing into this folder"):
            BatchState(tmp_path / "out")
    finally:
        state.close()
    BatchState(tmp_path / "out").close()  # free again


def test_an_unusable_scheduler_address_is_a_one_line_error(logs, tmp_path):
    pytest.importorskip("distributed")
    with pytest.raises(UserError, match="--scheduler bogus://x: cannot reach the Dask scheduler"):
        run_batch([str(logs["good"][0])], tmp_path / "out", scheduler="bogus://x", echo=lambda *a: None)


def task_that_dies_on_crash_logs(log, out_dir):
    """Stands in for analyse_one in a pool worker: a log named crash* takes its worker down, as an OOM kill would."""
    if Path(log).name.startswith("crash"):
        os.kill(os.getpid(), signal.SIGKILL)
    return {"ok": True, "traits": [["plant", "x", 1.0, "1", "test"]], "truth": [], "pairs": 1, "seconds": 0.0}


def test_a_worker_that_dies_fails_its_own_log_only(tmp_path):
    from analysis.batch.logs import LogJob
    from analysis.batch.runners import run_pool

    names = ["a", "b", "crash", "c", "d", "e", "f"]
    jobs = [LogJob(tmp_path / f"{n}.mcap", n, 0, 0) for n in names]
    got = {}
    run_pool(jobs, tmp_path, 2, lambda job, rec: got.setdefault(job.name, []).append(rec),
              task=task_that_dies_on_crash_logs)
    assert sorted(got) == sorted(names) and all(len(v) == 1 for v in got.values())  # each reported once
    assert not got["crash"][0]["ok"] and "the worker process died" in got["crash"][0]["reason"]
    assert all(got[n][0]["ok"] for n in names if n != "crash")
