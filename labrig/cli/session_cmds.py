"""`labrig sessions list|show` and `labrig analyze`: look at sessions and re-analyse their videos offline."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import typer
from pydantic import ValidationError
from rich.markup import escape
from rich.progress import Progress
from rich.table import Table

from labrig.atomic import write_text_atomic
from labrig.cli.common import console
from labrig.errors import ConfigError, SessionError
from labrig.session.manifest import utc_now
from labrig.session.store import Session, list_sessions
from labrig.worker import analyze_step

sessions_app = typer.Typer(help="List and inspect sessions.", no_args_is_help=True)


@sessions_app.command("list")
def sessions_list(
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help="where session folders are"),
) -> None:
    """One line per session: id, robot, bench, status, steps recorded of planned."""
    listed = list_sessions(sessions_dir)
    if not listed:
        console.print(f"no sessions under {sessions_dir}")
        return
    table = Table("session", "robot", "bench", "status", "steps", "analysed")
    for item in listed:
        folder, session = item.folder, item.session
        try:
            if session is None:
                raise SessionError(item.problem or "unreadable")
            manifest = session.manifest
            analysed = str(len(session.speeds()))
            steps = f"{len(session.steps())}/{manifest.plan.n_steps}"
        except SessionError as exc:
            table.add_row(escape(folder.name), "", "", f"[red]unreadable[/] ({escape(exc.problem)})", "", "")
            continue
        table.add_row(escape(folder.name), escape(manifest.robot_name), escape(manifest.bench.name),
                      _status(manifest.status), steps, analysed)
    console.print(table)


@sessions_app.command("show")
def sessions_show(session_path: Path = typer.Argument(..., help="a session folder")) -> None:
    """Summarise one session: provenance, instruments, plan, progress and the measured speeds."""
    session = Session.open(session_path)
    manifest = session.manifest
    plan = manifest.plan
    info = Table(show_header=False, title=escape(session.path.name))  # the session's texts are shown, not styled
    detail = f" ({escape(manifest.status_detail)})" if manifest.status_detail else ""
    info.add_row("status", _status(manifest.status) + detail)
    info.add_row("robot", escape(manifest.robot_name))
    info.add_row("bench", f"{escape(manifest.bench.name)} ({'simulated' if manifest.bench.is_simulated else 'real'})")
    for name, ident in manifest.instruments.items():
        info.add_row(escape(name), escape(ident))
    info.add_row("plan", f"{plan.start_hz / 1e3:g}–{plan.stop_hz / 1e3:g} kHz step {plan.step_hz / 1e3:g} kHz, "
                         f"{plan.volts:g} V, {plan.repeats} repeat(s), {plan.order}")
    info.add_row("steps", f"{len(session.steps())} of {plan.n_steps} recorded")
    if manifest.invocations:
        prov = manifest.invocations[0].provenance
        info.add_row("labrig", escape(f"{prov.labrig_version} (git {prov.git_commit or 'n/a'}) on {prov.host}, "
                                      f"Python {prov.python}"))
    analyses_dir = session.path / "analyses"
    is_real = analyses_dir.is_dir() and not analyses_dir.is_symlink()
    analyses = sorted(p.name for p in analyses_dir.iterdir()) if is_real else []
    info.add_row("analyses", escape(", ".join(analyses)) or "none")
    console.print(info)
    speeds = session.speeds()
    grouped = speeds.groupby("freq_hz")["speed_mm_s"].mean().dropna() if len(speeds) else speeds
    console.print(f"measured: {speeds['speed_mm_s'].notna().sum()} of {len(speeds)} analysed steps have a speed")
    if len(grouped):
        grouped = grouped.to_frame("mean")
        fwd = grouped["mean"].idxmax()
        bwd = grouped["mean"].idxmin()
        console.print(f"fastest forward: {grouped.loc[fwd, 'mean']:+.2f} mm/s at {fwd / 1e3:g} kHz; "
                      f"fastest backward: {grouped.loc[bwd, 'mean']:+.2f} mm/s at {bwd / 1e3:g} kHz")


def analyze(
    session_path: Path = typer.Argument(..., help="a session folder"),
    name: str | None = typer.Option(None, "--name", help="analysis name (folder under analyses/); default: a timestamp"),
    px_per_mm: float | None = typer.Option(None, "--px-per-mm", help="override the bench calibration"),
    forward: str | None = typer.Option(None, "--forward", help="override the forward direction (+x, -x, +y, -y, degrees)"),
    fps: float | None = typer.Option(None, "--fps", help="override the frame rate of the videos"),
    method: str | None = typer.Option(None, "--method", help="sub-pixel method: centroid or template"),
    dot_radius: float | None = typer.Option(None, "--dot-radius", help="expected dot radius in px"),
    jobs: int = typer.Option(max(1, min(2, os.cpu_count() or 1)), "--jobs", help="parallel tracking processes"),
) -> None:
    """Re-track every recorded video into analyses/<name>/ — the raw data and the live analysis stay untouched."""
    session = Session.open(session_path)
    with session.exclusive(doing="analysing"):
        _analyze(session, name, px_per_mm, forward, fps, method, dot_radius, jobs)


def _analyze(session: Session, name: str | None, px_per_mm: float | None, forward: str | None, fps: float | None,
             method: str | None, dot_radius: float | None, jobs: int) -> None:
    """`labrig analyze` with the session's lock held."""
    manifest = session.manifest
    name = name or "reanalysis-" + utc_now().strftime("%Y%m%dT%H%M%SZ")
    root = session.analysis_root(name)
    if root.exists():
        raise SessionError(f"analysis {name!r} already exists in {session.path.name}",
                           "choose another --name; analyses are never overwritten")
    options = dict(manifest.tracking)
    if method is not None and method not in ("centroid", "template"):
        raise SessionError(f"--method {method!r} is not known", "use centroid or template")
    overrides = (("px_per_mm", px_per_mm), ("forward", forward), ("fps", fps), ("method", method),
                 ("dot_radius_px", dot_radius))
    for key, value in overrides:
        if value is not None:
            options[key] = value
    _check_tracking(options)
    records = session.steps()
    if not records:
        raise SessionError(f"session {session.path.name} has no recorded steps", "record some with labrig resume")
    videos = [session.video_path(r) for r in records]  # every journal path checked before anything is written
    tracks = session.tracks_dir(root)
    write_text_atomic(root / "analysis.json", json.dumps(
        {"name": name, "created_utc": utc_now().isoformat(), "tracking": options, "steps": len(records)}, indent=2))
    context = multiprocessing.get_context("spawn")
    with Progress(console=console) as progress, ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=context) as pool:
        task = progress.add_task(f"analysing {len(records)} videos", total=len(records))
        futures = [pool.submit(analyze_step, str(video), options, str(tracks), r.step_id)
                   for r, video in zip(records, videos)]
        for future in as_completed(futures):
            future.result()
            progress.advance(task)
    table = session.rebuild_speeds(root)
    found = table["speed_mm_s"].map(lambda v: isinstance(v, float) and math.isfinite(v)).sum()
    console.print(f"analysis [bold]{name}[/]: {found} of {len(records)} steps measured → {root / 'speeds.csv'}")


def _check_tracking(options: dict) -> None:
    """Validate tracking options here, so a bad value is one line and not a worker's traceback."""
    from labrig.analysis.tracking import TrackOptions

    try:
        TrackOptions(**options)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ConfigError(f"tracking option {'.'.join(map(str, first['loc']))}: {first['msg']}",
                          "check the values given to labrig analyze") from None


def _status(status: str) -> str:
    colour = {"complete": "green", "running": "cyan", "interrupted": "yellow", "failed": "red"}[status]
    return f"[{colour}]{status}[/]"


def register(app: typer.Typer) -> None:
    app.add_typer(sessions_app, name="sessions")
    app.command("analyze")(analyze)
