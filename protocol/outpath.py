"""Output paths of the commands: never write over an input, never replace what is not a regular file.

Every command that writes a file checks its name first (`check_output`): a name that is one of
the command's inputs, or that holds a folder, FIFO, device node or socket, is refused whatever
the flags; an existing regular file is refused unless the user gave `--force`. Files are written
to a hidden temporary file beside the output and renamed over it only when complete
(`atomic_write`, or `temp_beside` + `commit` for writers that want a path), so a failed or
interrupted command leaves the name as it was. The check is repeated just before the rename.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import UserError

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class OutputError(UserError):
    """An output name the command must not write to; the message names it."""


def _kind(mode: int) -> str | None:
    return next((name for test, name in _KINDS if test(mode)), None)


def _same(a: os.stat_result, b: os.stat_result) -> bool:
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def check_output(path: str | Path, *, inputs: Iterable[str | Path] = (), force: bool = False) -> Path:
    """The path to write for `path` (a symbolic link's target), or OutputError saying why not."""
    if isinstance(path, str) and path.endswith(os.sep):
        raise OutputError(f"{path}: ends in {os.sep}, a folder's name; give a file name")
    path = Path(path)
    try:
        st = os.stat(path)  # follows a link: what would be written is its target
    except FileNotFoundError:
        if path.is_symlink():
            raise OutputError(f"{path}: a symbolic link to nothing; give the file name itself") from None
        return path
    except NotADirectoryError:
        return path  # a file where a folder should be: the write fails with its own message
    for name in inputs:
        with contextlib.suppress(OSError):
            if _same(st, os.stat(name)):
                same = "" if Path(name) == path else f" ({name})"
                raise OutputError(f"{path}: is one of the command's inputs{same}; write to a new file")
    kind = _kind(st.st_mode)
    if kind is not None:
        raise OutputError(f"{path}: is {kind}, not a file; give a file name")
    if not force:
        raise OutputError(f"{path}: already exists (--force replaces it)")
    return path.resolve() if path.is_symlink() else path


def temp_beside(path: str | Path) -> Path:
    """A new hidden file name in the output's folder, for writing before `commit` (the folder is made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}.part")


def commit(tmp: str | Path, path: str | Path, *, inputs: Iterable[str | Path] = (), force: bool = False) -> Path:
    """Rename the finished `tmp` to `path` after checking `path` again; `tmp` is removed on refusal."""
    try:
        target = check_output(path, inputs=inputs, force=force)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(path)


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb", *, inputs: Iterable[str | Path] = (),
                 force: bool = False) -> Iterator:
    """Open a temporary file beside `path` for writing; on a clean exit it is synced and renamed to `path`."""
    inputs = list(inputs)
    target = check_output(path, inputs=inputs, force=force)
    tmp = temp_beside(target)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with open(fd, mode, closefd=True, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    commit(tmp, target, inputs=inputs, force=force)
