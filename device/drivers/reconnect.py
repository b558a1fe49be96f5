"""Reopen a device that went away, with exponential backoff, bounded overall.

A USB serial device that is unplugged (or resets and re-enumerates) comes back
at the same /dev/serial/by-id/... path after a while; until then opening fails.
The drivers' reconnect() methods hand their open-and-handshake step to
``retry_with_backoff``, which retries only the errors that mean "not back
(yet)" and lets every other error (a wrong firmware version, say) through at once.
"""

from __future__ import annotations

import logging
import time

from .errors import DeviceTimeout, DeviceUnavailable, LinkClosed

log = logging.getLogger(__name__)

RETRYABLE = (DeviceUnavailable, LinkClosed, DeviceTimeout)


def retry_with_backoff(attempt, who: str, timeout_s: float, backoff: tuple[float, float] = (0.1, 2.0),
                       retry_on=RETRYABLE, clock=time.monotonic, sleep=time.sleep):
    """Call attempt() until it returns; wait backoff[0], doubling up to backoff[1], between tries.

    No attempt starts after timeout_s, so the whole call takes at most timeout_s
    plus the length of one attempt; then DeviceTimeout names the device, the
    number of attempts and the last error.
    """
    first, cap = backoff
    if first <= 0 or cap < first:
        raise ValueError(f"{who}: backoff must be (first > 0, max >= first), got {backoff!r}")
    deadline = clock() + timeout_s
    delay = first
    attempts = 0
    while True:
        attempts += 1
        try:
            return attempt()
        except retry_on as e:
            last = e
            log.debug("%s: reconnect attempt %d failed: %s", who, attempts, e)
        left = deadline - clock()
        if left <= 0:
            raise DeviceTimeout(f"{who}: did not come back within {timeout_s:g} s "
                                f"({attempts} attempts; last: {last})") from last
        sleep(min(delay, left))
        delay = min(delay * 2, cap)
