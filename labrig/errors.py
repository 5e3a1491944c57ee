"""Errors a user can cause: each carries a one-line message naming the problem and the fix."""

from __future__ import annotations


class LabrigError(Exception):
    """A mistake the user can fix (bad config, CLI value, session); printed without a traceback."""

    def __init__(self, problem: str, fix: str | None = None) -> None:
        self.problem = problem
        self.fix = fix
        super().__init__(f"{problem} — {fix}" if fix else problem)


class ConfigError(LabrigError):
    """A bench file, robot profile or plan that does not validate."""


class SessionError(LabrigError):
    """A session folder that is missing, incomplete or not resumable as asked."""


class UnsafePath(SessionError):
    """A name read from a session (or given by a user) that would leave the session or follow a link."""
