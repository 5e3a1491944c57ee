"""CLI for the dry-friction model: `model info`, `predict` (speed sweep) and `simulate` (one run's time series)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from labrig.cli.common import console, hz, seconds, volts
from labrig.errors import LabrigError

if TYPE_CHECKING:  # heavy imports wait until a command runs, so --help starts fast
    import numpy as np

    from labrig.robot import RobotProfile
    from labrig.analysis.model import SweepResult

model_app = typer.Typer(help="Inspect the dry-friction model of a robot.", no_args_is_help=True)

_ROBOT_HELP = "Built-in robot profile (60deg, 45deg) or a path to a robot TOML file."
_SET_HELP = "Override a profile field, e.g. --set kappa=0.1 or --set theta0=50deg (repeatable)."
_NORMALS = ("signed", "abs")


def _robot(name: str, sets: list[str]) -> RobotProfile:
    from labrig.robot import load_robot

    return load_robot(name, sets)


def _normal(value: str) -> str:
    if value not in _NORMALS:
        raise LabrigError(f"unknown --normal {value!r}", "use signed (the paper's law) or abs (|N| friction)")
    return value


def _output(path: Path | None, suffix: str) -> Path | None:
    """Check an output path before any work is done."""
    if path is None:
        return None
    if path.suffix.lower() != suffix:
        raise LabrigError(f"output file {str(path)!r} does not end in {suffix}", f"give a {suffix} file name")
    if not path.parent.exists():
        raise LabrigError(f"folder {str(path.parent)!r} does not exist", "create it or choose another path")
    return path


def _write(path: Path, write) -> None:
    try:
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
    if not (start > 0 and stop >= start and step > 0):
        raise LabrigError(f"bad frequency range {start:g}..{stop:g} Hz step {step:g} Hz",
                          "give 0 < --start <= --stop and --step > 0, e.g. --start 10k --stop 100k --step 1k")
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    if count > 2_000_000:
        raise LabrigError(f"{count} frequencies is too many", "use a coarser --step or a narrower range")
    import numpy as np

    return start + step * np.arange(count)


def _summary(result: SweepResult) -> list[str]:
    """Forward peak and backward band of a sweep, in words."""
    import numpy as np

    khz = result.freq_hz / 1e3
    speed = result.speed * 1e3
    lines = []
    finite = np.isfinite(speed)
    if not finite.any():
        return ["no frequency gave a valid speed (model breakdown everywhere)"]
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
    broken = int(np.sum(result.status != 0))
    if broken:
        lines.append(f"{broken} frequencies broke the model (speed NaN, see the status column)")
    return lines


def predict(
    robot: str = typer.Option("60deg", "--robot", help=_ROBOT_HELP),
    sets: list[str] = typer.Option([], "--set", help=_SET_HELP),
    start: str = typer.Option("10k", "--start", help="First frequency, e.g. 10k."),
    stop: str = typer.Option("100k", "--stop", help="Last frequency, e.g. 100k."),
    step: str = typer.Option("1k", "--step", help="Frequency step, e.g. 1k."),
    drive_volts: str = typer.Option("75", "--volts", help="Peak drive voltage at the PZT."),
    normal: str = typer.Option("signed", "--normal", help="signed (paper) or abs (|N| in friction)."),
    duration: str = typer.Option("2ms", "--duration", help="Run length per frequency (paper: 2ms)."),
    window: str = typer.Option("1ms", "--window", help="Speed measured over the run's last window (paper: 1ms)."),
    engine: str = typer.Option("fast", "--engine", help="fast (compiled) or reference (scipy, ~0.7 s/point)."),
    out: Path | None = typer.Option(None, "--out", help="Write freq_hz,speed_mm_s and diagnostics to this CSV."),
    plot: Path | None = typer.Option(None, "--plot", help="Draw speed vs frequency to this PNG."),
) -> None:
    """Predict mean speed against drive frequency with the paper's protocol (drive +A cos(omega t), 2 ms runs)."""
    from labrig.analysis.model import resonances, sweep_details

    profile = _robot(robot, sets)
    normal = _normal(normal)
    if engine not in ("fast", "reference"):
        raise LabrigError(f"unknown --engine {engine!r}", "use fast or reference")
    freqs = _grid(hz(start, "--start"), hz(stop, "--stop"), hz(step, "--step"))
    amplitude = profile.amplitude_for(volts(drive_volts, "--volts"))
    run_s, window_s = seconds(duration, "--duration"), seconds(window, "--window")
    out, plot = _output(out, ".csv"), _output(plot, ".png")
    began = time.perf_counter()
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(f"sweeping {profile.name}", total=freqs.size)
        result = sweep_details(profile.params, freqs, amplitude, run_s, window_s, normal, engine=engine,
                               progress=lambda done: bar.update(task, completed=done))
    elapsed = time.perf_counter() - began
    console.print(f"robot {profile.name}: {freqs.size} frequencies {freqs[0] / 1e3:g}-{freqs[-1] / 1e3:g} kHz, "
                  f"A = {amplitude:.3g} m, normal={normal}, {elapsed:.2f} s", highlight=False)
    for line in _summary(result):
        console.print("  " + line, highlight=False)
    if out is None and freqs.size <= 200:
        table = Table("kHz", "mm/s", "N_min (N)", "max lift (m)", "N<0", box=None)
        for row in result.to_frame().itertuples(index=False):
            table.add_row(f"{row.freq_hz / 1e3:g}", f"{row.speed_mm_s:.4f}", f"{row.normal_force_min_n:.3g}",
                          f"{row.max_lift_m:.3g}", f"{row.negative_normal_fraction:.2f}")
        console.print(table)
    if out is not None:
        _write(out, lambda path: result.to_frame().to_csv(path, index=False))
        console.print(f"wrote {out}", highlight=False)
    if plot is not None:
        from labrig.analysis.model.plots import plot_sweep

        title = f"{profile.name}: {volts(drive_volts):g} V, A = {amplitude:.3g} m, normal={normal}"
        _write(plot, lambda path: plot_sweep(result, path, resonances(profile.params), title))
        console.print(f"wrote {plot}", highlight=False)


