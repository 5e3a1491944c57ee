"""`labrig analyze`: re-track a session's recorded videos into `analyses/<name>/`, never touching the raw data.

The per-video work (`track_video`) returns text instead of writing files, so it can run on any
`concurrent.futures.Executor` (a local process pool, or a cluster client); one writer in the calling process
stores every result, so the files are byte-identical whichever executor ran the work.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labrig.atomic import write_text_atomic
from labrig.errors import SessionError
from labrig.session.manifest import utc_now
from labrig.session.store import Session

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class TrackedStep:
    """One video's tracking result, ready for the writer: the trajectory (None if lost) and the summary."""

    step_id: str
    track: pd.DataFrame | None
    summary: dict[str, Any]


def track_video(video: str, options: dict[str, Any], step_id: str) -> TrackedStep:
    """Track one step's video; an unusable video (unreadable, no dot) gives a NaN-speed summary with the reason."""
    from labrig.analysis.errors import AnalysisError
    from labrig.analysis.tracking import TrackOptions, analyze_video

    try:
        result = analyze_video(Path(video), TrackOptions(**options))
    except AnalysisError as exc:
        summary: dict[str, object] = {"speed_mm_s": math.nan, "speed_se_mm_s": math.nan, "paper_speed_mm_s": math.nan,
                   "frames": 0, "frames_found": 0, "direction": None, "lost_reason": str(exc), "warnings": []}
        track = None
    else:
        summary = result.summary.model_dump(mode="json")
        found = result.track[result.track["found"].astype(bool)]
        summary["last_x_px"] = float(found["x_px"].iloc[-1]) if len(found) else None
        track = result.track
    summary["video"] = Path(video).name
    return TrackedStep(step_id, track, summary)


def write_tracked(tracks_dir: Path, step: TrackedStep) -> None:
    """`tracks/<step_id>.csv` (if tracked) and `.json` through the one step-file writer, at confined paths."""
    from labrig.analysis.tracking.files import write_step_files
    from labrig.session.paths import step_file

    for suffix in (".csv", ".json"):  # the step id is checked before anything is written
        step_file(tracks_dir.parent, tracks_dir.name, step.step_id, suffix, source="the analysis job")
    write_step_files(tracks_dir, step.step_id, step.track, step.summary)


@dataclass(frozen=True)
class Reanalysis:
    name: str
    root: Path
    steps: int
    measured: int


def start_reanalysis(session: Session, name: str | None, options: dict[str, Any]) -> tuple[str, Path]:
    """Check the name and create `analyses/<name>/` with its `analysis.json`; refuse to overwrite one."""
    name = name or "reanalysis-" + utc_now().strftime("%Y%m%dT%H%M%SZ")
    root = session.analysis_root(name)
    if root.exists():
        raise SessionError(f"analysis {name!r} already exists in {session.path.name}",
                           "choose another --name; analyses are never overwritten")
    records = session.steps()
    if not records:
        raise SessionError(f"session {session.path.name} has no recorded steps", "record some with labrig resume")
    (root / "tracks").mkdir(parents=True)
    write_text_atomic(root / "analysis.json", json.dumps(
        {"name": name, "created_utc": utc_now().isoformat(), "tracking": options, "steps": len(records)}, indent=2))
    return name, root


def reanalyze(session: Session, options: dict[str, Any], name: str | None = None,
              executor: Executor | None = None, on_done: Callable[[str], None] | None = None) -> Reanalysis:
    """Re-track every recorded video with `options` into `analyses/<name>/` and derive its `speeds.csv`.

    `executor` runs `track_video` (None: in this process, one after another); results come back here and are
    written by this process alone. `on_done(step_id)` is called after each result is stored (progress).
    """
    name, root = start_reanalysis(session, name, options)
    # every journal path is checked (confined to the session) before anything is written
    calls = [(str(session.video_path(r)), options, r.step_id) for r in session.steps()]
    if executor is None:
        results: Iterator[TrackedStep] = (track_video(*call) for call in calls)
    else:
        futures = [executor.submit(track_video, *call) for call in calls]
        results = (future.result() for future in futures)
    for step in results:
        write_tracked(root / "tracks", step)
        if on_done is not None:
            on_done(step.step_id)
    table = session.rebuild_speeds(root)
    measured = int(table["speed_mm_s"].map(lambda v: isinstance(v, float) and math.isfinite(v)).sum())
    return Reanalysis(name=name, root=root, steps=len(calls), measured=measured)
