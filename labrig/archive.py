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
from labrig.reanalysis import Reanalysis, start_reanalysis, track_video, write_tracked
from labrig.session.store import Session


@dataclass
class ArchiveJob:
    """One session's share of an archive run: where its analysis goes and which steps are still to track."""

    session: Session
    name: str
    root: Path
    todo: list[tuple[str, dict[str, Any], str]]  # (video path, options, step id) for track_video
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
    if root is not None and (root / "analysis.json").is_file():
        stored = json.loads((root / "analysis.json").read_text())
        if stored.get("tracking") != json.loads(json.dumps(options, default=str)):
            raise SessionError(f"analysis {name!r} in {session.path.name} was made with other tracking options",
                               "choose another --name; analyses are never overwritten")
        done = {p.stem for p in (root / "tracks").glob("*.json")}
    else:
        name, root = start_reanalysis(session, name, options)
        done = set()
    from labrig.integrity import check_record

    # a video whose checksum no longer matches the journal is not analysed: `labrig resume` records it again
    damaged = {r.step_id: why for r in records if r.step_id not in done
               and (why := check_record(session.path, r)) is not None}
    todo = [(str(session.video_path(r)), options, r.step_id) for r in records
            if r.step_id not in done and r.step_id not in damaged]
    if not todo and (root / "speeds.csv").is_file() and not skip_complete:
        raise SessionError(f"analysis {name!r} already exists in {session.path.name} and is complete",
                           "choose another --name; analyses are never overwritten")
    return ArchiveJob(session, name, root, todo, len(records), damaged)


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
        results = ((job, track_video(*call)) for job, call in calls)
    else:
        futures = {executor.submit(track_video, *call): job for job, call in calls}
        results = ((futures[f], f.result()) for f in as_completed(futures))
    for job, step in results:
        write_tracked(job.root / "tracks", step)
        if on_done is not None:
            on_done(step.step_id)
    return [_finish(job) for job in jobs]
