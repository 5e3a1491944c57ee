"""Whether a session's journal and `speeds.csv` can be trusted: read without trusting, and the one-line error that
points at `labrig sessions check` when they cannot (used by `Session.open` and by the check itself)."""

from __future__ import annotations

import io
from pathlib import Path

from labrig.errors import SessionError, UnsafePath
from labrig.session import journal, untrusted
from labrig.session.journal import BadLine
from labrig.session.manifest import StepRecord
from labrig.session.names import JOURNAL, SPEEDS

#: Columns every reader of `speeds.csv` relies on.
REQUIRED_SPEED_COLUMNS = ("run", "freq_hz", "speed_mm_s")




def fix_hint(path: Path) -> str:
    return f"run labrig sessions check {path} --repair (raw data is kept)"


def scan_journal(path: Path) -> tuple[dict[str, StepRecord], list[BadLine]]:
    """The attempt in force of each step and every bad line, by the journal's one grammar
    (`labrig.session.journal`: void lines are part of it, the latest unvoided attempt is in force), read through
    the one reader (a regular file, streamed, an overlong line never held in memory)."""
    if not path.exists() and not path.is_symlink():
        return {}, []
    parsed = journal.Journal()
    for read in untrusted.read_lines(path, what="journal"):
        if read.text is None:  # one huge line is never held in memory; --repair keeps the journal's bytes aside
            parsed.bad.append(BadLine(read.number, "", None, False, f"{read.length:,} bytes long, more than the "
                                      f"{untrusted.LINE_BYTES:,} a step record can be", overlong=True))
            continue
        if not read.text.strip():
            continue
        item = journal.classify(read.number, read.text)
        if isinstance(item, journal.VoidLine):
            parsed.voids.append(item)
        elif isinstance(item, BadLine):
            parsed.bad.append(item)
        else:
            parsed.records.append((read.number, item))
    return parsed.in_force(), parsed.bad


def harmful_lines(bad: list[BadLine], records: dict[str, StepRecord], complete: bool) -> list[BadLine]:
    """Lines that lose a step: garbage, or a torn record whose step was never redone in a 'complete' session."""
    return [b for b in bad if not b.torn or (complete and b.step_id not in records)]



def speeds_problem(path: Path) -> str | None:
    """Why `speeds.csv` at `path` cannot be used, or None (a missing file is not judged here)."""
    import pandas as pd

    try:
        table = pd.read_csv(io.BytesIO(untrusted.read_bytes(path, max_bytes=untrusted.TABLE_BYTES, what="table")))
    except UnsafePath as exc:
        return f"unreadable ({exc.problem})"
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        return f"unreadable ({type(exc).__name__})"
    missing = [c for c in REQUIRED_SPEED_COLUMNS if c not in table.columns]
    if missing:
        return f"lacks column(s) {', '.join(missing)}"
    if pd.to_numeric(table["speed_mm_s"], errors="coerce").isna().sum() > table["speed_mm_s"].isna().sum():
        return "holds a non-numeric speed"
    return None



def require_intact(folder: Path, status: str) -> None:
    """Raise a one-line `SessionError` pointing at `sessions check` if the journal or `speeds.csv` of the session in
    `folder` (whose manifest status is `status`) is damaged."""
    records, bad = scan_journal(folder / JOURNAL)
    harmful = harmful_lines(bad, records, status == "complete")
    if harmful:
        first = harmful[0]
        raise SessionError(f"session {folder.name}: {JOURNAL} is damaged, line {first.number} is unreadable "
                           f"({JOURNAL} line {first.number}: {first.reason}; {len(harmful)} such line(s), that step "
                           "is not counted)", fix_hint(folder))
    speeds = folder / SPEEDS
    if speeds.exists():
        problem = speeds_problem(speeds)
        if problem:
            raise SessionError(f"session {folder.name}: {SPEEDS} is damaged ({problem})",
                               fix_hint(folder))
    elif status != "running" and any((folder / "tracks").glob("*.json")):
        raise SessionError(f"session {folder.name}: {SPEEDS} is missing although tracks/ holds analyses",
                           fix_hint(folder))
