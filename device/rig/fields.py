"""A configuration field: its type, default, check and what a valid value is (for the one-line error).

Kept apart from `config` so that the part specs (`device/rig/parts/`) can declare
their fields without importing the loader that iterates over them.
"""

from __future__ import annotations

import re
from typing import Any, Callable, NamedTuple


class Field(NamedTuple):
    types: type | tuple
    default: Any  # None: required
    check: Callable[[Any], bool] | None
    what: str  # what a valid value is, for the error message


NUM = (int, float)
NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def choice(*values: str) -> Field:
    """One of values; the first is the default."""
    return Field(str, values[0], lambda v: v in values, " or ".join(repr(v) for v in values))
