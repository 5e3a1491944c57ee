"""Entry point of the `labrig` command: builds the app and prints user errors in one line."""

from __future__ import annotations

import errno
import sys

import typer

from labrig import __version__
from labrig.cli.common import USER_ERRORS, _Interrupt, err_console, say_interrupted
from labrig.terminal_text import shown

app = typer.Typer(
    name="labrig",
    help="Drive, film, track and model vibration-driven milli-bristle-bots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click help: "[default: …]" shown as written, flags without a type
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


_registered = False


def _register() -> None:
    global _registered
    if _registered:
        return
    from labrig.cli import (
        bench_cmds,
        cluster_cmds,
        emulate_cmds,
        export_cmds,
        live_cmds,
        model_cmds,
        paper_cmds,
        report_cmds,
        session_cmds,
        sweep_cmds,
        track_cmds,
    )

    for module in (bench_cmds, sweep_cmds, session_cmds, track_cmds, model_cmds, report_cmds, emulate_cmds,
                   cluster_cmds, live_cmds, paper_cmds, export_cmds):
        module.register(app)
    _registered = True


def _name_arguments(command) -> None:  # noqa: ANN001 - a click command of any kind
    """Show positional arguments the usual way, SESSION, [SESSION], VIDEO... (typer prints `{session}`)."""
    for param in command.params:
        if param.param_type_name != "argument":
            continue
        name = (param.metavar or param.name.upper()).removesuffix("...")
        usage = (name if param.required else f"[{name}]") + ("..." if param.nargs != 1 else "")
        param.metavar = name
        param.get_usage_pieces = lambda ctx, usage=usage: [usage]
    for sub in getattr(command, "commands", {}).values():
        _name_arguments(sub)


def quiet_third_party_logs() -> None:
    """OpenCV's and FFmpeg's own stderr lines ("[ WARN:0@…]", "[mjpeg @ 0x…] overread 8") would come before and
    between labrig's messages; labrig checks videos itself (frame counts against headers, decodable frames) and
    names what is wrong in its own line. Set before cv2 is imported; a user's own setting wins (for debugging)."""
    import os

    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET


def run(argv: list[str] | None = None) -> int:
    """Run the CLI with `argv` and return its exit code; user errors print one line and give 2."""
    if (sys.argv[1:] if argv is None else argv) == ["--version"]:  # answered before any command module loads
        typer.echo(f"labrig {__version__}")
        return 0
    quiet_third_party_logs()
    _register()
    command = typer.main.get_command(app)
    _name_arguments(command)
    try:
        command(args=argv, prog_name="labrig")  # standalone: usage errors print themselves and exit 2
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except KeyboardInterrupt:
        if _Interrupt.note is None:
            raise
        say_interrupted()
        return 130
    except USER_ERRORS as exc:
        err_console.print(f"[bold red]error:[/] {shown(str(exc))}", highlight=False, soft_wrap=True)
        return 2
    except OSError as exc:
        if exc.errno != errno.ENOSPC:
            raise
        err_console.print(f"[bold red]error:[/] the disk is full ({shown(str(exc.filename or exc))}) — free some "
                          "space, then run labrig resume SESSION (recorded steps are kept)", highlight=False,
                          soft_wrap=True)
        return 2
    return 0


def main() -> None:
    """Console-script entry point."""
    code = run()
    from labrig.safety.signals import absorb_until_exit, ignore_during_shutdown

    absorb_until_exit()  # the process is exiting: a late Ctrl-C must not turn that into a traceback
    for stream in (sys.stdout, sys.stderr):  # the interpreter's shutdown resets the handlers: a signal landing
        stream.flush()  # then ends the process at once, and must not take the final lines with it
    ignore_during_shutdown()  # ...so they are ignored from here: the exit status stays labrig's (130, 2, 0)
    sys.exit(code)
