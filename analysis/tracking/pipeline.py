"""The one entry point for tracking a video file: frames -> trajectory (px, mm) -> speed summary.

The runner, `labrig analyze` and `labrig track` all call `analyze_video`. Problems with the content (no dot,
a dot that leaves the frame, a file that stops decoding part-way) give partial results with `lost_reason`
and warnings; only a file that cannot be read at all raises `VideoError`.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel

from labrig.analysis import kinematics
from labrig.analysis.calibration import Calibration
from labrig.analysis.tracking.heading import body_axis_deg
from labrig.analysis.tracking.options import TrackOptions
from labrig.analysis.tracking.tracker import AT_EDGE, FOUND_STATUSES, MASKED_FLAG, NOT_FOUND, DotTracker
from labrig.analysis.video import VideoError, VideoSource, open_video
from labrig.analysis.video.read_ahead import ReadAhead, depth_for

TRACK_COLUMNS = ["frame", "t_s", "x_px", "y_px", "x_mm", "y_mm", "found", "quality", "status", "flags"]
# Largest bias of the position against the dot's sub-pixel phase, as tests/test_tracking_phase.py bounds it
# (measured well inside these: see docs/tracking.md); it enters the speed's SE.
BIAS_FLOOR_PX = {False: 0.01, True: 0.03}  # keyed by "the video is lossy-compressed"

Progress = Callable[[int, int | None], None]
Columns = dict[str, np.ndarray]  # the trajectory's numeric columns by name (indexing a DataFrame costs more)


class TrackSummary(BaseModel):
    """Per-video result; `.model_dump()` is what `labrig track --json` prints. Speeds are signed along forward."""

    video: str
    frames: int
    frames_found: int
    fps: float
    duration_s: float
    timestamps_from: str
    method: str
    speed_mm_s: float | None
    speed_se_mm_s: float | None
    paper_speed_mm_s: float | None
    path_length_mm: float | None
    speed_px_s: float | None
    speed_se_px_s: float | None
    direction: kinematics.Direction | None
    forward_deg: float | None
    forward_from: str
    calibration: str | None
    dot_radius_px: float | None
    reacquisitions: int
    window_s: tuple[float, float] | None
    lost_reason: str | None
    warnings: list[str]
    frames_rejected: int = 0
    rejected: dict[str, int] = {}
    frames_masked: int = 0
    speed_se_noise_mm_s: float | None = None
    speed_se_bias_mm_s: float | None = None
    speed_se_calibration_mm_s: float | None = None
    bias_floor_px: float | None = None


@dataclass
class VideoAnalysis:
    """Trajectory (`track`, columns TRACK_COLUMNS), per-frame `status`, the summary and the first frame."""

    track: pd.DataFrame
    summary: TrackSummary
    status: list[str] = field(default_factory=list)
    first_frame: np.ndarray | None = None

    def write_csv(self, path: str | Path) -> Path:
        """Write the trajectory as CSV (found as 1/0, NaN as empty)."""
        return write_track_csv(self.track, path)


def format_track_csv(track: pd.DataFrame) -> str:
    """A trajectory as CSV text with exactly TRACK_COLUMNS; found as 1/0 and lost positions as empty fields."""
    out = track.copy()
    if "status" not in out:  # a trajectory made elsewhere (an older file, a test): derive what it lacks
        out["status"] = np.where(out["found"].astype(bool), "ok", NOT_FOUND)
    if "flags" not in out:
        out["flags"] = ""
    out = out[TRACK_COLUMNS]
    out["found"] = out["found"].astype(int)
    return out.to_csv(index=False, float_format="%.6f")


def write_track_csv(track: pd.DataFrame, path: str | Path) -> Path:
    """Write a trajectory CSV (see `format_track_csv`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(format_track_csv(track), encoding="utf-8")
    return path


def analyze_video(path: str | Path, options: TrackOptions | None = None,
                  progress: Progress | None = None) -> VideoAnalysis:
    """Track the dot through the video at `path` and summarise its motion; see the module docstring."""
    options = options or TrackOptions()
    path = Path(path)
    tracker = DotTracker(options)
    frames: list[int] = []
    times: list[float] = []
    want_heading = options.forward == "auto"
    first_frame: np.ndarray | None = None
    heading_frame: tuple[np.ndarray, float, float] | None = None
    decode_problem: str | None = None
    with open_video(path, fps=options.fps) as source, ReadAhead(source, _read_ahead_depth(source)) as decoded:
        total = source.frame_count
        try:
            for index, t_s, frame in decoded:
                if first_frame is None:
                    first_frame = np.array(frame, copy=True)
                found = tracker.feed(frame)
                if found and want_heading and heading_frame is None:
                    fix = tracker.fix_at(tracker.frames_seen)
                    heading_frame = (np.array(frame, copy=True), fix.x, fix.y)
                frames.append(index)
                times.append(t_s)
                if progress is not None:
                    progress(index + 1, total)
        except VideoError as exc:
            if not frames:
                raise
            decode_problem = str(exc)
        fps, timestamps_from, lossy = source.fps, source.timestamps_from, source.lossy
        source_warnings = list(source.warnings)

    calibration = options.resolved_calibration()
    fixes = tracker.fixes()
    x_px, y_px, status = fixes.x, fixes.y, fixes.status
    masked = fixes.found & (fixes.masked > 0)
    flags = np.where(masked, MASKED_FLAG, "").tolist()
    if calibration is not None:
        x_mm, y_mm = calibration.to_mm(x_px, y_px)
    else:
        x_mm = y_mm = np.full(len(x_px), np.nan)
    found = fixes.found
    columns = {"frame": np.array(frames, dtype=np.int64), "t_s": np.array(times), "x_px": x_px, "y_px": y_px,
               "x_mm": x_mm, "y_mm": y_mm, "found": found, "quality": fixes.quality}
    track = pd.DataFrame({**columns, "status": status, "flags": flags})
    columns["masked"] = masked
    warnings = source_warnings + tracker.notes + _lost_warnings(status, tracker.reacquisitions)
    if decode_problem:
        warnings.append(decode_problem)
    forward_deg, forward_from, axis_warnings = _forward_axis(options, track, heading_frame, tracker, calibration)
    warnings += axis_warnings
    frame_size = None if first_frame is None else (first_frame.shape[1], first_frame.shape[0])
    summary = _summarize(path, options, columns, status, fps, timestamps_from, calibration, forward_deg,
                         forward_from, tracker, decode_problem, warnings, frame_size, BIAS_FLOOR_PX[lossy])
    return VideoAnalysis(track=track, summary=summary, status=status, first_frame=first_frame)


def _read_ahead_depth(source: VideoSource) -> int:
    """How many frames the reader may decode ahead of the tracker, within the read-ahead's memory budget."""
    width, height = source.size
    return depth_for(width * height * (1 if source.bit_depth <= 8 else 2))


def _forward_axis(options: TrackOptions, track: pd.DataFrame, heading_frame: tuple[np.ndarray, float, float] | None,
                  tracker: DotTracker, calibration: Calibration | None) -> tuple[float | None, str, list[str]]:
    """The forward angle in image degrees (and in floor degrees through the calibration), and its origin."""
    angle = kinematics.axis_angle_deg(options.forward)
    if angle is not None:
        return angle, f"given ({options.forward})", []
    found = track[track["found"]]
    if found.empty:
        return None, "auto (no positions)", []
    axis: float | None = None
    origin = "auto (body orientation)"
    if heading_frame is not None and tracker.dot_radius_px:
        frame, hx, hy = heading_frame
        axis = body_axis_deg(frame, hx, hy, tracker.dot_radius_px)
        if axis is not None and calibration is not None:
            axis = calibration.direction_to_mm(hx, hy, axis)
    x, y = (found["x_mm"], found["y_mm"]) if calibration is not None else (found["x_px"], found["y_px"])
    warnings = []
    if axis is None:
        axis = kinematics.principal_axis_deg(x, y)
        origin = "auto (direction of motion)"
        warnings.append("forward 'auto': no elongated body found around the dot; using the direction of motion")
    if axis is None:
        return None, "auto (undetermined)", warnings + ["forward 'auto': too few positions for an axis"]
    warnings.append("forward 'auto' cannot tell front from back; the net motion is taken as forward — give the "
                    "forward axis to measure backward motion")
    return kinematics.orient_by_motion(axis, found["t_s"].to_numpy(), x.to_numpy(), y.to_numpy()), origin, warnings


def _lost_warnings(status: list[str], reacquisitions: int) -> list[str]:
    counts = Counter(s for s in status if s not in FOUND_STATUSES)
    notes = [f"{n} frames {reason}" for reason, n in sorted(counts.items())]
    if reacquisitions:
        notes.append(f"dot re-acquired {reacquisitions} times by full-frame search")
    return notes


def _near_border(track: Columns, row: int, frame_size: tuple[int, int] | None, margin: float) -> bool:
    if frame_size is None:
        return False
    width, height = frame_size
    x, y = float(track["x_px"][row]), float(track["y_px"][row])
    return min(x, y, width - 1 - x, height - 1 - y) < margin


def _lost_reason(status: list[str], track: Columns, decode_problem: str | None,
                 frame_size: tuple[int, int] | None = None, dot_radius_px: float | None = None) -> str | None:
    """One line on why frames are missing: no dot at all, the dot left the frame, decoding stopped, or counts."""
    n = len(status)
    found = track["found"]
    if not found.any():
        return (f"no dot found in any of the {n} frames — give a seed point on the dot, a dot radius hint, or the "
                "dot's polarity")
    lost = int((~found).sum())
    last_found = int(np.flatnonzero(found)[-1])
    tail = status[last_found + 1:]
    x, y = track["x_px"], track["y_px"]
    step = float(np.nanmedian(np.hypot(np.diff(x), np.diff(y)))) if found.sum() > 1 else 0.0
    margin = 3.0 * (dot_radius_px or 8.0) + 3.0 * (step if math.isfinite(step) else 0.0)
    exited = AT_EDGE in status[last_found + 1:last_found + 4] or _near_border(track, last_found, frame_size, margin)
    if tail and all(s in (AT_EDGE, NOT_FOUND) for s in tail) and exited:
        t = float(track["t_s"][last_found + 1])
        return f"dot left the frame at frame {int(track['frame'][last_found + 1])} (t = {t:.3f} s); " \
               f"{len(tail)} frames after it have no position"
    if decode_problem:
        return decode_problem
    if lost:
        reasons = Counter(s for s in status if s not in FOUND_STATUSES).most_common(1)[0][0]
        return f"{lost} of {n} frames lost (mostly {reasons})"
    return None


def _summarize(path: Path, options: TrackOptions, track: Columns, status: list[str], fps: float,
               timestamps_from: str, calibration: Calibration | None, forward_deg: float | None,
               forward_from: str, tracker: DotTracker, decode_problem: str | None,
               warnings: list[str], frame_size: tuple[int, int] | None, bias_floor_px: float) -> TrackSummary:
    frame, t, found = track["frame"], track["t_s"], track["found"]
    px = mm = None
    image_forward = forward_deg
    middle = _middle(track)
    if forward_deg is not None:
        if calibration is not None:
            scale = calibration.px_per_mm_at(*middle)
            mm = kinematics.summarize_motion(frame, t, track["x_mm"], track["y_mm"], forward_deg, options.window,
                                             options.stationary_mm_s, bias_floor_px / scale, 1.0 / scale,
                                             calibration.scale_rel_se)
            image_forward = calibration.image_angle_deg(*middle, forward_deg)
        # Without a scale there is no mm/s threshold for "stationary"; only the 3 SE test applies.
        stationary_px_s = options.stationary_mm_s * calibration.px_per_mm_at(*middle) if calibration else 0.0
        px = kinematics.summarize_motion(frame, t, track["x_px"], track["y_px"], image_forward, options.window,
                                         stationary_px_s, bias_floor_px, 1.0)
    if calibration is None:
        warnings.append("no calibration: mm columns and mm/s figures are empty — give px_per_mm")
    if options.window is not None and px is not None and px.points < 3:
        warnings.append(f"window {options.window} s holds {px.points} found frames; no speed fitted")
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    return TrackSummary(
        video=path.name, frames=len(t), frames_found=int(found.sum()), fps=fps, duration_s=duration,
        timestamps_from=timestamps_from, method=options.method,
        speed_mm_s=_finite(mm.speed if mm else None), speed_se_mm_s=_finite(mm.speed_se if mm else None),
        paper_speed_mm_s=_finite(mm.paper_speed if mm else None),
        path_length_mm=_finite(mm.path_length if mm else None),
        speed_px_s=_finite(px.speed if px else None), speed_se_px_s=_finite(px.speed_se if px else None),
        direction=(mm or px).direction if (mm or px) else None,
        forward_deg=None if forward_deg is None else round(forward_deg, 3), forward_from=forward_from,
        calibration=calibration.source if calibration else None,
        dot_radius_px=None if tracker.dot_radius_px is None else round(tracker.dot_radius_px, 3),
        reacquisitions=tracker.reacquisitions, window_s=options.window,
        lost_reason=_lost_reason(status, track, decode_problem, frame_size, tracker.dot_radius_px),
        warnings=warnings, frames_rejected=int((~found).sum()),
        rejected=dict(sorted(Counter(s for s in status if s not in FOUND_STATUSES).items())),
        frames_masked=int(track["masked"].sum()),
        speed_se_noise_mm_s=_finite(mm.se_noise if mm else None),
        speed_se_bias_mm_s=_finite(mm.se_bias if mm else None),
        speed_se_calibration_mm_s=_finite(mm.se_calibration if mm else None), bias_floor_px=bias_floor_px)


def _middle(track: Columns) -> tuple[float, float]:
    """The median found position (px), where the calibration's local scale and angle are taken."""
    found = track["found"]
    if not found.any():
        return 0.0, 0.0
    return float(np.median(track["x_px"][found])), float(np.median(track["y_px"][found]))


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None
