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


class PlainProgress:
    """Progress as plain lines when the output is not a terminal (a log file, a pipe), where rich's bar shows
    nothing: one line per tenth of the work, with the time so far and an estimate of the time left."""

    def __init__(self, label: str, total: int | None = None, step: float = 0.1) -> None:
        import time

        self.label, self.total, self.step = label, total, step
        self.enabled = not console.is_terminal
        self._began = time.monotonic()
        self._next = step

    def update(self, done: int) -> None:
        import time

        if not self.enabled or not self.total:
            return
        fraction = done / self.total
        if fraction + 1e-12 < self._next and done < self.total:
            return
        while self._next <= fraction + 1e-12:
            self._next += self.step
        elapsed = time.monotonic() - self._began
        left = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        tail = "" if done >= self.total else f", about {left:.0f} s left"
        console.print(f"{self.label}: {done}/{self.total} ({100 * fraction:.0f} %), {elapsed:.0f} s{tail}",
                      highlight=False, markup=False)

    def say(self, message: str) -> None:
        """A stage's name (work without a count), printed when not on a terminal."""
        import time

        if self.enabled:
            console.print(f"{self.label}: {message} ({time.monotonic() - self._began:.0f} s)", highlight=False,
                          markup=False)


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
    """The session a command names by folder, id or `latest`, opened and checked for damage."""
    from labrig.session.find import resolve_session
    from labrig.session.store import Session

    return Session.open(resolve_session(ref, sessions_dir))
