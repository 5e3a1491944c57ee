"""`labrig report` (HTML comparison of sessions with the model) and `labrig fit` (effective kappa, amplitude)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from labrig.cli.common import SESSION_HELP, console, hz
from labrig.errors import LabrigError

FIT_PARAMS = ("kappa", "amplitude")


def report(
    sessions: list[str] = typer.Argument(..., metavar="SESSION...",
                                         help="one or more sessions (several are compared): " + SESSION_HELP),
    out: Path | None = typer.Option(None, "--out", "-o",
                                    help="HTML file to write [default: SESSION/report.html for one session, "
                                         "./report.html for several]"),
    figures: Path | None = typer.Option(None, "--figures", help="also save every figure as PNG and SVG here"),
) -> None:
    """Write a self-contained HTML report: measured speed against the model, regions, peaks, fits, provenance."""
    from labrig.report import build_report
    from labrig.session.find import resolve_session

    path = build_report([resolve_session(ref) for ref in sessions], out=out, figures_dir=figures)
    console.print(f"report written to {path}" + (f"; figures in {figures}" if figures else ""))


def fit(
    session: str = typer.Argument(..., metavar="SESSION", help=SESSION_HELP),
    param: list[str] = typer.Option(["kappa"], "--param",
                                    help="what to fit: kappa (always), amplitude (drive amplitude per volt); "
                                         "repeat the option or write kappa,amplitude"),
    range_: str | None = typer.Option(None, "--range", metavar="LO:HI",
                                      help="fit only frequencies in LO..HI, e.g. 20k:50k [default: all]"),
    name: str | None = typer.Option(None, "--name", help="analysis name [default: fit-<params>[-<range>]]"),
) -> None:
    """Fit the effective kappa (and amplitude per volt) to the measured speeds; stored under analyses/<name>/."""
    from labrig.report import fit_session
    from labrig.report import format as fmt
    from labrig.session.find import resolve_session
    from labrig.session.store import Session

    params = parse_params(param)
    freq_range = parse_range(range_) if range_ else None
    opened = Session.open(resolve_session(session))
    with opened.exclusive(doing="fitting"):
        stored = fit_session(opened, params=params, freq_range=freq_range, name=name)
    result = stored.result
    table = Table("", "fitted", "nominal", title=f"{stored.session_id}: {stored.name}")
    table.add_row("κ (N·m/rad)", fmt.with_error(result.kappa, result.kappa_err, 3),
                  f"{result.kappa_nominal:.4g} ({fmt.percent(result.kappa_ratio - 1)})")
    amp = (fmt.with_error(stored.amplitude_per_volt_m * 1e12, (stored.amplitude_per_volt_err_m or 0) * 1e12, 3)
           if "amplitude" in result.fitted else "fixed")
    table.add_row("amplitude per volt (pm/V)", amp, f"{stored.nominal_amplitude_per_volt_m * 1e12:.4g}")
    for key in ("f_y", "f_yp", "f_yn"):
        table.add_row(f"{key} (kHz)", fmt.khz(stored.resonances_hz.get(key), 3),
                      fmt.khz(stored.nominal_resonances_hz.get(key), 3))
    table.add_row("χ² / dof", f"{result.chi2:.1f} / {result.dof}", "")
    console.print(table)
    if result.at_search_edge:
        console.print("[yellow]warning:[/] the best kappa lies at the edge of the searched range (0.5–2 × nominal); "
                      "the measured curve may lack the resonances — check the report before trusting the fit")
    for row in stored.peaks:
        if row.quantity == "peak frequency" and row.measured is not None:
            console.print(f"{row.feature} peak: measured {fmt.khz(row.measured)} kHz, fitted model "
                          f"{fmt.khz(row.predicted)} kHz")
    console.print(f"stored in {Path(session) / 'analyses' / stored.name}; labrig report {session} shows it")


def parse_params(values: list[str]) -> list[str]:
    """`--param kappa --param amplitude` or `--param kappa,amplitude` → ['kappa', 'amplitude']."""
    names = [part.strip().lower() for value in values for part in value.split(",") if part.strip()]
    unknown = [n for n in names if n not in FIT_PARAMS]
    if unknown:
        raise LabrigError(f"cannot fit {', '.join(unknown)}", "use --param kappa, optionally with --param amplitude")
    return ["kappa"] + [n for n in dict.fromkeys(names) if n != "kappa"]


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
