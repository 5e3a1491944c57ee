"""`labrig report` (HTML comparison of sessions with the model) and `labrig fit` (effective kappa, amplitude)."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.table import Table

from labrig.cli.cluster_cmds import scheduler_file_option, scheduler_option
from labrig.cli.common import SESSION_HELP, console, hz, on_interrupt
from labrig.errors import LabrigError

FIT_PARAMS = ("kappa", "amplitude", "damping", "mu_k", "mu_s")


def report(
    sessions: list[str] = typer.Argument(..., metavar="SESSION...",
                                         help="one or more sessions (several are compared): " + SESSION_HELP),
    out: Path | None = typer.Option(None, "--out", "-o",
                                    help="HTML file to write [default: SESSION/report.html for one session, "
                                         "./report.html for several]"),
    figures: Path | None = typer.Option(None, "--figures", help="also save every figure as PNG and SVG here"),
    steady: bool = typer.Option(False, "--steady", help="first compute the nominal model's steady-state curve "
                                "(fast engine, up to 100 ms per frequency) and store it in each session as "
                                "predictions-steady.csv; the report shows it beside the paper's 2-ms transient"),
) -> None:
    """Write a self-contained HTML report: measured speed against the model, regions, peaks, fits, provenance."""
    on_interrupt("report stopped; no report was written and the sessions are untouched: run it again")
    from labrig.report import build_report
    from labrig.session.find import resolve_session

    paths = [resolve_session(ref) for ref in sessions]
    if steady:
        for folder in paths:
            _store_steady(folder)
    path = build_report(paths, out=out, figures_dir=figures)
    console.print(f"report written to {path}" + (f"; figures in {figures}" if figures else ""))


def _store_steady(folder: Path) -> None:
    """Compute the session's nominal steady-state prediction and store it (a derived table)."""
    from labrig.predictions import STEADY_MAX_DURATION_S, steady_predictions_table, write_steady_predictions
    from labrig.report.session_fit import session_profile
    from labrig.session.store import Session

    opened = Session.open(folder)
    plan = opened.manifest.plan
    console.print(f"{opened.manifest.session_id}: computing the nominal model's steady state at the plan's and the "
                  f"fine grid's frequencies (up to {STEADY_MAX_DURATION_S * 1e3:g} ms each)", highlight=False)
    with opened.exclusive(doing="storing the steady-state prediction"):
        table = steady_predictions_table(session_profile(opened), plan)
        stored = write_steady_predictions(opened.path, table)
    plan_rows = table[table["grid"] == "plan"]
    unsteady = int((plan_rows["status"] != "steady").sum())
    note = f"; {unsteady} of {len(plan_rows)} plan frequencies have no steady speed" if unsteady else ""
    console.print(f"stored {stored}{note}", highlight=False)


def fit(
    session: str = typer.Argument(..., metavar="SESSION", help=SESSION_HELP),
    param: list[str] = typer.Option(["kappa"], "--param",
                                    help="what to fit: any of kappa, amplitude (drive amplitude per volt), damping, "
                                         "mu_k, mu_s; repeat the option or write kappa,damping"),
    range_: str | None = typer.Option(None, "--range", metavar="LO:HI",
                                      help="fit only frequencies in LO..HI, e.g. 20k:50k [default: all]"),
    name: str | None = typer.Option(None, "--name", help="analysis name [default: fit-<params>[-<range>]]"),
    steady: bool = typer.Option(False, "--steady", help="fit the model's steady-state curve instead of the "
                                "paper's 2-ms transient"),
    scheduler: str = scheduler_option(),
    scheduler_file: Path | None = scheduler_file_option(),
) -> None:
    """Fit model parameters to the measured speeds, with uncertainties; stored under analyses/<name>/."""
    on_interrupt("fit stopped; no fit was stored and the session is untouched: run it again")
    from labrig.executor import open_executor, parse_scheduler
    from labrig.report import fit_session
    from labrig.report import format as fmt
    from labrig.session.find import resolve_session
    from labrig.session.store import Session

    params = parse_params(param)
    freq_range = parse_range(range_) if range_ else None
    opened = Session.open(resolve_session(session))
    with opened.exclusive(doing="fitting"), open_executor(parse_scheduler(scheduler, scheduler_file)) as executor:
        stored = fit_session(opened, params=params, freq_range=freq_range, name=name, steady=steady,
                             executor=executor)
    result = stored.result
    console.print(_fit_table(stored))
    console.print(f"± is {result.uncertainty_note}", highlight=False)
    _print_quality(result)
    if len(result.fitted) > 1 and result.correlation:
        corr = Table("", *result.fitted, title="correlation of the fitted parameters", box=None)
        for label, row in zip(result.fitted, result.correlation):
            corr.add_row(label, *(f"{v:+.2f}" for v in row))
        console.print(corr)
    if result.at_search_edge:
        console.print("[yellow]warning:[/] the best kappa lies at the edge of the searched range (0.5–2 × nominal); "
                      "the measured curve may lack the resonances — check the report before trusting the fit")
    for row in stored.peaks:
        if row.quantity == "peak frequency" and row.measured is not None:
            console.print(f"{row.feature} peak: measured {fmt.khz(row.measured)} kHz, fitted model "
                          f"{fmt.khz(row.predicted)} kHz")
    console.print(f"stored in {opened.path / 'analyses' / stored.name}; labrig report {opened.path} shows it")


