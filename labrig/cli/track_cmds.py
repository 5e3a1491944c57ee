"""`labrig track VIDEO`: track the painted dot in one video, print its speed, write the trajectory and a preview."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.markup import escape

from labrig.analysis.errors import AnalysisError
from labrig.cli.common import console, err_console
from labrig.errors import LabrigError
from labrig.validation import one_line

if TYPE_CHECKING:  # the tracker (cv2, numba) loads when a video is tracked, so --help starts fast
    from labrig.analysis.calibration import Calibration
    from labrig.analysis.tracking import TrackOptions, TrackSummary


def _numbers(text: str, count: int, option: str, example: str) -> tuple[float, ...]:
    """Parse "a,b[,c...]" with exactly `count` numbers, or raise a one-line LabrigError."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise LabrigError(f"cannot read {option} {text!r}",
                          f"give {count} comma-separated numbers, e.g. {option} {example}")
    return values


def _calibration(scale_points: str | None, checkerboard: Path | None, board: str,
                 square_mm: float | None) -> Calibration | None:
    """A calibration from two image points a known distance apart, or from a checkerboard image."""
    from labrig.analysis.calibration import Calibration

    if scale_points is not None and checkerboard is not None:
        raise LabrigError("--scale-points and --checkerboard both given", "calibrate with one of them")
    if scale_points is not None:
        x1, y1, x2, y2, distance = _numbers(scale_points, 5, "--scale-points", "100,400,600,400,50")
        return Calibration.from_two_points((x1, y1), (x2, y2), distance)
    if checkerboard is None:
        return None
    corners = _numbers(board.replace("x", ","), 2, "--board", "9x6")
    if square_mm is None:
        raise LabrigError("--checkerboard needs --square-mm", "give the size of one board square, e.g. --square-mm 5")
    import cv2

    image = cv2.imread(str(checkerboard), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise LabrigError(f"cannot read the checkerboard image {checkerboard}", "give a PNG/TIFF/JPEG of the board")
    return Calibration.from_checkerboard(image, (int(corners[0]), int(corners[1])), square_mm)


def _options(px_per_mm: float | None, fps: float | None, forward: str, seed: str | None, roi: str | None,
             window: str | None, method: str, dot_radius: float | None, dark: bool,
             calibration: Calibration | None = None, camera_height_mm: float | None = None,
             dot_height_mm: float = 0.0) -> TrackOptions:
    seed_xy = None if seed is None else _numbers(seed, 2, "--seed", "640,360")
    roi_box = None if roi is None else _numbers(roi, 4, "--roi", "400,200,480,320")
    span = None if window is None else _numbers(window, 2, "--window", "0.5,2.5")
    from pydantic import ValidationError

    from labrig.analysis.tracking import TrackOptions

    try:
        return TrackOptions(px_per_mm=px_per_mm, fps=fps, forward=forward, seed=seed_xy,
                            roi=None if roi_box is None else tuple(int(round(v)) for v in roi_box),
                            window=span, method=method, dot_radius_px=dot_radius,
                            polarity="dark" if dark else "bright", calibration=calibration,
                            camera_height_mm=camera_height_mm, dot_height_mm=dot_height_mm)
    except ValidationError as exc:
        if any(error["loc"] for error in exc.errors()):  # one option's value: name it as typed
            problem = f"invalid {one_line(exc, _OPTION_NAMES)}"
        else:  # a rule between options ("give px_per_mm or calibration, not both"): in the options' names
            problem = _cli_words(one_line(exc))
        raise LabrigError(problem, "see `labrig track --help`") from None


#: TrackOptions' field names as `labrig track` spells them, for its validation messages.
_OPTION_NAMES = {"px_per_mm": "--px-per-mm", "calibration": "--scale-points/--checkerboard", "fps": "--fps",
                 "forward": "--forward", "seed": "--seed", "roi": "--roi", "window": "--window",
                 "dot_radius_px": "--dot-radius", "camera_height_mm": "--camera-height-mm",
                 "dot_height_mm": "--dot-height-mm", "method": "--method"}


def _cli_words(message: str) -> str:
    """A model-level message ("give px_per_mm or calibration, not both") in the options' own names."""
    import re

    return re.sub(r"(?<![-\w])(" + "|".join(_OPTION_NAMES) + r")\b", lambda m: _OPTION_NAMES[m.group(1)], message)


def _with_se(value: float, se: float | None, unit: str) -> str:
    """`value ± se unit` with the SE to two significant figures and the value to the same decimal place."""
    if se is None or not math.isfinite(se) or se <= 0:
        return f"{value:+.3f} {unit}"
    decimals = max(0, 1 - int(math.floor(math.log10(se))))
    return f"{value:+.{decimals}f} ± {se:.{decimals}f} {unit}"


def rejected_line(summary: TrackSummary) -> str | None:
    """One line: how many frames were rejected and why (None when every frame was used)."""
    if not summary.frames_rejected and not summary.frames_masked:
        return None
    reasons = ", ".join(f"{n} {reason}" for reason, n in sorted(summary.rejected.items(), key=lambda kv: -kv[1]))
    line = f"{summary.frames_rejected} of {summary.frames} frames rejected" + (f" ({reasons})" if reasons else "")
    if summary.frames_masked:
        line += f"; {summary.frames_masked} measured with another bright object masked out"
    return line


def _one_line(summary: TrackSummary, out: Path) -> str:
    found = f"{summary.frames_found}/{summary.frames} frames"
    if summary.speed_mm_s is not None:
        speed = f"{_with_se(summary.speed_mm_s, summary.speed_se_mm_s, 'mm/s')} {summary.direction}"
        paper = f"|Δp|/Δt {summary.paper_speed_mm_s:.3f} mm/s" if summary.paper_speed_mm_s is not None else ""
        path = f"path {summary.path_length_mm:.2f} mm" if summary.path_length_mm is not None else ""
    elif summary.speed_px_s is not None:
        speed = f"{_with_se(summary.speed_px_s, summary.speed_se_px_s, 'px/s')} {summary.direction} (uncalibrated)"
        paper = path = ""
    else:
        speed, paper, path = "no speed", "", ""
    parts = [p for p in (speed, paper, found, path) if p]
    return f"{summary.video}: " + ", ".join(parts) + f" → {out}"


def track(
    video: Path = typer.Argument(
        ..., help="Video file (AVI/MP4/MKV), folder of TIFF/PNG frames, or Photron .cih/.cihx."),
    px_per_mm: float | None = typer.Option(None, "--px-per-mm", help="Image scale; without it speeds are in px/s."),
    px_per_mm_se: float = typer.Option(0.0, "--px-per-mm-se", help="Standard uncertainty of --px-per-mm (same unit)."),
    fps: float | None = typer.Option(None, "--fps", help="Frame rate, overriding the file's."),
    forward: str = typer.Option("+x", "--forward", help="Forward axis: +x, -x, +y, -y, degrees, or auto."),
    seed: str | None = typer.Option(None, "--seed", help="X,Y px near the dot in the first frame."),
    out: Path | None = typer.Option(None, "--out", help="Trajectory CSV [default: <video name>.track.csv here]."),
    overlay: Path | None = typer.Option(None, "--overlay", help="Write a PNG of the path on the first frame."),
    json_output: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    roi: str | None = typer.Option(None, "--roi", help="X,Y,W,H px to search the dot in."),
    window: str | None = typer.Option(None, "--window", help="T0,T1 s over which the speed is fitted."),
    method: str = typer.Option("centroid", "--method", help="centroid or template."),
    dot_radius: float | None = typer.Option(None, "--dot-radius", help="Expected dot radius in px."),
    dark: bool = typer.Option(False, "--dark", help="The dot is darker than the body."),
    scale_points: str | None = typer.Option(None, "--scale-points",
                                            help="X1,Y1,X2,Y2,MM: two image points MM apart on the floor."),
    checkerboard: Path | None = typer.Option(None, "--checkerboard",
                                             help="Image of a checkerboard on the floor (tilted camera)."),
    board: str = typer.Option("9x6", "--board", help="Inner corners of the checkerboard, COLSxROWS."),
    square_mm: float | None = typer.Option(None, "--square-mm", help="Checkerboard square size in mm."),
    camera_height_mm: float | None = typer.Option(None, "--camera-height-mm",
                                                  help="Lens above the floor, for the dot-height correction."),
    dot_height_mm: float = typer.Option(0.0, "--dot-height-mm", help="Height of the dot above the floor."),
) -> None:
    """Track the painted dot; print the signed speed along the forward axis and write the trajectory CSV."""
    from labrig.analysis.tracking import analyze_video, format_track_csv, plot_overlay
    from labrig.atomic import write_text_atomic

    calibration = _calibration(scale_points, checkerboard, board, square_mm)
    options = _options(px_per_mm, fps, forward, seed, roi, window, method, dot_radius, dark, calibration,
                       camera_height_mm, dot_height_mm)
    if px_per_mm is not None and px_per_mm_se:
        if not (math.isfinite(px_per_mm_se) and 0 < px_per_mm_se < 0.5 * px_per_mm):
            raise LabrigError(f"--px-per-mm-se {px_per_mm_se:g} is not a plausible uncertainty",
                              "give a positive value well below --px-per-mm, e.g. 0.05")
        options = options.model_copy(update={"px_per_mm_rel_se": px_per_mm_se / px_per_mm})
    analysis = analyze_video(video, options)
    out = out or Path(f"{video.name}.track.csv")
    write_text_atomic(out, format_track_csv(analysis.track))  # never a half-written CSV, never through a link
    if overlay is not None:
        source = analysis.first_frame if analysis.first_frame is not None else video
        plot_overlay(source, analysis.track, overlay)
    summary = analysis.summary
    if json_output:
        typer.echo(json.dumps(summary.model_dump(mode="json")))
    else:
        console.print(_one_line(summary, out), highlight=False, soft_wrap=True)
        rejected = rejected_line(summary)
        if rejected:
            console.print(rejected, highlight=False, soft_wrap=True)
        for note in summary.warnings:
            err_console.print(f"[yellow]warning:[/] {escape(note)}", highlight=False, soft_wrap=True)
    if summary.frames_found == 0:
        raise AnalysisError(f"{summary.lost_reason} (trajectory written to {out})")
    if summary.speed_mm_s is None and summary.speed_px_s is None:
        why = "; ".join(summary.warnings) or "too few usable frames for a fit"
        raise AnalysisError(f"no speed measured from {summary.frames_found} of {summary.frames} frames ({why}); "
                            f"the trajectory is in {out} — check the recording, or widen --window")


def register(app: typer.Typer) -> None:
    """Add `track` to the labrig command."""
    app.command("track")(track)
