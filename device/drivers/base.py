"""The life cycle the drivers share: open, close, connected, reconnect with backoff, the link fault, counters.

A driver subclasses ``Driver``, implements ``open`` / ``close`` and
``_link_open`` (whether its handle is held), and records a lost link with
``_link_lost``: the first reason is kept (the driver logs it in its own words)
and later calls refuse at once until a reconnect. ``reconnect`` closes, retries
``_reconnect_attempt`` (by default ``open``) with the shared exponential
backoff, and counts the reconnects. ``counters`` adds ``reconnects`` to the
driver's own ``_link_counters``.
"""

from __future__ import annotations

import logging
import time

from .reconnect import retry_with_backoff

log = logging.getLogger(__name__)


class Driver:
    def __init__(self, name: str, clock=time.monotonic, sleep=time.sleep):
        """clock / sleep: what reconnect() waits with (injectable so tests need not wait)."""
        self.name = name
        self.reconnects = 0
        self._link_error: str | None = None
        self._clock = clock
        self._sleep = sleep

    # ---- what a driver provides -----------------------------------------------------------
    def open(self):
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _link_open(self) -> bool:
        """Whether the driver holds an open handle on its link."""
        raise NotImplementedError

    def _who(self) -> str:
        return self.name

    def _link_counters(self) -> dict[str, int]:
        return {}

    def _reconnect_attempt(self):
        """One try at getting the device back; raises a retryable error while it is not back."""
        self.open()

    # ---- shared ---------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """True while the link is open and nothing has found it gone since it was opened."""
        return self._link_open() and self._link_error is None

    @property
    def link_fault(self) -> str | None:
        """Why the link was found gone (the first sign of it), until it is opened again."""
        return self._link_error

    def _link_lost(self, why: str) -> bool:
        """Record that the link is gone; only the first reason is kept. True if it was the first."""
        if self._link_error is not None:
            return False
        self._link_error = why
        return True

    def reconnect(self, timeout_s: float = 10.0, backoff: tuple[float, float] = (0.1, 2.0)):
        """Close, then retry _reconnect_attempt with exponential backoff; DeviceTimeout naming the device
        if it is not back within timeout_s (an error that is not "not back yet" fails at once)."""
        self.close()
        retry_with_backoff(self._reconnect_attempt, self._who(), timeout_s, backoff,
                           clock=self._clock, sleep=self._sleep)
        self.reconnects += 1
        log.info("%s: reconnected (%d so far)", self._who(), self.reconnects)
        return self

    @property
    def counters(self) -> dict[str, int]:
        """Link health: the driver's own counts and the reconnects."""
        return {**self._link_counters(), "reconnects": self.reconnects}

    def __enter__(self):
        return self if self._link_open() else self.open()

    def __exit__(self, *exc):
        self.close()
