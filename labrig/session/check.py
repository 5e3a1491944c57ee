"""`labrig sessions check [--repair]`: find (and mend) damage to a session folder without losing a byte of raw data.

Checked: the manifest (restored from its copy `session.json.bak` if damaged), the journal (an unreadable line is
moved to `steps.quarantine.jsonl`, never deleted, and its step left for `resume` to record again), each journal
line against the plan, the limits, its video and timestamps (`labrig.session.verify`), the videos, the per-step
tracks against their trajectories, and the derived tables against what the journal and `tracks/` give.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from labrig.atomic import write_text_atomic
from labrig.errors import SessionError
from labrig.session import journal, verify
from labrig.session.journal import BadLine
from labrig.session.manifest import SessionManifest, StepRecord, utc_now
from labrig.session.store import JOURNAL, MANIFEST, MANIFEST_COPY, SPEEDS, Session

QUARANTINE = "steps.quarantine.jsonl"
#: Columns every reader of `speeds.csv` relies on.
REQUIRED_SPEED_COLUMNS = ("run", "freq_hz", "speed_mm_s")


@dataclass
class Finding:
    """One problem found: where, what, and what `--repair` does (or did) about it."""

    where: str
    problem: str
    repair: str | None = None
    repaired: bool = False


def fix_hint(path: Path) -> str:
    return f"run labrig sessions check {path} --repair (raw data is kept)"


# ---- reading without trusting -----------------------------------------------------------------------------------

def scan_journal(path: Path) -> tuple[dict[str, StepRecord], list[BadLine]]:
    """The attempt in force of each step, and every line that is neither a record nor a void line (the grammar
    of `labrig.session.journal`, shared with resume and analyze)."""
    if not path.exists():
        return {}, []
    parsed = journal.parse(path.read_text(encoding="utf-8", errors="replace"))
    return parsed.in_force(), parsed.bad


def harmful_lines(bad: list[BadLine], records: dict[str, StepRecord], complete: bool) -> list[BadLine]:
    """Lines that lose a step: garbage, or a torn record whose step was never redone in a 'complete' session."""
    return [b for b in bad if not b.torn or (complete and b.step_id not in records)]


def manifest_problem(folder: Path) -> str | None:
    try:
        SessionManifest.model_validate_json((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return str(exc).splitlines()[0]
    return None


def speeds_problem(path: Path) -> str | None:
    """Why `speeds.csv` at `path` cannot be used, or None (a missing file is not judged here)."""
    import pandas as pd

    try:
        table = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        return f"unreadable ({type(exc).__name__})"
    missing = [c for c in REQUIRED_SPEED_COLUMNS if c not in table.columns]
    if missing:
        return f"lacks column(s) {', '.join(missing)}"
    if pd.to_numeric(table["speed_mm_s"], errors="coerce").isna().sum() > table["speed_mm_s"].isna().sum():
        return "holds a non-numeric speed"
    return None


def require_intact(session: Session) -> None:
    """Raise a one-line `SessionError` pointing at `sessions check` if the journal or `speeds.csv` is damaged."""
    manifest = session.manifest
    records, bad = scan_journal(session.path / JOURNAL)
    harmful = harmful_lines(bad, records, manifest.status == "complete")
    if harmful:
        first = harmful[0]
        raise SessionError(f"session {session.path.name}: {JOURNAL} is damaged, line {first.number} is unreadable "
                           f"({JOURNAL} line {first.number}: {first.reason}; {len(harmful)} such line(s), that step "
                           "is not counted)", fix_hint(session.path))
    speeds = session.path / SPEEDS
    if speeds.exists():
        problem = speeds_problem(speeds)
        if problem:
            raise SessionError(f"session {session.path.name}: {SPEEDS} is damaged ({problem})",
                               fix_hint(session.path))
    elif manifest.status != "running" and any((session.path / "tracks").glob("*.json")):
        raise SessionError(f"session {session.path.name}: {SPEEDS} is missing although tracks/ holds analyses",
                           fix_hint(session.path))


# ---- the check ----------------------------------------------------------------------------------------------------

def check_session(folder: Path, repair: bool = False) -> list[Finding]:
    """Every problem of the session at `folder`; with `repair`, each repairable one is mended."""
    folder = Path(folder)
    if not (folder / MANIFEST).exists() and not (folder / MANIFEST_COPY).exists():
        raise SessionError(f"{folder} is not a labrig session (no {MANIFEST})", "give a session folder")
    findings = _check_manifest(folder, repair)
    if manifest_problem(folder) is not None:
        return findings  # nothing else can be interpreted without the manifest
    session = Session(folder)
    findings += _check_journal(session, repair)
    findings += verify.check_records(session, repair)
    findings += _check_raw_and_tracks(session)
    findings += verify.check_tracks(session, repair)
    findings += _check_derived(session, repair)
    return findings


def _check_manifest(folder: Path, repair: bool) -> list[Finding]:
    problem = manifest_problem(folder)
    copy = folder / MANIFEST_COPY
    copy_ok = copy.exists() and _valid_manifest_text(copy.read_text(encoding="utf-8", errors="replace"))
    if problem is None:
        if copy_ok:
            return []
        finding = Finding(MANIFEST_COPY, "missing or damaged", "written from the intact session.json")
        if repair:
            write_text_atomic(copy, (folder / MANIFEST).read_text(encoding="utf-8"))
            finding.repaired = True
        return [finding]
    if not copy_ok:
        return [Finding(MANIFEST, f"damaged ({problem}) and no usable {MANIFEST_COPY}", None)]
    finding = Finding(MANIFEST, f"damaged ({problem})", f"restored from {MANIFEST_COPY}")
    if repair:
        damaged = folder / f"{MANIFEST}.damaged-{utc_now().strftime('%Y%m%dT%H%M%SZ')}"
        if (folder / MANIFEST).exists():
            (folder / MANIFEST).replace(damaged)
        write_text_atomic(folder / MANIFEST, copy.read_text(encoding="utf-8"))
        finding.repaired = True
        finding.repair = f"{finding.repair or 'restored'} (the damaged file kept as {damaged.name})"
    return [finding]


def _valid_manifest_text(text: str) -> bool:
    try:
        SessionManifest.model_validate_json(text)
    except ValueError:
        return False
    return True


def _check_journal(session: Session, repair: bool) -> list[Finding]:
    manifest = session.manifest
    records, bad = scan_journal(session.journal_path)
    harmful = harmful_lines(bad, records, manifest.status == "complete")
    findings = [Finding(f"{JOURNAL} line {b.number}", "unreadable" + (f" (step {b.step_id})" if b.step_id else ""),
                        f"moved to {QUARANTINE}; labrig resume records the step again") for b in harmful]
    missing = [s.step_id for s in manifest.plan.steps() if s.step_id not in records]
    if manifest.status == "complete" and missing:
        findings.append(Finding(MANIFEST, f"status complete but {len(missing)} planned step(s) have no record "
                                          f"(first {missing[0]})", "status set to interrupted so resume records them"))
    if repair and findings:
        _quarantine(session, harmful)
        if missing:
            session.set_status("interrupted", f"sessions check: {len(missing)} step(s) to record again")
        for finding in findings:
            finding.repaired = True
    return findings


def _quarantine(session: Session, lines: list[BadLine]) -> None:
    """Append the lines to the quarantine file (kept for inspection), then drop them from the journal."""
    if not lines:
        return
    stamp = utc_now().isoformat()
    quarantine = session.path / QUARANTINE
    kept = quarantine.read_text(encoding="utf-8") if quarantine.exists() else ""
    kept += "".join(json.dumps({"line": b.number, "quarantined_utc": stamp, "text": b.text}) + "\n" for b in lines)
    write_text_atomic(quarantine, kept)
    numbers = {b.number for b in lines}
    text = session.journal_path.read_text(encoding="utf-8", errors="replace").splitlines()
    write_text_atomic(session.journal_path, "".join(line + "\n" for n, line in enumerate(text, 1) if n not in numbers))


def _check_raw_and_tracks(session: Session) -> list[Finding]:
    findings = []
    summaries = session.step_summaries(session.path)
    running = session.manifest.status == "running"  # the newest steps may still be in the analysis worker
    for record in session.steps():
        video = session.path / record.video
        if not video.exists():
            findings.append(Finding(record.video, "missing (raw video of a recorded step)", None))
        elif _sha256(video) != record.video_sha256:
            findings.append(Finding(record.video, "does not match the checksum in the journal", None))
        if record.step_id not in summaries and not running:
            findings.append(Finding(f"tracks/{record.step_id}.json", "missing or unreadable (step not analysed; "
                                    "labrig analyze SESSION re-tracks every video into a new analysis)"))
    return findings


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _check_derived(session: Session, repair: bool) -> list[Finding]:
    findings = []
    roots = [session.path] + sorted(p.parent for p in (session.path / "analyses").glob("*/tracks"))
    for root in roots:
        where = Path(session.relative(root)) / SPEEDS if root != session.path else Path(SPEEDS)
        path = root / SPEEDS
        problem = speeds_problem(path) if path.exists() else "missing"
        if problem is None:
            problem = verify.speeds_mismatch(session, root)
        if problem is None or (problem == "missing" and not any((root / "tracks").glob("*.json"))):
            continue
        finding = Finding(str(where), problem, "rebuilt from the journal and tracks/")
        if repair:
            session.rebuild_speeds(root)
            finding.repaired = True
        findings.append(finding)
    return findings
