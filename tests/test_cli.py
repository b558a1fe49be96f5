"""The command line: user mistakes get one line naming the file, a non-zero exit, no traceback."""

import subprocess
import sys


def phenorig(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "host.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def assert_one_line_error(proc, *needles):
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0]


def test_analyze_truncated_log(tmp_path):
    from tests.test_log_roundtrip import write_log

    write_log(tmp_path / "a.mcap")
    data = (tmp_path / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    proc = phenorig("analyze", str(tmp_path / "cut.mcap"), "--out", str(tmp_path / "o"))
    assert_one_line_error(proc, "cut.mcap", "damaged log (truncated", "pairs lost: any after pair", "--allow-damaged")


def test_analyze_missing_log(tmp_path):
    proc = phenorig("analyze", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "o"))
    assert_one_line_error(proc, "nope.mcap", "no such log file")


def test_analyze_needs_at_least_one_worker(tmp_path):
    proc = phenorig("analyze", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "o"), "--workers", "0")
    assert_one_line_error(proc, "--workers must be at least 1, got 0")


def test_analyze_log_without_pairs(tmp_path):
    from tests.test_log_roundtrip import write_log

    write_log(tmp_path / "a.mcap", n=0)
    proc = phenorig("analyze", str(tmp_path / "a.mcap"), "--out", str(tmp_path / "o"))
    assert_one_line_error(proc, "a.mcap", "no complete stereo pairs")


def test_scan_invalid_config(tmp_path):
    (tmp_path / "rig.toml").write_text("[plan]\nviews = -2\n")
    proc = phenorig("scan", "--config", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "x.mcap"))
    assert_one_line_error(proc, "rig.toml", "views")


def test_demo_bad_size(tmp_path):
    proc = phenorig("demo", "--out", str(tmp_path), "--size", "big")
    assert_one_line_error(proc, "--size")


def test_info_and_recover_from_the_command_line(tmp_path):
    from analysis.logread import LogReader
    from tests.test_log_roundtrip import write_log

    write_log(tmp_path / "a.mcap", n=6)
    data = (tmp_path / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 3 // 4])
    info = phenorig("info", str(tmp_path / "a.mcap"))
    assert info.returncode == 0 and "complete" in info.stdout and "/rig/pair" in info.stdout
    cut = phenorig("info", str(tmp_path / "cut.mcap"))
    assert cut.returncode == 1 and "TRUNCATED" in cut.stdout
    rec = phenorig("recover", str(tmp_path / "cut.mcap"), str(tmp_path / "fixed.mcap"))
    assert rec.returncode == 0, rec.stderr
    assert "kept" in rec.stdout
    assert LogReader(tmp_path / "fixed.mcap").info().calibration.image_size == (1280, 1024)
    assert phenorig("info", str(tmp_path / "fixed.mcap")).returncode == 0


def test_info_of_a_missing_log(tmp_path):
    assert_one_line_error(phenorig("info", str(tmp_path / "none.mcap")), "none.mcap")


def test_an_output_that_cannot_be_written_is_one_line(tmp_path):
    """A file where the output folder should be, or a folder where a file should be: one line, no traceback."""
    from tests.test_log_roundtrip import write_log

    write_log(tmp_path / "a.mcap")
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    folder = tmp_path / "folder"
    folder.mkdir()
    assert_one_line_error(phenorig("analyze", str(tmp_path / "a.mcap"), "--out", str(blocker)), "blocker")
    assert_one_line_error(phenorig("batch", str(tmp_path / "a.mcap"), "--out", str(blocker / "sub")), "blocker")
    assert_one_line_error(phenorig("view", str(tmp_path / "a.mcap"), "--save", str(folder)), "folder")
    assert_one_line_error(phenorig("view", str(tmp_path / "a.mcap"), "--save", str(blocker / "v.rrd")), "v.rrd")
