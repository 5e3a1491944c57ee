"""CLI for the dry-friction model: `model info`, `predict` (speed sweep) and `simulate` (one run's time series)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from labrig.cli.cluster_cmds import scheduler_file_option, scheduler_option
from labrig.cli.common import PlainProgress, console, hz, on_interrupt, seconds, volts, warn_doubts
from labrig.errors import LabrigError

if TYPE_CHECKING:  # heavy imports wait until a command runs, so --help starts fast
    import numpy as np

    from labrig.robot import RobotProfile

model_app = typer.Typer(help="Inspect the dry-friction model of a robot.", no_args_is_help=True)

_ROBOT_HELP = "Built-in robot profile (60deg, 45deg) or a path to a robot TOML file."
_SET_HELP = "Override a profile field, e.g. --set kappa=0.1 or --set theta0=50deg (repeatable)."
_NORMALS = ("signed", "abs", "unilateral")
_NORMAL_HELP = "signed (paper: bilateral contact), abs (|N| in friction) or unilateral (the tip may lift off)."


def _robot(name: str, sets: list[str]) -> RobotProfile:
    from labrig.robot import load_robot

    profile = load_robot(name, sets)
    warn_doubts(profile.params)
    return profile


def _normal(value: str) -> str:
    if value not in _NORMALS:
        raise LabrigError(f"unknown --normal {value!r}",
                          "use signed (the paper's law), abs (|N| friction) or unilateral (lift-off)")
    return value


def _output(path: Path | None, suffix: str) -> Path | None:
    """Check an output path before any work is done."""
    if path is None:
        return None
    if path.suffix.lower() != suffix:
        raise LabrigError(f"output file {str(path)!r} does not end in {suffix}", f"give a {suffix} file name")
    existing = path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():  # missing folders are made, as for track, report, paper and study
        raise LabrigError(f"cannot make the folder {str(path.parent)!r}: {str(existing)!r} is a file",
                          "choose another path")
    return path


def _write(path: Path, write) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(path)
    except OSError as exc:
        raise LabrigError(f"cannot write {str(path)!r} ({exc.strerror or exc})",
                          "check the folder's permissions and free space") from None


# --- model info ----------------------------------------------------------------------------------------------
def _info_data(profile: RobotProfile) -> dict:
    from labrig.analysis.model import resonances

    res = resonances(profile.params)
    khz = {name: value / 1e3 for name, value in res.frequencies_hz().items()}
    angles = {name: math.degrees(getattr(res, name)) for name in ("theta_bar", "theta_bar_p", "theta_bar_n")}
    return {
        "robot": profile.model_dump(),
        "amplitude_at_75v_m": profile.amplitude_for(75.0),
        "equilibrium_deg": angles,
        "resonances_khz": khz,
    }


@model_app.command("info")
def info(
    robot: str = typer.Option("60deg", "--robot", help=_ROBOT_HELP),
    sets: list[str] = typer.Option([], "--set", help=_SET_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print machine-readable JSON instead of tables."),
) -> None:
    """Print a robot's model parameters and its linear resonances in kHz (paper, exact and stiff-leg forms)."""
    profile = _robot(robot, sets)
    data = _info_data(profile)
    if as_json:
        typer.echo(json.dumps(data, indent=2))
        return
    p = profile.params
    params = Table(title=f"robot {profile.name}: {profile.description}", show_header=True)
    params.add_column("parameter")
    params.add_column("value", justify="right")
    for label, value in (
        ("mass m", f"{p.mass * 1e3:g} g"), ("leg length R", f"{p.leg_length * 1e3:g} mm"),
        ("leg angle theta0", f"{math.degrees(p.theta0):g} deg"), ("kappa", f"{p.kappa:g} N·m/rad"),
        ("mu_s / mu_k", f"{p.mu_s:g} / {p.mu_k:g}"), ("g", f"{p.g:g} m/s²"),
        ("damping zeta", f"{p.damping:g} N·m·s/rad"),
        ("drive amplitude", f"{profile.drive_amplitude_per_volt:.4g} m/V ({data['amplitude_at_75v_m']:.3g} m at 75 V)"),
        ("static equilibrium theta_bar", f"{data['equilibrium_deg']['theta_bar']:.6f} deg"),
    ):
        params.add_row(label, value)
    console.print(params)
    khz = data["resonances_khz"]
    table = Table(title="linear resonances (kHz): paper's formula, exact linearisation, stiff-leg approximation")
    for column in ("mode", "paper", "exact", "stiff-leg"):
        table.add_column(column, justify="right" if column != "mode" else "left", no_wrap=True)
    table.add_row("f_theta stick", f"{khz['f_theta']:.4f}", "", "")
    table.add_row("f_y slip", f"{khz['f_y']:.4f}", "", "")
    table.add_row("f_yp tip fwd", f"{khz['f_yp']:.4f}", f"{khz['f_yp_exact']:.4f}", f"{khz['f_yp_approx']:.4f}")
    table.add_row("f_yn tip bwd", f"{khz['f_yn']:.4f}", f"{khz['f_yn_exact']:.4f}", f"{khz['f_yn_approx']:.4f}")
    console.print(table)


