"""`labrig analyze SESSION… | --all DIR`: re-track many sessions' videos on one executor, one task per video.

Workers get a video's path (shared storage), never its bytes; every result comes back to this process, which
writes it with the same writer as a one-session `analyze` (`labrig.reanalysis.write_tracked`), so the tables
are byte-identical whatever ran the work. A step whose `tracks/<step>.json` exists is done: an interrupted run
restarted with the same command (same `--name`) tracks only what is missing.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labrig.errors import SessionError
from labrig.reanalysis import Reanalysis, TrackedStep, start_reanalysis, track_video, write_tracked
from labrig.session.manifest import StepRecord
from labrig.session.store import Session


@dataclass
class ArchiveJob:
    """One session's share of an archive run: where its analysis goes and which steps are still to track."""

    session: Session
    name: str
    root: Path
    todo: list[tuple[str, dict[str, Any], str, str, StepRecord]]  # checked_track's arguments
    steps: int
    damaged: dict[str, str] = field(default_factory=dict)  # step id -> why its video is not trusted


def archive_name(overrides: dict[str, Any]) -> str:
    """A default analysis name that the same command gives again (so a restart finds its own work)."""
    text = json.dumps(overrides, sort_keys=True, default=str)
    return "archive-" + hashlib.sha256(text.encode()).hexdigest()[:8]


def prepare(session: Session, options: dict[str, Any], name: str | None, skip_complete: bool = True) -> ArchiveJob:
    """Start `analyses/<name>/`, or pick up an interrupted one made with the same options (others refuse).

    A complete one is skipped (an archive run restarted), or refused with `skip_complete=False` (one session named
    again: that is a new analysis under a name already taken).
    """
    records = session.steps()
    root = session.analysis_root(name) if name else None
    if name and root is not None and (root / "analysis.json").is_file():
        stored = json.loads((root / "analysis.json").read_text())
        if stored.get("tracking") != json.loads(json.dumps(options, default=str)):
            raise SessionError(f"analysis {name!r} in {session.path.name} was made with other tracking options",
                               "choose another --name; analyses are never overwritten")
        done = {p.stem for p in (root / "tracks").glob("*.json")}
    else:
        name, root = start_reanalysis(session, name, options)
        done = set()
    todo = [(str(session.video_path(r)), options, r.step_id, str(session.path), r) for r in records
            if r.step_id not in done]
    if not todo and (root / "speeds.csv").is_file() and not skip_complete:
        raise SessionError(f"analysis {name!r} already exists in {session.path.name} and is complete",
                           "choose another --name; analyses are never overwritten")
    return ArchiveJob(session, name, root, todo, len(records))


@dataclass
class Damaged:
    """A video that was not tracked because it no longer matches its journal entry (see `checked_track`)."""

    step_id: str
    why: str


def checked_track(video: str, options: dict[str, Any], step_id: str, session_dir: str,
                  record: StepRecord) -> TrackedStep | Damaged:
    """Verify the video against its journaled checksum, then track it: on the worker, which reads the file anyway,
    so an archive's checksums are computed in parallel and not by the one writer. A video that does not match is
    not analysed (`labrig resume` records it again)."""
    from labrig.integrity import check_record

    why = check_record(Path(session_dir), record)
    return Damaged(step_id, why) if why is not None else track_video(video, options, step_id)


def _finish(job: ArchiveJob) -> Reanalysis:
    import math

    import pandas as pd

    done = job.root / "speeds.csv"
    table = pd.read_csv(done) if not job.todo and done.is_file() else job.session.rebuild_speeds(job.root)
    measured = int(table["speed_mm_s"].map(lambda v: isinstance(v, float) and math.isfinite(v)).sum())
    return Reanalysis(name=job.name, root=job.root, steps=job.steps, measured=measured)


def run_archive(jobs: list[ArchiveJob], executor: Executor | None = None,
                on_done: Callable[[str], None] | None = None) -> list[Reanalysis]:
    """Track every job's missing videos on `executor` (None: here), write each result, derive `speeds.csv`."""
    calls = [(job, call) for job in jobs for call in job.todo]
    if executor is None:
        results = ((job, checked_track(*call)) for job, call in calls)
    else:
        futures = {executor.submit(checked_track, *call): job for job, call in calls}
        results = ((futures[f], f.result()) for f in as_completed(futures))
    for job, step in results:
        if isinstance(step, Damaged):
            job.damaged[step.step_id] = step.why
        else:
            write_tracked(job.root / "tracks", step)
        if on_done is not None:
            on_done(step.step_id)
    return [_finish(job) for job in jobs]
