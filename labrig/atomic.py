"""Durable file writes: nothing half-written ever sits under a final name, and no link is followed.

Every file gets the mode a plain `open()` would give it (0666 filtered by the umask, e.g. 0644 under umask
022), so colleagues on shared lab storage can read what labrig writes exactly as the umask intends.
"""

from __future__ import annotations

import errno
import os
import secrets
from pathlib import Path
from typing import TextIO

from labrig.errors import UnsafePath

NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def open_nofollow(path: Path, flags: int, mode: int = 0o666) -> int:
    """`os.open` that refuses a symbolic link as the last part; a created file's mode follows the umask."""
    try:
        return os.open(path, flags | NOFOLLOW | CLOEXEC, mode)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.EMLINK):  # EMLINK is FreeBSD's answer to O_NOFOLLOW on a link
            raise UnsafePath(f"{path} is a symbolic link",
                             "labrig never follows links inside a session; replace the link by the real file") from None
        raise


def read_bytes_nofollow(path: Path, max_bytes: int | None = None) -> bytes:
    """A whole file's bytes, refusing a link as its last part, and anything but a regular file (a FIFO, a device)
    or a file above `max_bytes` (default: the table cap): see `labrig.session.untrusted`."""
    from labrig.session import untrusted  # imported here: the session package itself imports this module

    return untrusted.read_bytes(Path(path), max_bytes=untrusted.TABLE_BYTES if max_bytes is None else max_bytes)


def temp_name(final: Path, tag: str = "tmp") -> Path:
    """An unpredictable hidden name beside `final` (so no link can be planted there in advance)."""
    return final.parent / f".{final.name}.{secrets.token_hex(8)}.{tag}"


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write `data` to a fresh temp file beside `path`, fsync it, then rename it over `path`.

    The temp file is created exclusively (O_EXCL, O_NOFOLLOW) under a random name; a link at `path`
    itself is replaced, never written through.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path)
    fd = open_nofollow(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        try:
            os.replace(tmp, path)
        except IsADirectoryError:
            raise UnsafePath(f"{path} is a folder where labrig writes a file",
                             "move that folder out of the way (it is not labrig's), then retry") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def write_text_atomic(path: Path, text: str) -> None:
    """Atomic UTF-8 text write (see `write_bytes_atomic`)."""
    write_bytes_atomic(path, text.encode("utf-8"))


def append_line_durable(path: Path, line: str) -> None:
    """Append one line and fsync, so a journal line is on disk before the caller goes on; never via a link."""
    if "\n" in line:
        raise ValueError("a journal line must not contain a newline")
    fd = open_nofollow(Path(path), os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    with os.fdopen(fd, "ab") as handle:
        handle.write(line.encode("utf-8") + b"\n")
        handle.flush()
        os.fsync(handle.fileno())


def open_append_text(path: Path) -> TextIO:
    """A UTF-8 text stream appending to `path` (created with the umask's mode), refusing a link."""
    fd = open_nofollow(Path(path), os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    return os.fdopen(fd, "a", encoding="utf-8")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
