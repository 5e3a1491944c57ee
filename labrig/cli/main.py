"""Entry point of the `labrig` command: builds the app and prints user errors in one line."""

from __future__ import annotations

import sys

import click
import typer

from labrig import __version__
from labrig.cli.common import USER_ERRORS, err_console

app = typer.Typer(
    name="labrig",
    help="Drive, film, track and model vibration-driven milli-bristle-bots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"labrig {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """Drive, film, track and model vibration-driven milli-bristle-bots."""


def _register() -> None:
    from labrig.cli import bench_cmds

    bench_cmds.register(app)


def run(argv: list[str] | None = None) -> int:
    """Run the CLI with `argv` and return its exit code; user errors print one line and give 2."""
    _register()
    try:
        app(args=argv, prog_name="labrig", standalone_mode=False)
    except USER_ERRORS as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        return 2
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        err_console.print("[bold red]aborted[/]")
        return 130
    except click.ClickException as exc:
        exc.show()
        return 2
    except KeyboardInterrupt:
        err_console.print("[bold red]interrupted[/] — outputs were switched off")
        return 130
    return 0


def main() -> None:
    """Console-script entry point."""
    sys.exit(run())
