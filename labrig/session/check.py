"""`labrig sessions check [--repair]`: find (and mend) damage to a session folder without losing a byte of raw data.

Checked: the manifest (restored from its copy `session.json.bak` if damaged), the journal (an unreadable line is
moved to `steps.quarantine.jsonl`, never deleted, and its step left for `resume` to record again), each journal
line against the plan, the limits, its video and timestamps (`labrig.session.verify`), the videos, the per-step
tracks against their trajectories, and the derived tables against what the journal and `tracks/` give.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from labrig.atomic import write_text_atomic
from labrig.errors import SessionError, UnsafePath
from labrig.session import untrusted, verify
from labrig.session.intact import BadLine, harmful_lines, scan_journal, speeds_problem
from labrig.session.manifest import SessionManifest, utc_now
from labrig.session.names import JOURNAL, MANIFEST, MANIFEST_COPY, SPEEDS
from labrig.session.store import Session

QUARANTINE = "steps.quarantine.jsonl"


@dataclass
class Finding:
    """One problem found: where, what, and what `--repair` does (or did) about it."""

    where: str
    problem: str
    repair: str | None = None
    repaired: bool = False


# ---- reading without trusting -----------------------------------------------------------------------------------


def manifest_problem(folder: Path) -> str | None:
    try:
        SessionManifest.model_validate_json(_manifest_text(folder / MANIFEST))
    except UnsafePath as exc:
        return exc.problem
    except (OSError, ValueError, RecursionError) as exc:
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return None


def _manifest_text(path: Path) -> str:
    """A manifest (or its copy) through the one reader: a regular file, not a link, FIFO or 40 GB sparse file."""
    return untrusted.read_text(path, max_bytes=untrusted.MANIFEST_BYTES, what="manifest")


def _readable_manifest_copy(copy: Path) -> bool:
    try:
        return _valid_manifest_text(_manifest_text(copy))
    except (OSError, UnsafePath):
        return False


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
    findings += _check_steady_predictions(session.path, repair)
    return findings


def _check_manifest(folder: Path, repair: bool) -> list[Finding]:
    problem = manifest_problem(folder)
    copy = folder / MANIFEST_COPY
    copy_ok = (copy.exists() or copy.is_symlink()) and _readable_manifest_copy(copy)
    if problem is None:
        if copy_ok:
            return []
        finding = Finding(MANIFEST_COPY, "missing or damaged", "written from the intact session.json")
        if repair:
            write_text_atomic(copy, _manifest_text(folder / MANIFEST))
            finding.repaired = True
        return [finding]
    if not copy_ok:
        return [Finding(MANIFEST, f"damaged ({problem}) and no usable {MANIFEST_COPY}", None)]
    finding = Finding(MANIFEST, f"damaged ({problem})", f"restored from {MANIFEST_COPY}")
    if repair:
        damaged = folder / f"{MANIFEST}.damaged-{utc_now().strftime('%Y%m%dT%H%M%SZ')}"
        if (folder / MANIFEST).exists() or (folder / MANIFEST).is_symlink():
            (folder / MANIFEST).replace(damaged)
        write_text_atomic(folder / MANIFEST, _manifest_text(copy))
        finding.repaired = True
        finding.repair = f"{finding.repair or 'restored'} (the damaged file kept as {damaged.name})"
    return [finding]


def _valid_manifest_text(text: str) -> bool:
    try:
        SessionManifest.model_validate_json(text)
    except (ValueError, RecursionError):
        return False
    return True


def _check_journal(session: Session, repair: bool) -> list[Finding]:
    manifest = session.manifest
    records, bad = scan_journal(session.journal_path)
    harmful = harmful_lines(bad, records, manifest.status == "complete")
    findings = [Finding(f"{JOURNAL} line {b.number}", "unreadable" + (f" (step {b.step_id})" if b.step_id else ""),
                        f"moved to {QUARANTINE}; labrig resume records the step again") for b in harmful]
    from labrig.adaptive_plan import session_steps

    missing = [s.step_id for s in session_steps(session.path, manifest.plan) if s.step_id not in records]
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
    kept = untrusted.read_text(quarantine, max_bytes=untrusted.JOURNAL_BYTES, root=session.path,
                               what="quarantine file") if quarantine.exists() or quarantine.is_symlink() else ""
    kept_aside = None
    if any(b.overlong for b in lines):  # its bytes are not copied into the quarantine: the whole journal is kept
        kept_aside = f"{JOURNAL}.before-repair-{utc_now().strftime('%Y%m%dT%H%M%SZ')}"
        os.link(session.journal_path, session.path / kept_aside)  # the same bytes, never overwritten below
    kept += "".join(json.dumps({"line": b.number, "quarantined_utc": stamp,
                                **({"text": None, "kept_in": kept_aside} if b.overlong else {"text": b.text})}) + "\n"
                    for b in lines)
    write_text_atomic(quarantine, kept)
    numbers = {b.number for b in lines}
    text = [line.text or "" for line in untrusted.read_lines(session.journal_path, what="journal")
            if line.number not in numbers]
    write_text_atomic(session.journal_path, "".join(line + "\n" for line in text))


def _check_raw_and_tracks(session: Session) -> list[Finding]:
    findings = []
    summaries = session.step_summaries(session.path)
    running = session.manifest.status == "running"  # the newest steps may still be in the analysis worker
    for record in session.steps():
        video = session.path / record.video
        if not video.exists() and not video.is_symlink():
            findings.append(Finding(record.video, "missing (raw video of a recorded step)", None))
            continue
        try:
            untrusted.check_video(session.path, video)
        except UnsafePath as exc:
            findings.append(Finding(record.video, f"not usable ({exc.problem})", None))
            continue
        from labrig.integrity import recording_sha256

        if recording_sha256(video) != record.video_sha256:
            findings.append(Finding(record.video, "does not match the checksum in the journal", None))
        if record.step_id not in summaries and not running:
            findings.append(Finding(f"tracks/{record.step_id}.json", "missing or unreadable (step not analysed; "
                                    "labrig analyze SESSION re-tracks every video into a new analysis)"))
    return findings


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


def _check_steady_predictions(folder: Path, repair: bool) -> list[Finding]:
    """`predictions-steady.csv` (derived, opt-in): a damaged one is moved aside (kept) for `report --steady` to
    compute again; a missing one is fine."""
    from labrig.predictions import STEADY_PREDICTIONS, read_steady_predictions

    try:
        read_steady_predictions(folder)
    except SessionError as exc:
        problem = exc.problem.replace(f"{folder / STEADY_PREDICTIONS} ", "", 1).removeprefix("is ")
        finding = Finding(STEADY_PREDICTIONS, problem, "moved aside; labrig report SESSION --steady computes it again")
        if repair:
            aside = folder / f"{STEADY_PREDICTIONS}.damaged-{utc_now().strftime('%Y%m%dT%H%M%SZ')}"
            (folder / STEADY_PREDICTIONS).replace(aside)
            finding.repaired = True
            finding.repair = f"moved aside as {aside.name}; labrig report SESSION --steady computes it again"
        return [finding]
    return []
