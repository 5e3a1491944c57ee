"""Fault injection shared by the tests and the soak benchmark; nothing on labrig's run path imports it."""

from __future__ import annotations

import os
import shutil
from pathlib import Path


def fill_disk(folder: Path) -> list[Path]:
    """Take every free byte (down to 4 KiB) of the file system holding `folder`; returns the ballast files."""
    ballast: list[Path] = []
    size = shutil.disk_usage(folder).free
    while size >= 4096:
        path = folder / f"ballast{len(ballast)}"
        try:
            with open(path, "wb") as handle:
                os.posix_fallocate(handle.fileno(), 0, size)
            ballast.append(path)
        except OSError:
            path.unlink(missing_ok=True)
            size //= 2
            continue
        size = shutil.disk_usage(folder).free
    return ballast
