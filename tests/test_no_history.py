"""The repository speaks of the product: no development diary in any tracked text file.

Rejected: numbered work rounds (the word "session" followed by a number or a range of numbers,
or the plural after "earlier", "previous" and the like) and references to numbered tickets
("issue" followed by a number, with or without "#"). An acquisition session of the rig is
product language and passes.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# Built from parts so that this file does not match itself.
_SESSION = "sess" + "ion"
_ISSUE = "iss" + "ue"
PATTERNS = {
    "a numbered work round": re.compile(rf"\b{_SESSION}s?\s*#?\d+", re.IGNORECASE),
    "earlier work rounds": re.compile(rf"\b(earlier|previous|prior|past|former|later)\s+{_SESSION}s\b",
                                      re.IGNORECASE),
    "a numbered ticket": re.compile(rf"\b{_ISSUE}s?\s*#\s*\d+|\b{_ISSUE}s?\s+\d+", re.IGNORECASE),
}


def tracked_text_files(root: Path) -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: no tracked files to scan")
    files = []
    for name in out.decode().split("\0"):
        path = root / name
        if name and path.is_file():
            files.append(path)
    return files


def text_of(path: Path) -> str | None:
    data = path.read_bytes()
    if b"\0" in data[:8192]:
        return None  # binary (images)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def history_hits(text: str) -> list[tuple[int, str, str]]:
    """(line number, what, the matched words) for every diary reference in text."""
    hits = []
    for no, line in enumerate(text.splitlines(), 1):
        for what, pattern in PATTERNS.items():
            for m in pattern.finditer(line):
                hits.append((no, what, m.group(0)))
    return hits


@pytest.mark.parametrize("text", [
    f"as in {_SESSION} 9", f"{_SESSION.capitalize()}s 5-8 read it", f"the earlier {_SESSION}s' figures",
    f"added in {_ISSUE} 6", f"see {_ISSUE} #12", f"{_ISSUE}#3", f"after {_SESSION}#4",
])
def test_the_check_rejects_diary_references(text):
    assert history_hits(text), text


@pytest.mark.parametrize("text", [
    f"the {_SESSION}'s pair number", f"a {_SESSION} is already running", f"{_SESSION}s of 60 s",
    f"notes belong on the {_ISSUE}", f"the {_ISSUE}s a log can have", "paper 004's 9x6 board",
])
def test_the_check_passes_product_language(text):
    assert not history_hits(text), text


def test_no_tracked_text_file_holds_development_history():
    found = []
    for path in tracked_text_files(ROOT):
        text = text_of(path)
        if text is None:
            continue
        for no, what, words in history_hits(text):
            found.append(f"{path.relative_to(ROOT)}:{no}: {what} ({words!r})")
    assert not found, "development history in the repository:\n" + "\n".join(found)
