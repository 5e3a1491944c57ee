"""What `sessions check` verifies beyond readability: derived files against their sources, journal lines against
the plan and the limits. Each problem is a `Finding` whose repair rebuilds from raw data where it can:

- `speeds.csv` against the table rebuilt from the journal and `tracks/` (repair: rebuild);
- each `tracks/<step>.json` summary against its trajectory `tracks/<step>.csv` (frames, found frames, the speed
  refitted from the CSV's mm columns over the summary's window; repair: track the raw video again);
- each journaled step against the plan (run, frequency, voltage, frames) and the limits (`readback_freq_hz` and
  `readback_vpp` as programmed, `drive_on_s` within `safety.max_drive_on_s`, the video's frame count), and its
  timestamps sidecar (present, one row per frame, strictly increasing). Such a step cannot be trusted and raw
  data cannot be recreated: repair voids the attempt (its files are set aside, never deleted) so that
  `labrig resume` records it again.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labrig.session.manifest import StepRecord

if TYPE_CHECKING:
    from labrig.session.check import Finding
    from labrig.session.store import Session

#: Relative agreement asked of a read-back against the programmed value (the 33220A reads back what it holds).
READBACK_REL_TOL = 1e-4
#: A speed in speeds.csv or a summary must equal its source to this (mm/s; the CSVs hold 6 decimals).
SPEED_ABS_TOL = 1e-3
#: Largest trajectory or timestamps file read (bytes); a bigger one is reported, not read.
MAX_SIDE_FILE_BYTES = 64 << 20


def record_problems(session: Session, record: StepRecord) -> list[str]:
    """Why a journaled step does not agree with the plan, the limits, its video or its timestamps."""
    from labrig.drivers.camera.base import frame_count
    from labrig.integrity import FRAME_SLACK, frames_in_file

    manifest = session.manifest
    plan, bench = manifest.plan, manifest.bench
    planned = {step.step_id: step for step in plan.steps()}.get(record.step_id)
    problems = []
    if planned is None:
        return ["not a step of the plan"]
    if (record.run, record.freq_hz, record.volts) != (planned.run, planned.freq_hz, planned.volts):
        problems.append(f"run {record.run}, {record.freq_hz:g} Hz, {record.volts:g} V instead of the plan's run "
                        f"{planned.run}, {planned.freq_hz:g} Hz, {planned.volts:g} V")
    expected = frame_count(plan.record_s, record.fps)
    if abs(record.frames - expected) > FRAME_SLACK:
        problems.append(f"frames {record.frames} instead of the plan's {expected}")
    if not math.isclose(record.readback_freq_hz, record.freq_hz, rel_tol=READBACK_REL_TOL):
        problems.append(f"readback_freq_hz {record.readback_freq_hz:g} Hz for a step at {record.freq_hz:g} Hz")
    if not math.isclose(record.readback_vpp, record.generator_vpp, rel_tol=READBACK_REL_TOL):
        problems.append(f"readback_vpp {record.readback_vpp:g} Vpp for {record.generator_vpp:g} Vpp programmed")
    if not 0 <= record.drive_on_s <= bench.safety.max_drive_on_s:
        problems.append(f"drive_on_s {record.drive_on_s:g} s, over safety.max_drive_on_s = "
                        f"{bench.safety.max_drive_on_s:g} s")
    if record.volts > bench.safety.max_pzt_volts:
        problems.append(f"{record.volts:g} V over safety.max_pzt_volts = {bench.safety.max_pzt_volts:g} V")
    video = session.path / record.video
    if video.is_file():
        try:
            in_file = frames_in_file(video)
        except OSError:
            in_file = None
        if in_file is not None and in_file != record.frames:
            problems.append(f"the journal says {record.frames} frames, the video holds {in_file}")
        problem = timestamps_problem(video, record.frames)
        if problem:
            problems.append(problem)
    return problems


def timestamps_problem(video: Path, frames: int) -> str | None:
    """Why the video's `<video>.timestamps.csv` sidecar is unusable, or None."""
    import numpy as np

    from labrig.drivers.camera.writer import read_timestamps_csv, timestamps_path_for
    from labrig.errors import LabrigError

    path = timestamps_path_for(video)
    name = path.name
    if path.is_symlink() or not path.is_file():
        return f"{name} is missing"
    if path.stat().st_size > MAX_SIDE_FILE_BYTES:
        return f"{name} is larger than {MAX_SIDE_FILE_BYTES >> 20} MiB"
    try:
        times = read_timestamps_csv(path)
    except (LabrigError, OSError, ValueError, UnicodeDecodeError) as exc:
        return f"{name} is unreadable ({str(exc).splitlines()[0][:120]})"
    if len(times) != frames:
        return f"{name} has {len(times)} rows for {frames} frames"
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        return f"{name} is not strictly increasing"
    return None


