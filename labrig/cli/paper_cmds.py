"""`labrig paper`: regenerate the paper's model figures and print its numbers beside labrig's."""

from __future__ import annotations

from pathlib import Path

import typer

from labrig.cli.common import PlainProgress, console, on_interrupt


def paper(
    out: Path = typer.Option(Path("paper.html"), "--out", "-o", help="HTML page to write"),
    figures: Path | None = typer.Option(None, "--figures", help="also save every figure as PNG in this folder"),
    markdown: Path | None = typer.Option(None, "--markdown", help="also write the status table as Markdown "
                                                                   "(docs/paper.md is made this way)"),
) -> None:
    """Rerun the paper's examples and sweeps; one self-contained page with every figure and number (~1 min)."""
    on_interrupt("paper stopped; nothing was written: run it again")
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from labrig.atomic import write_text_atomic
    from labrig.paper.page import build_page
    from labrig.paper.page import markdown as to_markdown
    from labrig.paper.reproduction import reproduce

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=console, transient=True) as bar:
        task = bar.add_task("reproducing the paper", total=None)
        plain = PlainProgress("reproducing the paper")

        def say(message: str) -> None:
            bar.update(task, description=f"reproducing the paper: {message}")
            plain.say(message)

        result = reproduce(say)
        path = build_page(result, out, figures, say)
    if markdown is not None:
        write_text_atomic(markdown, to_markdown(result))
    counts: dict[str, int] = {}
    for row in result.rows:
        counts[row.status] = counts.get(row.status, 0) + 1
    summary = ", ".join(f"{n} {status}" for status, n in counts.items())
    console.print(f"paper page written to {path}" + (f"; figures in {figures}" if figures else "")
                  + (f"; table in {markdown}" if markdown else ""))
    console.print(f"{len(result.rows)} numbers: {summary}")


def register(app: typer.Typer) -> None:
    app.command("paper")(paper)
