"""Shared CLI pieces: the console, quantity options, and the user-error types the CLI prints in one line."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape

from labrig.analysis.errors import AnalysisError
from labrig.drivers.errors import DriverError
from labrig.errors import ConfigError, LabrigError
from labrig.units import parse_quantity, plural  # noqa: F401 - plural is shared by the commands

if TYPE_CHECKING:
    from labrig.session.store import Session

console = Console(soft_wrap=True, emoji=False)  # ":b:" in a user's value is text, never an emoji
err_console = Console(stderr=True, emoji=False)


def warn_doubts(params: object) -> None:
    """Print a robot's doubtful-but-computable parameter choices (`RobotParams.doubts`) as warnings."""
    for doubt in getattr(params, "doubts", lambda: [])():
        err_console.print(f"[yellow]warning:[/] {escape(doubt)}", highlight=False, soft_wrap=True)


class _Interrupt:
    """What the running command says when Ctrl-C lands: what was kept and how to go on (`on_interrupt`)."""

    note: str | None = None
    said: bool = False


def on_interrupt(note: str) -> None:
    """Register the line this command prints the moment Ctrl-C lands (what was kept, how to continue); the CLI's
    entry point prints it if the handler could not (and exits 130). A sweep's own signal guard takes over while it
    runs, so this is for commands that drive no hardware."""
    import signal
    import threading

    _Interrupt.note, _Interrupt.said = note, False
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum: int, frame: object) -> None:
        say_interrupted()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)


def say_interrupted() -> None:
    """Print the registered Ctrl-C line once (nothing when no command registered one)."""
    if _Interrupt.note is not None and not _Interrupt.said:
        _Interrupt.said = True
        err_console.print(f"[bold yellow]interrupted:[/] {escape(_Interrupt.note)}", highlight=False, soft_wrap=True)


#: Exceptions that mean "the user can fix this": printed as one line, exit code 2, no traceback.
USER_ERRORS: tuple[type[Exception], ...] = (LabrigError, DriverError, AnalysisError)


VISA_LIBRARY_HELP = ("a VISA library file for pyvisa (e.g. a vendor's libvisa.so); only given here, never in a "
                     "bench file or session")


def visa_library(path: Path | None) -> str | None:
    """The `--visa-library PATH` option: an existing file, passed to pyvisa as its backend; None if not given."""
    if path is None:
        return None
    if not path.is_file():
        raise ConfigError(f"--visa-library {path}: no such file", "give the path of the VISA library file")
    return str(path.resolve())


def hz(text: str, name: str = "frequency") -> float:
    """Parse a CLI frequency such as `35k` or `35kHz` into Hz."""
    return parse_quantity(text, "Hz", name)


def seconds(text: str, name: str = "time") -> float:
    """Parse a CLI duration such as `2ms` or `0.5s` into seconds."""
    return parse_quantity(text, "s", name)


def volts(text: str, name: str = "voltage") -> float:
    """Parse a CLI voltage such as `75` or `75V` into volts."""
    return parse_quantity(text, "V", name)


SESSION_HELP = "a session: its folder, its id (see labrig sessions list) or latest"
SESSIONS_DIR_HELP = "where session folders are (session ids are looked up here)"


def open_session(ref: str | Path | None, sessions_dir: Path = Path("sessions")) -> Session:
    """The session a command names by folder, id or `latest`, opened and checked for damage (one resolver for all)."""
    from labrig.session.find import open_session as open_named

    return open_named(ref, sessions_dir)