def track_problem(session: Session, step_id: str, summary: dict[str, Any]) -> str | None:
    """Why `tracks/<step>.json` does not follow from `tracks/<step>.csv`, or None (a step the tracker lost, with
    no trajectory, is judged by its summary alone)."""
    import numpy as np

    from labrig.analysis import kinematics
    from labrig.analysis.tracking.pipeline import TRACK_COLUMNS

    track = session.path / "tracks" / f"{step_id}.csv"
    if not track.exists():
        return None if summary.get("frames") in (0, None) or _nan(summary.get("speed_mm_s")) else \
            f"tracks/{step_id}.csv is missing"
    table = _read_track(track)
    if isinstance(table, str):
        return table
    missing = [c for c in TRACK_COLUMNS if c not in table.columns]
    if missing:
        return f"tracks/{step_id}.csv lacks column(s) {', '.join(missing)}"
    found = table["found"].astype(bool).to_numpy() if table["found"].isin([0, 1]).all() else None
    if found is None:
        return f"tracks/{step_id}.csv has a found column that is not 0/1"
    if summary.get("frames") != len(table) or summary.get("frames_found") != int(found.sum()):
        return (f"tracks/{step_id}.json says {summary.get('frames')} frames, {summary.get('frames_found')} found; "
                f"the trajectory has {len(table)}, {int(found.sum())} found")
    raw_speed, forward = summary.get("speed_mm_s"), summary.get("forward_deg")
    if forward is None or raw_speed is None or _nan(raw_speed):
        return None
    speed = float(raw_speed)
    window = summary.get("window_s")
    columns = {c: np.asarray(table[c], dtype=float) for c in ("t_s", "x_mm", "y_mm")}
    refit = kinematics.summarize_motion(np.asarray(table["frame"]), columns["t_s"], columns["x_mm"],
                                        columns["y_mm"], float(forward), tuple(window) if window else None).speed
    if refit is None or not math.isclose(refit, speed, abs_tol=SPEED_ABS_TOL, rel_tol=1e-5):
        shown = "none" if refit is None else f"{refit:+.3f}"
        return f"tracks/{step_id}.json says {speed:+.3f} mm/s; its trajectory gives {shown} mm/s"
    return None


def speeds_mismatch(session: Session, root: Path) -> str | None:
    """Where `root/speeds.csv` differs from the table the journal and `root/tracks/` give, or None."""
    import pandas as pd

    from labrig.session.store import SPEEDS

    try:
        table = pd.read_csv(root / SPEEDS)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        return f"unreadable ({type(exc).__name__})"
    expected = _expected_speeds(session, root)
    listed = set(table.get("step_id", pd.Series(dtype=str)).dropna().astype(str))
    if listed != set(expected):
        return "out of date with tracks/ (other steps listed)"
    by_step = table.set_index(table["step_id"].astype(str))
    for step_id, row in expected.items():
        got = by_step.loc[step_id]
        if isinstance(got, pd.DataFrame):
            return f"lists step {step_id} twice"
        for column in ("run", "freq_hz", "volts", "speed_mm_s", "speed_se_mm_s", "frames", "frames_found"):
            want, have = row[column], got.get(column)
            if not _same(want, have):
                return f"step {step_id}: {column} {have} in the file, {want} from the journal and tracks/"
    return None


def _expected_speeds(session: Session, root: Path) -> dict[str, dict[str, Any]]:
    summaries = session.step_summaries(root)
    out = {}
    for record in session.steps():
        summary = summaries.get(record.step_id)
        if summary is not None:
            out[record.step_id] = {"run": record.run, "freq_hz": record.freq_hz, "volts": record.volts,
                                   "speed_mm_s": summary.get("speed_mm_s"),
                                   "speed_se_mm_s": summary.get("speed_se_mm_s"), "frames": summary.get("frames"),
                                   "frames_found": summary.get("frames_found")}
    return out


def _same(want: Any, have: Any) -> bool:
    if _nan(want) and _nan(have):
        return True
    try:
        return math.isclose(float(want), float(have), rel_tol=1e-9, abs_tol=1e-9)
    except (TypeError, ValueError):
        return False


def _nan(value: Any) -> bool:
    if value is None:
        return True
    try:
        return math.isnan(float(value))
    except (TypeError, ValueError):
        return False


def _read_track(path: Path) -> Any:
    """The trajectory table, or a one-line problem."""
    import pandas as pd

    if path.is_symlink() or not path.is_file():
        return f"tracks/{path.name} is not a regular file"
    if path.stat().st_size > MAX_SIDE_FILE_BYTES:
        return f"tracks/{path.name} is larger than {MAX_SIDE_FILE_BYTES >> 20} MiB"
    try:
        return pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError, pd.errors.ParserError) as exc:
        return f"tracks/{path.name} is unreadable ({type(exc).__name__})"


# ---- the checks, as findings with their repairs ---------------------------------------------------------------

def check_records(session: Session, repair: bool) -> list[Finding]:
    """Journal lines against plan, limits, video and timestamps; repair voids the attempt for resume to redo."""
    from labrig.integrity import set_aside
    from labrig.session.check import Finding

    findings = []
    for record in session.steps():
        problems = record_problems(session, record)
        if not problems:
            continue
        finding = Finding(f"steps.jsonl step {record.step_id} (attempt {record.attempt})", "; ".join(problems),
                          "attempt voided, its files set aside; labrig resume records the step again")
        if repair:
            set_aside(session.path, record)
            session.void_step(record, "sessions check: " + "; ".join(problems))
            finding.repaired = True
        findings.append(finding)
    if repair and findings and session.manifest.status == "complete":
        session.set_status("interrupted", f"sessions check: {len(findings)} step(s) to record again")
    return findings


def check_tracks(session: Session, repair: bool) -> list[Finding]:
    """Each live summary against its trajectory; repair tracks the raw video again (the old files are replaced
    by the analysis of the raw data, which stays untouched)."""
    from labrig.integrity import check_record
    from labrig.reanalysis import track_video, write_tracked
    from labrig.session.check import Finding

    summaries = session.step_summaries(session.path)
    findings = []
    for record in session.steps():
        summary = summaries.get(record.step_id)
        if summary is None:
            continue
        problem = track_problem(session, record.step_id, summary)
        if problem is None:
            continue
        finding = Finding(f"tracks/{record.step_id}", problem, "tracked again from the raw video")
        if repair and check_record(session.path, record) is None:
            tracked = track_video(str(session.video_path(record)), session.manifest.tracking, record.step_id)
            write_tracked(session.tracks_dir(), tracked)
            finding.repaired = True
        findings.append(finding)
    return findings