# --- predict -------------------------------------------------------------------------------------------------
def _grid(start: float, stop: float, step: float) -> np.ndarray:
    from labrig.plan import grid_problem

    if not (start > 0 and stop >= start and step > 0):
        raise LabrigError(f"bad frequency range {start:g}..{stop:g} Hz step {step:g} Hz",
                          "give 0 < --start <= --stop and --step > 0, e.g. --start 10k --stop 100k --step 1k")
    problem = grid_problem(start, stop, step)
    if problem is not None:
        head, _, fix = problem.partition("; ")
        raise LabrigError(head, fix.replace("give a step", "give a --step"))
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    if count > 2_000_000:
        raise LabrigError(f"{count} frequencies is too many", "use a coarser --step or a narrower range")
    import numpy as np

    return start + step * np.arange(count)


def _summary(freq_hz: np.ndarray, speed_m_s: np.ndarray, bad: str) -> list[str]:
    """Forward peak and backward band of a sweep, in words."""
    import numpy as np

    khz = freq_hz / 1e3
    speed = speed_m_s * 1e3
    lines = []
    finite = np.isfinite(speed)
    if not finite.any():
        return ["no frequency gave a valid speed" + (f" ({bad})" if bad else "")]
    fwd = int(np.nanargmax(np.where(finite, speed, np.nan)))
    bwd = int(np.nanargmin(np.where(finite, speed, np.nan)))
    if speed[fwd] > 0:
        lines.append(f"forward peak: {speed[fwd]:.3f} mm/s at {khz[fwd]:g} kHz")
    if speed[bwd] < 0:
        strong = finite & (speed <= 0.1 * speed[bwd])
        lo = hi = bwd
        while lo > 0 and strong[lo - 1]:
            lo -= 1
        while hi < speed.size - 1 and strong[hi + 1]:
            hi += 1
        lines.append(f"backward band: {khz[lo]:g}-{khz[hi]:g} kHz, strongest {speed[bwd]:.3f} mm/s at {khz[bwd]:g} kHz")
    if bad:
        lines.append(bad)
    return lines


#: Grids up to this size are rerun at twice the resolution to mark grazing frequencies.
GRAZING_CHECK_MAX = 20_000


def _progress_bar() -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=console, transient=True)


