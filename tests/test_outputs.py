"""Every command's output: never an input, never a FIFO, device node or folder, an existing file only with --force.

FIFOs and device nodes are made in the test's own folder, never a system one; a character device
needs root (os.mknod), so those cases are skipped for other users.
"""

from __future__ import annotations

import os
import stat

import cv2
import numpy as np
import pytest

from protocol.outpath import OutputError, atomic_write, check_output
from tests.test_cli import assert_one_line_error, phenorig
from tests.test_import import archive, run_import  # noqa: F401 - a fixture
from tests.test_logtools import write_log

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def fifo(path):
    os.mkfifo(path)
    return path


def char_device(path):
    if not IS_ROOT:
        pytest.skip("making a character device node needs root")
    os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(1, 7))  # the numbers of /dev/full, in the test's folder
    return path


def assert_untouched(path, kind):
    mode = os.lstat(path).st_mode
    assert {"fifo": stat.S_ISFIFO, "chr": stat.S_ISCHR, "dir": stat.S_ISDIR}[kind](mode), f"{path} was replaced"


def no_stray_files(folder, expected):
    assert sorted(p.name for p in folder.iterdir()) == sorted(expected)


# ---------------------------------------------------------------------------------------------- the helper

def test_a_fifo_a_folder_and_a_device_are_refused_even_with_force(tmp_path):
    cases = [(fifo(tmp_path / "pipe"), "a FIFO", "fifo"), (tmp_path, "a folder", "dir")]
    if IS_ROOT:
        cases.append((char_device(tmp_path / "full"), "a character device", "chr"))
    for path, what, kind in cases:
        for force in (False, True):
            with pytest.raises(OutputError, match=f"is {what}, not a file"):
                check_output(path, force=force)
            with pytest.raises(OutputError):
                with atomic_write(path, force=force) as f:
                    f.write(b"x")
        assert_untouched(path, kind)


def test_a_link_to_a_fifo_is_refused_and_a_link_to_nothing_too(tmp_path):
    fifo(tmp_path / "pipe")
    (tmp_path / "link").symlink_to(tmp_path / "pipe")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputError, match="a FIFO"):
        check_output(tmp_path / "link", force=True)
    with pytest.raises(OutputError, match="symbolic link to nothing"):
        check_output(tmp_path / "dangling", force=True)


def test_an_existing_file_needs_force_and_an_input_is_never_written(tmp_path):
    (tmp_path / "old.txt").write_text("old")
    with pytest.raises(OutputError, match=r"old.txt: already exists \(--force replaces it\)"):
        check_output(tmp_path / "old.txt")
    with atomic_write(tmp_path / "old.txt", "w", force=True) as f:
        f.write("new")
    assert (tmp_path / "old.txt").read_text() == "new"
    os.link(tmp_path / "old.txt", tmp_path / "hard.txt")  # the same file under another name
    for name in ("old.txt", "hard.txt"):
        with pytest.raises(OutputError, match="one of the command's inputs"):
            check_output(tmp_path / name, inputs=[tmp_path / "old.txt"], force=True)
    no_stray_files(tmp_path, ["old.txt", "hard.txt"])


def test_a_failed_write_leaves_the_old_file_and_no_temporary_one(tmp_path):
    (tmp_path / "out.bin").write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_write(tmp_path / "out.bin", force=True) as f:
            f.write(b"half")
            raise RuntimeError("the writer failed")
    assert (tmp_path / "out.bin").read_bytes() == b"old"
    no_stray_files(tmp_path, ["out.bin"])


# ---------------------------------------------------------------------------------------------- the commands

def test_import_never_replaces_a_fifo_a_device_or_its_own_calibration(archive):  # noqa: F811
    root, _ = archive
    fifo(root / "pipe.mcap")
    calib = (root / "calib.json").read_bytes()
    for out in ("pipe.mcap", "calib.json"):
        assert_one_line_error(run_import(root, "--force", out=out), out)
    assert_untouched(root / "pipe.mcap", "fifo")
    assert (root / "calib.json").read_bytes() == calib
    if IS_ROOT:
        char_device(root / "full")
        assert_one_line_error(run_import(root, "--force", out="full"), "full", "a character device")
        assert_untouched(root / "full", "chr")
    no_stray_files(root, ["calib.json", "left", "right", "pipe.mcap"] + (["full"] if IS_ROOT else []))


def test_import_refuses_an_existing_log_unless_forced(archive):  # noqa: F811
    root, _ = archive
    (root / "log.mcap").write_bytes(b"an earlier log")
    assert_one_line_error(run_import(root), "log.mcap", "already exists", "--force")
    assert (root / "log.mcap").read_bytes() == b"an earlier log"
    assert run_import(root, "--force").returncode == 0
    assert (root / "log.mcap").read_bytes().startswith(b"\x89MCAP")


def test_disparity_never_writes_over_its_input(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "B.png"), img)
    (tmp_path / "A.npy").write_bytes((tmp_path / "B.png").read_bytes())  # a PNG under a .npy name: readable
    before = (tmp_path / "A.npy").read_bytes()
    proc = phenorig("disparity", str(tmp_path / "A.npy"), str(tmp_path / "B.png"), "--out", str(tmp_path / "A.npy"),
                    "--num-disparities", "16", "--force")
    assert_one_line_error(proc, "A.npy", "one of the command's inputs")
    assert (tmp_path / "A.npy").read_bytes() == before
    fifo(tmp_path / "d.pfm")
    proc = phenorig("disparity", str(tmp_path / "B.png"), str(tmp_path / "B.png"), "--out", str(tmp_path / "d.pfm"),
                    "--num-disparities", "16")
    assert_one_line_error(proc, "d.pfm", "a FIFO")
    no_stray_files(tmp_path, ["A.npy", "B.png", "d.pfm"])