# --- simulate ------------------------------------------------------------------------------------------------
def simulate(
    freq: str = typer.Option(..., "--freq", help="Drive frequency, e.g. 35k."),
    robot: str = typer.Option("60deg", "--robot", help=_ROBOT_HELP),
    sets: list[str] = typer.Option([], "--set", help=_SET_HELP),
    duration: str = typer.Option("2ms", "--duration", help="Run length, e.g. 2ms."),
    drive_volts: str = typer.Option("75", "--volts", help="Peak drive voltage at the PZT."),
    normal: str = typer.Option("signed", "--normal", help="signed (paper) or abs (|N| in friction)."),
    out: Path | None = typer.Option(None, "--out", help="Write the time series to this CSV."),
    plot: Path | None = typer.Option(None, "--plot", help="Draw time traces and phase portraits to this PNG."),
) -> None:
    """Run the accurate reference integrator at one frequency; report speed, switches and diagnostics."""
    from labrig.analysis.model import Drive
    from labrig.analysis.model import simulate as run_model

    profile = _robot(robot, sets)
    normal = _normal(normal)
    freq_hz = hz(freq, "--freq")
    if freq_hz <= 0:
        raise LabrigError(f"--freq {freq} is not positive", "give a drive frequency above 0, e.g. 35k")
    run_s = seconds(duration, "--duration")
    if run_s <= 0 or run_s * freq_hz > 1e5:
        raise LabrigError(f"--duration {duration} is out of range", "give a positive run of at most 1e5 drive cycles")
    amplitude = profile.amplitude_for(volts(drive_volts, "--volts"))
    out, plot = _output(out, ".csv"), _output(plot, ".png")
    began = time.perf_counter()
    with console.status(f"integrating {profile.name} at {freq_hz / 1e3:g} kHz"):
        sim = run_model(profile.params, Drive.from_hz(amplitude, freq_hz), run_s, normal)
    d = sim.diagnostics
    first = sim.first_slip_time
    console.print(
        f"robot {profile.name} at {freq_hz / 1e3:g} kHz, A = {amplitude:.3g} m, {run_s * 1e3:g} ms "
        f"({time.perf_counter() - began:.2f} s)\n"
        f"  mean speed over the last half: {sim.mean_speed() * 1e3:.4f} mm/s (tip: {sim.tip_mean_speed() * 1e3:.4f})\n"
        f"  switches: {len(sim.events)}, first slip at "
        + ("never" if first is None else f"{first * 1e3:.4g} ms") + "\n"
        f"  N_min = {d.normal_force_min:.4g} N (mg = {profile.mass * profile.g:.3g} N), "
        f"N < 0 for {d.negative_normal_fraction:.1%} of the time, max(y - R sin theta0) = {d.max_lift:.3g} m",
        highlight=False,
    )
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