def _print_rows(frame, steady: bool) -> None:  # noqa: ANN001
    """One row per frequency with its status (a breakdown shows NaN, never a number)."""
    if steady:
        table = Table("kHz", "steady mm/s", "status", "settled (ms)", "breakdown (ms)", "spread (mm/s)", box=None)
        for row in frame.itertuples(index=False):
            table.add_row(f"{row.freq_hz / 1e3:g}", f"{row.speed_mm_s:.4f}", row.status,
                          f"{row.settled_at_ms:.3g}", f"{row.breakdown_at_ms:.3g}", f"{row.spread_mm_s:.2g}")
    else:
        table = Table("kHz", "mm/s (2-ms transient)", "status", "N_min (N)", "max lift (m)", "N<0", box=None)
        for row in frame.itertuples(index=False):
            table.add_row(f"{row.freq_hz / 1e3:g}", f"{row.speed_mm_s:.4f}", row.status,
                          f"{row.normal_force_min_n:.3g}", f"{row.max_lift_m:.3g}",
                          f"{row.negative_normal_fraction:.2f}")
    console.print(table)


def predict(
    robot: str = typer.Option("60deg", "--robot", help=_ROBOT_HELP),
    sets: list[str] = typer.Option([], "--set", help=_SET_HELP),
    start: str = typer.Option("10k", "--start", help="First frequency, e.g. 10k."),
    stop: str = typer.Option("100k", "--stop", help="Last frequency, e.g. 100k."),
    step: str = typer.Option("1k", "--step", help="Frequency step, e.g. 1k."),
    drive_volts: str = typer.Option("75", "--volts", help="Peak drive voltage at the PZT."),
    normal: str = typer.Option("signed", "--normal", help=_NORMAL_HELP),
    duration: str = typer.Option("2ms", "--duration", help="Run length per frequency (paper: 2ms)."),
    window: str = typer.Option("1ms", "--window", help="Speed measured over the run's last window (paper: 1ms)."),
    engine: str = typer.Option("fast", "--engine", help="fast (compiled) or reference (scipy, ~0.7 s/point)."),
    steady: bool = typer.Option(False, "--steady", help="Run each frequency up to --max-duration and report the "
                                "steady-state speed with a status (steady, breakdown, unsettled)."),
    max_duration: str = typer.Option("100ms", "--max-duration", help="Longest run per frequency with --steady."),
    out: Path | None = typer.Option(None, "--out", help="Write freq_hz,speed_mm_s,status and diagnostics to this CSV."),
    plot: Path | None = typer.Option(None, "--plot", help="Draw speed vs frequency to this PNG."),
    scheduler: str = scheduler_option(),
    scheduler_file: Path | None = scheduler_file_option(),
) -> None:
    """Predict mean speed against drive frequency: the paper's 2-ms transient (default) or the steady state."""
    on_interrupt("predict stopped; nothing was written (--out and --plot are written at the end): run it again, "
                 "or narrow the range")
    from labrig.analysis.model import resonances, steady_sweep, sweep_details
    from labrig.executor import open_executor, parse_scheduler

    profile = _robot(robot, sets)
    normal = _normal(normal)
    if engine not in ("fast", "reference"):
        raise LabrigError(f"unknown --engine {engine!r}", "use fast or reference")
    if steady and engine != "fast":
        raise LabrigError("--steady runs on the fast engine only", "drop --engine reference")
    freqs = _grid(hz(start, "--start"), hz(stop, "--stop"), hz(step, "--step"))
    amplitude = profile.amplitude_for(volts(drive_volts, "--volts"))
    run_s, window_s = seconds(duration, "--duration"), seconds(window, "--window")
    long_s = seconds(max_duration, "--max-duration")
    out, plot = _output(out, ".csv"), _output(plot, ".png")
    where = parse_scheduler(scheduler, scheduler_file)
    began = time.perf_counter()
    with _progress_bar() as bar, open_executor(where) as executor:
        label = f"{'steady states' if steady else 'sweeping'} {profile.name}"
        task = bar.add_task(label, total=freqs.size)
        plain = PlainProgress(label, freqs.size)

        def tick(done: int) -> None:
            bar.update(task, completed=done)
            plain.update(done)

        if steady:
            result = steady_sweep(profile.params, freqs, amplitude, max_duration=long_s, normal=normal, progress=tick,
                                  executor=executor)
        else:
            result = sweep_details(profile.params, freqs, amplitude, run_s, window_s, normal, engine=engine,
                                   progress=tick, check_grazing=freqs.size <= GRAZING_CHECK_MAX, executor=executor)
    elapsed = time.perf_counter() - began
    what = (f"steady state within {long_s * 1e3:g} ms" if steady
            else f"the paper's transient: {run_s * 1e3:g}-ms runs from rest, speed over the last {window_s * 1e3:g} ms")
    console.print(f"robot {profile.name}: {freqs.size} frequencies {freqs[0] / 1e3:g}-{freqs[-1] / 1e3:g} kHz, "
                  f"A = {amplitude:.3g} m, normal={normal}, {what}, {elapsed:.2f} s", highlight=False)
    for line in _summary(result.freq_hz, result.speed, _bad_count(result, steady)):
        console.print("  " + line, highlight=False)
    frame = result.to_frame()
    if out is None and freqs.size <= 200:
        _print_rows(frame, steady)
    if out is not None:
        _write(out, lambda path: frame.to_csv(path, index=False))
        console.print(f"wrote {out}", highlight=False)
    if plot is not None:
        from labrig.analysis.model.plots import plot_sweep

        title = f"{profile.name}: {volts(drive_volts):g} V, A = {amplitude:.3g} m, normal={normal}, {what}"
        _write(plot, lambda path: plot_sweep(result, path, resonances(profile.params), title))
        console.print(f"wrote {plot}", highlight=False)


