"""CLI for work that scales out: `labrig study` (model sweeps over a parameter grid) and the shared
`--scheduler` / `--scheduler-file` options of the heavy commands."""

from __future__ import annotations

from pathlib import Path

import typer

from labrig.cli.common import console, hz, on_interrupt, seconds, volts
from labrig.cli.model_options import NORMAL_HELP, check_normal, frequency_grid, scheduler_file_option, scheduler_option
from labrig.errors import ConfigError

__all__ = ["register", "scheduler_file_option", "scheduler_option", "study"]

ROBOT_HELP = "Built-in robot profile (60deg, 45deg) or a path to a robot TOML file."


def _grid(start: str, stop: str, step: str) -> list[float]:
    return [float(f) for f in frequency_grid(hz(start, "--start"), hz(stop, "--stop"), hz(step, "--step"))]


def study(
    robot: str = typer.Option("60deg", "--robot", help=ROBOT_HELP),
    vary: list[str] = typer.Option(..., "--vary", help="a profile field and its values: NAME=LO:HI:COUNT or "
                                   "NAME=V1,V2 (repeatable; the grid is every combination), e.g. kappa=20:30:11"),
    sets: list[str] = typer.Option([], "--set", help="override a profile field for every set, e.g. --set damping=1e-7"),
    start: str = typer.Option("10k", "--start", help="First frequency, e.g. 10k."),
    stop: str = typer.Option("100k", "--stop", help="Last frequency, e.g. 100k."),
    step: str = typer.Option("1k", "--step", help="Frequency step, e.g. 1k."),
    drive_volts: str = typer.Option("75", "--volts", help="Peak drive voltage at the PZT."),
    normal: str = typer.Option("signed", "--normal", help=NORMAL_HELP),
    steady: bool = typer.Option(False, "--steady", help="steady-state speeds instead of the paper's 2-ms transient"),
    max_duration: str = typer.Option("100ms", "--max-duration", help="Longest run per frequency with --steady."),
    chunk: int | None = typer.Option(None, "--chunk", min=1,
                                     help="parameter sets per task [default: about 2000 frequency points]"),
    scheduler: str = scheduler_option(),
    scheduler_file: Path | None = scheduler_file_option(),  # noqa: B008 - a typer.Option, like the others
    out: Path = typer.Option(..., "--out", help="tidy CSV (one row per parameter set and frequency); the summary "
                             "goes to <out>.summary.csv, finished chunks to <out>.parts/"),
    plot: Path | None = typer.Option(None, "--plot", help="draw maps of the summary to this PNG"),
    yes: bool = typer.Option(False, "--yes", help="run a study estimated above 10 min or 5 million rows"),
) -> None:
    """Model sweeps over every combination of --vary values; an interrupted study resumes from its chunks."""
    on_interrupt(f"study stopped; every finished chunk is kept in {out}.parts/: run the same command again to "
                 "resume from there")
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from labrig.analysis.model.sweeps import default_processes
    from labrig.executor import open_executor, parse_scheduler
    from labrig.safety.signals import Terminated, describe, termination_guard
    from labrig.study import (
        PARTS_SUFFIX,
        StudySpec,
        default_chunk,
        estimate_study,
        parse_vary,
        run_study,
        study_pool,
        summary_path,
    )

    normal = check_normal(normal)  # the one list of contact laws: laws.LAWS
    where = parse_scheduler(scheduler, scheduler_file)
    spec = StudySpec(robot=robot, sets=list(sets), vary=[parse_vary(v) for v in vary],
                     freq_hz=_grid(start, stop, step), volts=volts(drive_volts, "--volts"), normal=normal,
                     steady=steady, max_duration_s=seconds(max_duration, "--max-duration"), chunk=chunk or 0)
    if out.suffix.lower() != ".csv":
        raise ConfigError(f"--out {out} is not a .csv file", "give a path ending in .csv")
    if spec.chunk == 0:  # the default chunking is stored, so a restart finds its chunks (and a changed
        spec = spec.model_copy(update={"chunk": default_chunk(spec.n_sets, len(spec.freq_hz))})  # default cannot)
    n_chunks = -(-spec.n_sets // spec.sets_per_chunk)
    processes = min(default_processes(), n_chunks) if not where.is_cluster else default_processes()
    cost = estimate_study(spec, processes)
    console.print(f"study on {where.describe()}: {cost.describe()}", highlight=False)
    if cost.needs_confirmation and not yes:
        raise ConfigError("the study is estimated above 10 min or 5 million rows (see the line above)",
                          "pass --yes to run it, or narrow --vary / --step (or use --scheduler for a cluster)")
    out.parent.mkdir(parents=True, exist_ok=True)
    parts = out.with_name(out.name + PARTS_SUFFIX)
    progress = {"done": 0, "total": n_chunks}

    def on_chunk(done: int, total: int) -> None:
        progress.update(done=done, total=total)
        bar.update(task, completed=done, total=total)

    try:
        with termination_guard(), \
                Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                         TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console,
                         transient=True) as bar, \
                open_executor(where, study_pool(processes)) as executor:
            task = bar.add_task("chunks", total=n_chunks)
            result = run_study(spec, out, executor, on_chunk=on_chunk)
    except (KeyboardInterrupt, Terminated) as exc:
        console.print(f"[yellow]interrupted ({describe(exc)})[/]: {progress['done']} of {progress['total']} chunks "
                      f"are kept in {parts}; run the same command again to finish the study", highlight=False)
        raise typer.Exit(130) from None
    reused = result.chunks - result.ran
    console.print(f"{result.chunks} chunks ({reused} found finished in {out.name}.parts); wrote {out} and "
                  f"{summary_path(out)}", highlight=False)
    if plot is not None:
        from labrig.study_plot import plot_study

        plot_study(result.summary, [v.name for v in spec.vary], plot,
                   f"{robot}: {spec.volts:g} V, normal={normal}{', steady' if steady else ''}")
        console.print(f"wrote {plot}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("study")(study)
