"""`labrig sessions list|show|check` and `labrig analyze`: look at sessions, mend them, re-analyse their videos."""

from __future__ import annotations

import json
import os
from pathlib import Path

import typer
from rich.table import Table

from labrig.cli.cluster_cmds import scheduler_file_option, scheduler_option
from labrig.cli.common import SESSION_HELP, SESSIONS_DIR_HELP, console, on_interrupt, open_session, plural
from labrig.errors import ConfigError
from labrig.terminal_text import shown
from labrig.validation import one_line

sessions_app = typer.Typer(help="List, inspect and check sessions.", no_args_is_help=True)


@sessions_app.command("list")
def sessions_list(
    given_dir: Path | None = typer.Option(None, "--sessions-dir", help=SESSIONS_DIR_HELP + " [default: sessions]"),
) -> None:
    """One line per session: id, robot, bench, status, steps recorded of planned."""
    from labrig.errors import SessionError
    from labrig.session.store import list_sessions

    sessions_dir = given_dir or Path("sessions")
    if sessions_dir.exists() and not sessions_dir.is_dir():
        raise SessionError(f"{sessions_dir} is a file, not a folder of sessions", "give the folder with --sessions-dir")
    if not sessions_dir.exists():
        if given_dir is not None:
            raise SessionError(f"the sessions folder {sessions_dir} does not exist",
                               "check the path given to --sessions-dir")
        console.print(f"no sessions yet: {sessions_dir}/ does not exist (labrig run-sweep creates it)")
        return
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
            table.add_row(shown(folder.name), "", "", f"[red]unreadable[/] ({shown(exc.problem)})", "", "")
            continue
        table.add_row(shown(folder.name), shown(manifest.robot_name), shown(manifest.bench.name),
                      _status(manifest.status, folder), steps, analysed)
    console.print(table)


@sessions_app.command("show")
def sessions_show(
    session_ref: str = typer.Argument("latest", metavar="SESSION", help=SESSION_HELP),
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help=SESSIONS_DIR_HELP),
    as_json: bool = typer.Option(False, "--json", help="print the summary (steps, forward_peak, backward_peak, "
                                 "...) as JSON"),
) -> None:
    """Summarise one session (the latest by default): provenance, instruments, plan, progress, measured peaks."""
    from labrig.data import SessionData
    from labrig.session.summary import describe_peak, planned_steps, session_summary

    session = open_session(session_ref, sessions_dir)
    if as_json:
        from labrig.live.jsonsafe import finite

        typer.echo(json.dumps(finite(session_summary(session)), indent=2, allow_nan=False))
        return
    data = SessionData(session)  # the notebook API: the same statistics as the report
    manifest = data.manifest
    plan = manifest.plan
    info = Table(show_header=False, title=shown(data.path.name))  # the session's texts are shown, not styled
    detail = f" ({shown(manifest.status_detail)})" if manifest.status_detail else ""
    info.add_row("status", _status(manifest.status) + detail)
    info.add_row("robot", shown(manifest.robot_name))
    info.add_row("bench", f"{shown(manifest.bench.name)} ({'simulated' if manifest.bench.is_simulated else 'real'})")
    for name, ident in manifest.instruments.items():
        info.add_row(shown(name), shown(ident))
    grid = (f"adaptive (coarse step {plan.step_hz / 1e3:g} kHz, budget {plan.adaptive.budget} frequencies, "
            f"min step {plan.adaptive.min_step_hz / 1e3:g} kHz)" if plan.adaptive is not None
            else f"step {plan.step_hz / 1e3:g} kHz")
    info.add_row("plan", f"{plan.start_hz / 1e3:g}–{plan.stop_hz / 1e3:g} kHz {grid}, "
                         f"{plan.volts:g} V, {plural(plan.repeats, 'repeat')}, {plan.order}")
    planned = planned_steps(session)
    more = f" (decided so far; at most {plan.n_steps})" if plan.adaptive is not None else ""
    info.add_row("steps", f"{int(data.steps['in_force'].sum())} of {planned} recorded{more}")
    if manifest.invocations:
        prov = manifest.invocations[0].provenance
        info.add_row("labrig", shown(f"{prov.labrig_version} (git {prov.git_commit or 'n/a'}) on {prov.host}, "
                                      f"Python {prov.python}"))
    info.add_row("analyses", shown(", ".join(data.analyses)) or "none")
    console.print(info)
    speeds = data.speeds
    console.print(f"measured: {speeds['speed_mm_s'].notna().sum()} of {plural(len(speeds), 'analysed step')} "
                  "have a speed")
    summary = data.summary.dropna(subset=["mean_mm_s"])
    if len(summary):
        freqs, means = summary["freq_hz"].to_numpy(float), summary["mean_mm_s"].to_numpy(float)
        fwd, bwd = int(means.argmax()), int(means.argmin())
        found = data.peak_set
        # a direction is named only where the sign says so and the peak estimator finds it significant
        fastest = [f"fastest forward: {means[fwd]:+.2f} mm/s at {freqs[fwd] / 1e3:g} kHz"
                   if means[fwd] > 0 and found.peaks.forward is not None else "no significant forward motion",
                   f"fastest backward: {means[bwd]:+.2f} mm/s at {freqs[bwd] / 1e3:g} kHz"
                   if means[bwd] < 0 and found.peaks.backward is not None else "no significant backward motion"]
        console.print("; ".join(fastest))
        console.print(f"forward peak: {describe_peak(found.peaks.forward)}")
        console.print(f"backward peak: {describe_peak(found.peaks.backward)}")
        if found.se_kind:
            console.print(f"(± are standard errors: {found.se_kind}, propagated through the peak fit)")


