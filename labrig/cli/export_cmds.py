"""`labrig export SESSION`: a session's tables as Parquet (or CSV) files, for a lab's data store."""

from __future__ import annotations

from pathlib import Path

import typer

from labrig.cli.common import SESSION_HELP, SESSIONS_DIR_HELP, console


def export(
    session_ref: str = typer.Argument(..., metavar="SESSION", help=SESSION_HELP),
    fmt: str = typer.Option("parquet", "--format", help="parquet (needs the parquet extra) or csv"),
    out: Path | None = typer.Option(None, "--out", "-o", help="folder to write [default: ./<session id>-export]"),
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help=SESSIONS_DIR_HELP),
) -> None:
    """Write steps, speeds, summary, peaks, predictions and fit parameters (and the manifest) to a folder."""
    from labrig.data import open_session
    from labrig.data.export import export_session

    data = open_session(session_ref, sessions_dir)
    folder = out if out is not None else Path(f"{data.session_id}-export")
    written = export_session(data, folder, fmt)  # type: ignore[arg-type]  # checked inside: one-line error
    console.print(f"exported {data.session_id}: {len(written)} files ({fmt}) in {folder}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("export")(export)
