"""Whether a session's journal and `speeds.csv` can be trusted: read without trusting, and the one-line error that
points at `labrig sessions check` when they cannot (used by `Session.open` and by the check itself)."""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path

from labrig.errors import SessionError, UnsafePath
from labrig.session import untrusted
from labrig.session.journal import is_void_line
from labrig.session.manifest import StepRecord
from labrig.session.names import JOURNAL, SPEEDS

#: Columns every reader of `speeds.csv` relies on.
REQUIRED_SPEED_COLUMNS = ("run", "freq_hz", "speed_mm_s")

_STEP_ID = re.compile(r'"step_id"\s*:\s*"([^"]+)"')



@dataclass(frozen=True)
class BadLine:
    number: int  # 1-based line number in steps.jsonl
    text: str
    step_id: str | None
    torn: bool  # looks like a record cut short by a crash (its step is simply redone)
    reason: str = "not a step record"  # e.g. "field step_id: 'x' is not a step id such as r01_0010000Hz"
    overlong: bool = False  # longer than untrusted.LINE_BYTES: its text is not held (see `_quarantine`)



def fix_hint(path: Path) -> str:
    return f"run labrig sessions check {path} --repair (raw data is kept)"



def scan_journal(path: Path) -> tuple[dict[str, StepRecord], list[BadLine]]:
    """Readable records by step id, and every unreadable non-blank line."""
    records: dict[str, StepRecord] = {}
    bad: list[BadLine] = []
    if not path.exists() and not path.is_symlink():
        return records, bad
    for read in untrusted.read_lines(path, what="journal"):
        number, line = read.number, read.text
        if line is None:  # one huge line is never held in memory; --repair keeps the journal's bytes aside
            bad.append(BadLine(number, "", None, False, f"{read.length:,} bytes long, more than the "
                               f"{untrusted.LINE_BYTES:,} a step record can be", overlong=True))
            continue
        if not line.strip() or is_void_line(line):  # a voided attempt is journaled, not damage
            continue
        try:
            record = StepRecord.model_validate_json(line)
        except (ValueError, RecursionError) as exc:
            match = _STEP_ID.search(line)
            torn = line.lstrip().startswith('{"step_id"') and not line.rstrip().endswith("}")
            bad.append(BadLine(number, line, match.group(1) if match else None, torn, _reason(exc)))
            continue
        records.setdefault(record.step_id, record)
    return records, bad



def _reason(exc: ValueError | RecursionError) -> str:
    """What is wrong with a journal line, naming the field where pydantic can."""
    errors = getattr(exc, "errors", None)
    if not callable(errors) or not errors():
        return "not a step record"
    first = errors()[0]
    where = ".".join(str(p) for p in first.get("loc", ())) or "video"
    return "not JSON" if first.get("type") == "json_invalid" else f"field {where}: {first.get('msg', '')}"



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