def _bad_count(result, steady: bool) -> str:  # noqa: ANN001
    """A line about frequencies without a valid speed, or ''."""
    import numpy as np

    if steady:
        counts = {k: int(np.sum(result.status == k)) for k in ("breakdown", "unsettled")}
        parts = [f"{n} {k}" for k, n in counts.items() if n]
        if not parts:
            return ""
        return f"no steady speed at {' and '.join(parts)} frequencies (speed NaN, see the status column)"
    broken = int(np.sum((result.status == 1) | (result.status == 2)))
    grazing = int(np.sum(result.status == 3))
    lines = []
    if broken:
        lines.append(f"{broken} frequencies broke the model (speed NaN, see the status column)")
    if grazing:
        lines.append(f"{grazing} grazing frequencies: the speed depends on rounding there (status grazing)")
    return "; ".join(lines)


# --- simulate ------------------------------------------------------------------------------------------------
def _check_run(freq_hz: float, freq: str, run_s: float, duration: str) -> None:
    if freq_hz <= 0:
        raise LabrigError(f"--freq {freq} is not positive", "give a drive frequency above 0, e.g. 35k")
    if run_s <= 0:
        raise LabrigError(f"--duration {duration} is not positive", "give a run length above 0, e.g. 2ms")
    if run_s * freq_hz > 1e5:
        raise LabrigError(f"--freq {freq} with --duration {duration} is {run_s * freq_hz:.3g} drive cycles",
                          "simulate at most 1e5 cycles: lower --freq (the paper sweeps 10k-100k) or shorten --duration")


def _steady_note(profile: RobotProfile, amplitude: float, freq_hz: float, normal: str, speed: float) -> str | None:
    """A warning when the run's speed is not the steady one (fast engine, 100 ms), or None."""
    from labrig.analysis.model import Drive, steady_state

    state = steady_state(profile.params, Drive.from_hz(amplitude, freq_hz), normal=normal)
    if state.status == "breakdown":
        return (f"not steady: run longer, the model breaks down at {state.breakdown_at * 1e3:.4g} ms "
                "(undamped slip resonance; add damping with --set damping=...)")
    if state.status == "unsettled":
        return "not steady: the per-period speed does not settle within 100 ms"
    if abs(speed - state.speed) > 0.02 * abs(state.speed) + 1e-6:
        return (f"not steady: this window is a transient; the steady speed is {state.speed * 1e3:.4f} mm/s, "
                f"settled after {state.settled_at * 1e3:.3g} ms (labrig predict --steady)")
    return None


