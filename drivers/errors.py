"""Errors from instruments and cameras; the message is one line naming the problem and the fix."""


class DriverError(Exception):
    """Base of every driver error."""
