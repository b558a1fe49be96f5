"""Errors every driver raises; each message names the device and what went wrong."""

from protocol.errors import UserError


class DeviceError(UserError):
    """A device misbehaved or refused; the message names the device."""


class DeviceTimeout(DeviceError, TimeoutError):
    """A device did not answer in time."""


class LinkClosed(DeviceError):
    """The serial link went away (unplugged, twin closed, or close() called)."""


class DeviceUnavailable(DeviceError):
    """The device cannot be opened (not plugged in, path missing, busy); reconnect() retries it."""
