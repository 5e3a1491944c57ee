"""The one writer of a step's tracking files: `<step_id>.csv` (trajectory) and `<step_id>.json` (summary).

The sweep's analysis worker, `labrig analyze` and the session store all write through `write_step_files`,
so the files never diverge. Writes are atomic (temp file, fsync, rename) and the JSON is strict: NaN and
infinities become null, which every JSON reader accepts.
"""

from __future__ import annotations

import json
import math
import os
import secrets
from pathlib import Path
from typing import Any

import pandas as pd

from labrig.analysis.tracking.pipeline import format_track_csv


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float replaced by None, recursively through dicts, lists and tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    return value


def _replace_atomically(path: Path, text: str) -> None:
    """Write `text` beside `path` under a temporary name, flush it to disk, then rename it into place.

    The temporary file is new (never through a link) and gets mode 0666 less the umask, like any file the user
    makes, so colleagues on shared storage can read what the umask lets them.
    """
    temporary = path.parent / f".{path.name}.{secrets.token_hex(8)}.part"
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_step_files(folder: str | Path, step_id: str, track: pd.DataFrame | None,
                     summary: dict[str, Any]) -> dict[str, Any]:
    """Write `folder/<step_id>.csv` (if `track` is given) and `folder/<step_id>.json`; returns the summary written.

    The CSV is written first, so a summary on disk always has its trajectory beside it.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if track is not None:
        _replace_atomically(folder / f"{step_id}.csv", format_track_csv(track))
    safe = json_safe(summary)
    _replace_atomically(folder / f"{step_id}.json", json.dumps(safe, indent=2, default=str, allow_nan=False))
    return safe
