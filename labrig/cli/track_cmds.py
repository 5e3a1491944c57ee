"""`labrig track VIDEO`: track the painted dot in one video, print its speed, write the trajectory and a preview."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from pydantic import ValidationError

from analysis.errors import AnalysisError
from analysis.tracking import TrackOptions, TrackSummary, analyze_video, plot_overlay, write_track_csv
from labrig.cli.common import console, err_console
from labrig.errors import LabrigError


def _numbers(text: str | None, count: int, option: str, example: str) -> tuple[float, ...] | None:
    """Parse "a,b[,c...]" with exactly `count` numbers, or raise a one-line LabrigError."""
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise LabrigError(f"cannot read {option} {text!r}", f"give {count} comma-separated numbers, e.g. {option} {example}")
    return values


def _options(px_per_mm: float | None, fps: float | None, forward: str, seed: str | None, roi: str | None,
             window: str | None, method: str, dot_radius: float | None, dark: bool) -> TrackOptions:
    seed_xy = _numbers(seed, 2, "--seed", "640,360")
    roi_box = _numbers(roi, 4, "--roi", "400,200,480,320")
    span = _numbers(window, 2, "--window", "0.5,2.5")
    try:
        return TrackOptions(px_per_mm=px_per_mm, fps=fps, forward=forward, seed=seed_xy,
                            roi=None if roi_box is None else tuple(int(round(v)) for v in roi_box),
                            window=span, method=method, dot_radius_px=dot_radius,
                            polarity="dark" if dark else "bright")
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "options"
        message = str(first["msg"]).removeprefix("Value error, ")
        raise LabrigError(f"invalid {where}: {message}", "see `labrig track --help`") from None


def _one_line(summary: TrackSummary, out: Path) -> str:
    found = f"{summary.frames_found}/{summary.frames} frames"
    if summary.speed_mm_s is not None:
        speed = f"{summary.speed_mm_s:+.3f} ± {summary.speed_se_mm_s:.3f} mm/s {summary.direction}"
        paper = f"|Δp|/Δt {summary.paper_speed_mm_s:.3f} mm/s" if summary.paper_speed_mm_s is not None else ""
        path = f"path {summary.path_length_mm:.2f} mm" if summary.path_length_mm is not None else ""
    elif summary.speed_px_s is not None:
        speed = f"{summary.speed_px_s:+.2f} ± {summary.speed_se_px_s:.2f} px/s {summary.direction} (uncalibrated)"
        paper = path = ""
    else:
        speed, paper, path = "no speed", "", ""
    parts = [p for p in (speed, paper, found, path) if p]
    return f"{summary.video}: " + ", ".join(parts) + f" → {out}"


def track(
    video: Path = typer.Argument(..., help="Video file (AVI/MP4/MKV), folder of TIFF/PNG frames, or Photron .cih/.cihx."),
    px_per_mm: float | None = typer.Option(None, "--px-per-mm", help="Image scale; without it speeds are in px/s."),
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
) -> None:
    """Track the painted dot; print the signed speed along the forward axis and write the trajectory CSV."""
    options = _options(px_per_mm, fps, forward, seed, roi, window, method, dot_radius, dark)
    analysis = analyze_video(video, options)
    out = out or Path(f"{video.name}.track.csv")
    write_track_csv(analysis.track, out)
    if overlay is not None:
        source = analysis.first_frame if analysis.first_frame is not None else video
        plot_overlay(source, analysis.track, overlay)
    summary = analysis.summary
    if json_output:
        typer.echo(json.dumps(summary.model_dump(mode="json")))
    else:
        console.print(_one_line(summary, out), highlight=False, soft_wrap=True)
        for note in summary.warnings:
            err_console.print(f"[yellow]warning:[/] {note}", highlight=False, soft_wrap=True)
    if summary.frames_found == 0:
        raise AnalysisError(f"{summary.lost_reason} (trajectory written to {out})")


def register(app: typer.Typer) -> None:
    """Add `track` to the labrig command."""
    app.command("track")(track)
