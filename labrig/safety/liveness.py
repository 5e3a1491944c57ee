"""Is the process that runs a session still alive? Its session lock (`flock` on `.lock`) says so: the kernel
drops the lock when the process dies, so a `running` session whose lock is free has lost its process."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK = ".lock"
PROCESS_DIED = "interrupted (process died)"


def session_process_alive(session_path: Path | str) -> bool:
    """True if some process holds the session's lock (it is recording or resuming right now)."""
    path = Path(session_path) / LOCK
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return False  # no lock file: nothing ever ran, or it is not a session
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # also drops the probe's own shared lock
    return False


def displayed_status(session_path: Path | str, status: str) -> str:
    """The status `sessions list` should show: a `running` session whose process is gone is
    `interrupted (process died)`; `labrig resume` completes it."""
    if status == "running" and not session_process_alive(session_path):
        return PROCESS_DIED
    return status