def simulate(
    freq: str = typer.Option(..., "--freq", help="Drive frequency, e.g. 35k."),
    robot: str = typer.Option("60deg", "--robot", help=_ROBOT_HELP),
    sets: list[str] = typer.Option([], "--set", help=_SET_HELP),
    duration: str = typer.Option("2ms", "--duration", help="Run length, e.g. 2ms."),
    drive_volts: str = typer.Option("75", "--volts", help="Peak drive voltage at the PZT."),
    normal: str = typer.Option("signed", "--normal", help=_NORMAL_HELP),
    out: Path | None = typer.Option(None, "--out", help="Write the time series to this CSV."),
    plot: Path | None = typer.Option(None, "--plot", help="Draw time traces and phase portraits to this PNG."),
) -> None:
    """Run the accurate reference integrator at one frequency; report speed, switches and diagnostics."""
    on_interrupt("simulate stopped; nothing was written: run it again, or shorten --duration")
    from labrig.analysis.model import Drive
    from labrig.analysis.model import simulate as run_model
    from labrig.analysis.model.reference import ModelBreakdown

    profile = _robot(robot, sets)
    normal = _normal(normal)
    freq_hz = hz(freq, "--freq")
    run_s = seconds(duration, "--duration")
    _check_run(freq_hz, freq, run_s, duration)
    amplitude = profile.amplitude_for(volts(drive_volts, "--volts"))
    out, plot = _output(out, ".csv"), _output(plot, ".png")
    began = time.perf_counter()
    head = f"robot {profile.name} at {freq_hz / 1e3:g} kHz, A = {amplitude:.3g} m, {run_s * 1e3:g} ms, normal={normal}"
    try:
        with console.status(f"integrating {profile.name} at {freq_hz / 1e3:g} kHz"):
            sim = run_model(profile.params, Drive.from_hz(amplitude, freq_hz), run_s, normal)
    except ModelBreakdown as exc:
        console.print(f"{head}\n  status: breakdown at {exc.t * 1e3:.4g} ms ({exc.reason}); mean speed: NaN\n"
                      "  shorten --duration, lower --volts or add damping (--set damping=...)", highlight=False)
        return
    d = sim.diagnostics
    first = sim.first_slip_time
    speed = sim.mean_speed()
    console.print(
        f"{head} ({time.perf_counter() - began:.2f} s)\n"
        f"  mean speed over the last half: {speed * 1e3:.4f} mm/s (tip: {sim.tip_mean_speed() * 1e3:.4f})\n"
        f"  switches: {len(sim.events)}, first slip at "
        + ("never" if first is None else f"{first * 1e3:.4g} ms") + "\n"
        f"  N_min = {d.normal_force_min:.4g} N (mg = {profile.mass * profile.g:.3g} N), "
        f"N < 0 for {d.negative_normal_fraction:.1%} of the time, max(y - R sin theta0) = {d.max_lift:.3g} m",
        highlight=False,
    )
    note = _steady_note(profile, amplitude, freq_hz, normal, speed)
    if note:
        console.print(f"[yellow]warning:[/] {note}", highlight=False)
    if out is not None:
        _write(out, lambda path: sim.to_frame().to_csv(path, index=False))
        console.print(f"wrote {out}", highlight=False)
    if plot is not None:
        from labrig.analysis.model.plots import plot_phase_portraits

        title = f"{profile.name} at {freq_hz / 1e3:g} kHz, A = {amplitude:.3g} m, normal={normal}"
        _write(plot, lambda path: plot_phase_portraits(sim, path, title))
        console.print(f"wrote {plot}", highlight=False)


def register(app: typer.Typer) -> None:
    """Add `model info`, `predict` and `simulate` to the labrig app."""
    app.add_typer(model_app, name="model")
    app.command("predict")(predict)
    app.command("simulate")(simulate)