def test_recover_into_a_folder_or_a_fifo_writes_nothing_anywhere(tmp_path):
    write_log(tmp_path / "x.mcap")
    (tmp_path / "dir").mkdir()
    fifo(tmp_path / "pipe.mcap")
    assert_one_line_error(phenorig("recover", str(tmp_path / "x.mcap"), str(tmp_path / "dir") + "/"), "a folder")
    assert_one_line_error(phenorig("recover", str(tmp_path / "x.mcap"), str(tmp_path / "pipe.mcap"), "--force"),
                          "a FIFO")
    assert_one_line_error(phenorig("recover", str(tmp_path / "x.mcap"), str(tmp_path / "new") + "/"), "a folder's name")
    no_stray_files(tmp_path, ["x.mcap", "dir", "pipe.mcap"])
    assert list((tmp_path / "dir").iterdir()) == []


def test_recover_replaces_an_earlier_output_only_when_forced(tmp_path):
    write_log(tmp_path / "x.mcap")
    (tmp_path / "out.mcap").write_bytes(b"keep me")
    assert_one_line_error(phenorig("recover", str(tmp_path / "x.mcap"), str(tmp_path / "out.mcap")), "already exists")
    assert (tmp_path / "out.mcap").read_bytes() == b"keep me"
    proc = phenorig("recover", str(tmp_path / "x.mcap"), str(tmp_path / "out.mcap"), "--force")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out.mcap").read_bytes().startswith(b"\x89MCAP")
    no_stray_files(tmp_path, ["x.mcap", "out.mcap"])


def test_scan_refuses_an_earlier_recording_and_its_rotated_files(tmp_path):
    from device.rig import config

    (tmp_path / "rig.toml").write_text(config.builtin("sim").read_text())
    (tmp_path / "old.mcap").write_bytes(b"an earlier recording")
    proc = phenorig("scan", "--config", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "old.mcap"))
    assert_one_line_error(proc, "old.mcap", "already exists")
    assert (tmp_path / "old.mcap").read_bytes() == b"an earlier recording"
    (tmp_path / "rot-0002.mcap").write_bytes(b"part of an earlier rotated recording")
    proc = phenorig("scan", "--config", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "rot.mcap"))
    assert_one_line_error(proc, "rot-0002.mcap", "already exists")
    proc = phenorig("scan", "--config", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "rig.toml"), "--force")
    assert_one_line_error(proc, "rig.toml", "one of the command's inputs")
    no_stray_files(tmp_path, ["rig.toml", "old.mcap", "rot-0002.mcap"])


def test_analyze_refuses_an_earlier_analysis_and_a_fifo_in_its_folder(tmp_path):
    write_log(tmp_path / "x.mcap")
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "traits.csv").write_text("an earlier analysis")
    proc = phenorig("analyze", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "o"))
    assert_one_line_error(proc, "traits.csv", "already exists", "--force")
    fifo(tmp_path / "o" / "cloud.ply")
    proc = phenorig("analyze", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "o"), "--force")
    assert_one_line_error(proc, "cloud.ply", "a FIFO")
    assert (tmp_path / "o" / "traits.csv").read_text() == "an earlier analysis"
    assert_untouched(tmp_path / "o" / "cloud.ply", "fifo")


def test_calibrate_never_writes_over_a_chessboard_image(tmp_path):
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        cv2.imwrite(str(tmp_path / side / "b1.png"), np.zeros((48, 64, 3), np.uint8))
    before = (tmp_path / "left" / "b1.png").read_bytes()
    proc = phenorig("calibrate", "--left", str(tmp_path / "left"), "--right", str(tmp_path / "right"),
                    "--out", str(tmp_path / "left" / "b1.png"), "--force")
    assert_one_line_error(proc, "b1.png", "one of the command's inputs")
    assert (tmp_path / "left" / "b1.png").read_bytes() == before


def test_view_save_never_replaces_a_fifo(tmp_path):
    write_log(tmp_path / "x.mcap")
    fifo(tmp_path / "v.rrd")
    assert_one_line_error(phenorig("view", str(tmp_path / "x.mcap"), "--save", str(tmp_path / "v.rrd"), "--force"),
                          "v.rrd", "a FIFO")
    assert_untouched(tmp_path / "v.rrd", "fifo")


def test_the_demo_replaces_its_own_files_but_not_a_fifo_among_them(tmp_path):
    fifo(tmp_path / "scan.mcap")
    assert_one_line_error(phenorig("demo", "--out", str(tmp_path), "--views", "1", "--size", "160x128"),
                          "scan.mcap", "a FIFO")
    assert_untouched(tmp_path / "scan.mcap", "fifo")


def test_batch_rewrites_its_own_tables_but_not_a_fifo_or_a_log_in_their_place(tmp_path):
    write_log(tmp_path / "x.mcap")
    (tmp_path / "out").mkdir()
    fifo(tmp_path / "out" / "results.csv")
    proc = phenorig("batch", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "out"), "--workers", "1")
    assert_one_line_error(proc, "results.csv", "a FIFO")
    assert_untouched(tmp_path / "out" / "results.csv", "fifo")
    (tmp_path / "b").mkdir()
    os.link(tmp_path / "x.mcap", tmp_path / "b" / "failures.csv")  # the log itself under a table's name
    proc = phenorig("batch", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "b"), "--workers", "1")
    assert_one_line_error(proc, "failures.csv", "one of the command's inputs")
    assert (tmp_path / "b" / "failures.csv").read_bytes() == (tmp_path / "x.mcap").read_bytes()