def analyze(
    session_refs: list[str] = typer.Argument(None, metavar="SESSION...", help=SESSION_HELP + " (several allowed)"),
    all_dir: Path | None = typer.Option(None, "--all", help="re-analyse every session under this folder"),
    name: str | None = typer.Option(None, "--name", help="analysis name (folder under analyses/); default: a "
                                    "timestamp for one session, archive-<hash of the options> for several"),
    px_per_mm: float | None = typer.Option(None, "--px-per-mm", help="override the bench calibration"),
    forward: str | None = typer.Option(None, "--forward",
                                       help="override the forward direction (+x, -x, +y, -y, degrees)"),
    fps: float | None = typer.Option(None, "--fps", help="override the frame rate of the videos"),
    method: str | None = typer.Option(None, "--method", help="sub-pixel method: centroid or template"),
    dot_radius: float | None = typer.Option(None, "--dot-radius", help="expected dot radius in px"),
    jobs: int = typer.Option(max(1, min(2, os.cpu_count() or 1)), "--jobs", min=1, help="parallel tracking processes"),
    scheduler: str = scheduler_option(),
    scheduler_file: Path | None = scheduler_file_option(),
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help=SESSIONS_DIR_HELP),
) -> None:
    """Re-track every recorded video into analyses/<name>/ — the raw data and the live analysis stay untouched."""
    on_interrupt("analyze stopped; the steps tracked so far are kept under analyses/<name>/ (raw data untouched): "
                 "run the same command with the same --name to continue")
    from contextlib import ExitStack

    from rich.progress import Progress

    from labrig.archive import archive_name, prepare, run_archive
    from labrig.executor import local_pool, open_executor, parse_scheduler

    where = parse_scheduler(scheduler, scheduler_file)
    sessions = _sessions_to_analyze(session_refs or [], all_dir, sessions_dir)
    if method is not None and method not in ("centroid", "template"):
        raise ConfigError(f"--method {method!r} is not known", "use centroid or template")
    overrides = {key: value for key, value in (("px_per_mm", px_per_mm), ("forward", forward), ("fps", fps),
                                               ("method", method), ("dot_radius_px", dot_radius))
                 if value is not None}
    if name is None and len(sessions) > 1:
        name = archive_name(overrides)
    planned = []
    for session in sessions:
        options = {**session.manifest.tracking, **overrides}
        _check_tracking(options)
        planned.append((session, options))
    with ExitStack() as locks:
        for session in sessions:  # one process analyses a session at a time; taken before anything is written
            locks.enter_context(session.exclusive(doing="analysing"))
        work = [prepare(session, options, name, skip_complete=len(sessions) > 1) for session, options in planned]
        total = sum(len(job.todo) for job in work)
        with Progress(console=console) as progress, open_executor(where, local_pool(max(1, jobs))) as executor:
            task = progress.add_task(f"analysing {plural(total, 'video')} on {where.describe()}", total=total)
            done = run_archive(work, executor, on_done=lambda _: progress.advance(task))
    for job in work:
        for step_id, why in job.damaged.items():
            console.print(f"[yellow]warning:[/] {shown(job.session.path.name)} step {step_id} not analysed: "
                          f"{shown(why)} — labrig resume {job.session.path} records it again (the damaged file is "
                          "kept aside)")
    for job, result in zip(work, done):
        skipped = result.steps - len(job.todo)
        note = f" ({skipped} already done)" if skipped else ""
        console.print(f"analysis [bold]{result.name}[/]: {result.measured} of {plural(result.steps, 'step')} "
                      f"measured{note} → {result.root / 'speeds.csv'}")