def _fit_table(stored) -> Table:  # noqa: ANN001
    """Fitted against nominal, one row per parameter (undetermined ones say so) and the resonances."""
    from labrig.report import format as fmt

    result = stored.result
    curve = "steady state" if result.curve == "steady" else "paper's 2-ms transient"
    table = Table("", "fitted", "nominal", title=f"{stored.session_id}: {stored.name} ({curve})")
    for e in result.estimates:
        if e.name == "amplitude":
            scale, label = 1e12 / stored.volts, "amplitude per volt (pm/V)"
        else:
            scale, label = 1.0, {"kappa": "κ (N·m/rad)", "damping": "ζ (N·m·s/rad)"}.get(e.name, e.name)
        value = ("undetermined by these data" if not e.determined
                 else _pm(e.value * scale, e.err * scale if e.err is not None else None))
        nominal = f"{e.nominal * scale:.4g}"
        if e.name == "kappa":
            nominal += f" ({fmt.percent(e.value / e.nominal - 1)})"
        table.add_row(label, value, nominal)
    if "amplitude" not in result.fitted:
        table.add_row("amplitude per volt (pm/V)", "fixed", f"{stored.nominal_amplitude_per_volt_m * 1e12:.4g}")
    for key in ("f_y", "f_yp", "f_yn"):
        table.add_row(f"{key} (kHz)", fmt.khz(stored.resonances_hz.get(key), 3),
                      fmt.khz(stored.nominal_resonances_hz.get(key), 3))
    return table


def _pm(value: float, error: float | None) -> str:
    """'value ± error' to the error's second significant digit ('value (± unknown)' without one)."""
    if error is None or not math.isfinite(error) or error <= 0:
        return f"{value:.4g} (± unknown)"
    if value != 0 and not 1e-3 <= abs(value) < 1e5:
        return f"{value:.3e} ± {error:.2g}"
    decimals = max(0, 1 - math.floor(math.log10(error)))
    return f"{value:.{decimals}f} ± {error:.{decimals}f}"


def _print_quality(result) -> None:  # noqa: ANN001
    """χ²/dof with what it means for the errors."""
    if result.uncertainty == "residual scatter":
        meaning = ("unit weights (1 repeat): the errors are scaled by the residual scatter, "
                   f"{math.sqrt(result.chi2_reduced):.3g} mm/s per point" if result.dof > 0 else "no dof")
        console.print(f"χ² / dof = {result.chi2:.4g} / {result.dof} ({meaning}); {result.evaluations} model sweeps",
                      highlight=False)
        return
    line = f"χ² / dof = {result.chi2:.1f} / {result.dof} (weights 1/SE² from the scatter between repeats)"
    if result.dof > 0 and result.chi2_reduced > 2:
        line += (f"; the model misses the data by {math.sqrt(result.chi2_reduced):.3g}x their scatter, "
                 "so the errors are inflated by that factor")
    console.print(f"{line}; {result.evaluations} model sweeps", highlight=False)


def parse_params(values: list[str]) -> list[str]:
    """`--param kappa --param amplitude` or `--param kappa,amplitude` → ['kappa', 'amplitude']."""
    names = [part.strip().lower() for value in values for part in value.split(",") if part.strip()]
    unknown = [n for n in names if n not in FIT_PARAMS]
    if unknown:
        raise LabrigError(f"cannot fit {', '.join(unknown)}", f"use --param with any of {', '.join(FIT_PARAMS)}")
    if not names:
        raise LabrigError("--param names nothing to fit", f"use --param with any of {', '.join(FIT_PARAMS)}")
    return sorted(dict.fromkeys(names), key=FIT_PARAMS.index)


def parse_range(text: str) -> tuple[float, float]:
    """`20k:50k` → (20000.0, 50000.0)."""
    lo, sep, hi = text.partition(":")
    if not sep or not lo.strip() or not hi.strip():
        raise LabrigError(f"--range {text!r} is not LO:HI", "write it like 20k:50k (frequencies in Hz, SI suffixes)")
    low, high = hz(lo.strip(), "--range LO"), hz(hi.strip(), "--range HI")
    if not low < high:
        raise LabrigError(f"--range {text!r} is empty", "give LO below HI, e.g. 20k:50k")
    return low, high


def register(app: typer.Typer) -> None:
    app.command("report")(report)
    app.command("fit")(fit)