def _sessions_to_analyze(refs: list[str], all_dir: Path | None, sessions_dir: Path) -> list:
    """The sessions named, or every session under `--all DIR`; each once."""
    from labrig.session.find import session_folders
    from labrig.session.store import Session

    if all_dir is not None and refs:
        raise ConfigError("both SESSION and --all are given", "give sessions, or --all DIR, not both")
    if all_dir is not None:
        folders = session_folders(all_dir)
        if not folders:
            raise ConfigError(f"no sessions under {all_dir}", "give the folder that holds the session folders")
        return [Session.open(folder) for folder in folders]
    if not refs:
        raise ConfigError("no session given", "name one or more sessions, or --all DIR")
    sessions = [open_session(ref, sessions_dir) for ref in refs]
    paths = [s.path.resolve() for s in sessions]
    if len(set(paths)) != len(paths):
        raise ConfigError("the same session is given twice", "name each session once")
    return sessions


@sessions_app.command("check")
def sessions_check(
    session_ref: str = typer.Argument("latest", metavar="SESSION", help=SESSION_HELP),
    repair: bool = typer.Option(False, "--repair", help="mend what can be mended (raw data is never deleted)"),
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help=SESSIONS_DIR_HELP),
) -> None:
    """Verify journal, manifest, videos, tracks and derived tables; --repair rebuilds and quarantines."""
    from labrig.errors import SessionError
    from labrig.session.check import check_session
    from labrig.session.find import resolve_session

    folder = resolve_session(session_ref, sessions_dir)
    findings = check_session(folder, repair=repair)
    if not findings:
        console.print(f"[green]session {shown(folder.name)} is intact[/]: journal, manifest, videos, tracks and "
                      "derived tables agree")
        return
    for item in findings:
        action = (f"[green]repaired[/]: {item.repair}" if item.repaired else
                  f"--repair: {item.repair}" if item.repair else "[red]cannot be repaired here[/]")
        console.print(f"{shown(item.where)}: {shown(item.problem)} — {action}", highlight=False)
    left = [f for f in findings if not f.repaired]
    if left:
        hint = (f"run labrig sessions check {folder} --repair" if any(f.repair for f in left)
                else "the raw data listed cannot be recreated; re-record those steps or restore them")
        raise SessionError(f"session {folder.name}: {plural(len(left), 'problem')} left", hint)


def _check_tracking(options: dict) -> None:
    """Validate tracking options here, so a bad value is one line and not a worker's traceback."""
    from pydantic import ValidationError

    from labrig.analysis.tracking import TrackOptions

    try:
        TrackOptions(**options)
    except ValidationError as exc:
        raise ConfigError(f"tracking option {one_line(exc)}",
                          "check the values given to labrig analyze") from None


def _status(status: str, folder: Path | None = None) -> str:
    """The status coloured; a `running` session whose process is gone shows as `interrupted (process died)`."""
    if folder is not None:
        from labrig.safety.liveness import displayed_status

        status = displayed_status(folder, status)
    colour = {"complete": "green", "running": "cyan", "interrupted": "yellow", "failed": "red"}.get(
        status.split(" ")[0], "yellow")
    return f"[{colour}]{shown(status)}[/]"


def register(app: typer.Typer) -> None:
    app.add_typer(sessions_app, name="sessions")
    app.command("analyze")(analyze)
