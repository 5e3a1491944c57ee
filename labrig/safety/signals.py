"""Every catchable signal whose default action ends the process becomes an exception in the main thread, so
the output-off path runs; while that path runs (`shielded()`), further signals are absorbed, not raised.

`CAUGHT`: SIGINT, SIGTERM, SIGHUP, SIGQUIT and every other catchable default-terminate signal (SIGUSR1, SIGUSR2,
SIGALRM, SIGVTALRM, SIGPROF, SIGXCPU, SIGXFSZ, SIGPOLL/SIGIO, SIGABRT, SIGTRAP, SIGSYS, SIGSTKFLT, SIGPWR where the
platform has them). SIGPIPE stays ignored, as Python sets it at start-up: it cannot end the sweep, and a write to
a closed pipe is an ordinary error (EPIPE) where it happens, not a reason to stop (the analysis worker and the
camera's encoder use pipes). Not caught: SIGKILL and SIGSTOP (the kernel does not allow it), the faults a bad
instruction raises (SIGSEGV, SIGBUS, SIGFPE, SIGILL: Python cannot continue after them), and the signals whose
default is not to end the process (SIGCHLD, SIGCONT, SIGURG, SIGWINCH, SIGTSTP, SIGTTIN, SIGTTOU).

SIGHUP keeps an inherited "ignore" disposition: under `nohup` a closed terminal does not stop the sweep.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

_TERMINATING = ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGVTALRM", "SIGPROF",
                "SIGXCPU", "SIGXFSZ", "SIGPOLL", "SIGABRT", "SIGTRAP", "SIGSYS", "SIGSTKFLT", "SIGPWR")
#: Every catchable signal that would otherwise end the process (SIGIO is SIGPOLL's alias on Linux).
CAUGHT = tuple(dict.fromkeys(getattr(signal, name) for name in _TERMINATING if hasattr(signal, name)))


class Terminated(BaseException):
    """A termination signal other than SIGINT arrived; handled like Ctrl-C (output off, session interrupted)."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


class Interrupted(KeyboardInterrupt):
    """SIGINT (Ctrl-C) as labrig raises it. A subclass on purpose: CPython turns an exit after a bare
    KeyboardInterrupt that crossed an `exec` into death by SIGINT, hiding the exit status labrig sets (130)."""


class _State:
    def __init__(self) -> None:
        self.installed = 0
        self.shield = 0
        self.absorbed: list[int] = []
        self.previous: dict[int, Any] = {}
        self.defer = 0
        self.deferred: list[int] = []


_state = _State()


def _say(text: str) -> None:
    """One line on stderr; the terminal may be gone (SIGHUP), so a failed write is ignored."""
    try:
        os.write(2, (text + "\n").encode())
    except OSError:
        pass


def _handler(signum: int, frame: Any) -> None:
    if _state.defer:
        _state.deferred.append(signum)
        return
    if _state.shield:
        _state.absorbed.append(signum)
        _say(f"labrig: {signal.Signals(signum).name} received while making the bench safe; please wait "
             "(the generator output is being switched off and confirmed)")
        return
    if signum == signal.SIGINT:
        raise Interrupted()
    raise Terminated(signum)


@contextmanager
def termination_guard() -> Iterator[None]:
    """Install the handlers (main thread only; nesting is allowed and only the outermost installs)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _state.installed == 0:
        for signum in CAUGHT:
            previous = signal.getsignal(signum)
            _state.previous[signum] = previous
            if signum == signal.SIGHUP and previous == signal.SIG_IGN:
                continue  # started under nohup: a closed terminal must not stop the sweep
            signal.signal(signum, _handler)
    _state.installed += 1
    try:
        yield
    finally:
        _state.installed -= 1
        if _state.installed == 0:
            for caught, previous in _state.previous.items():
                signal.signal(caught, previous if previous is not None else signal.SIG_DFL)
            _state.previous.clear()


@contextmanager
def shielded() -> Iterator[list[int]]:
    """Absorb termination signals for the duration (cleanup that must finish: output OFF, status saved).

    Yields the list of signals absorbed so far (shared, for the final message)."""
    _state.shield += 1
    try:
        yield _state.absorbed
    finally:
        _state.shield -= 1


@contextmanager
def deferred() -> Iterator[None]:
    """Hold a termination signal until the block is over, then raise it: for steps that must not be cut in
    the middle (handing a video to the worker pool, whose internal queues an exception would corrupt)."""
    _state.defer += 1
    try:
        yield
    finally:
        _state.defer -= 1
        if not _state.defer and _state.deferred:
            signum = _state.deferred.pop(0)
            _state.deferred.clear()
            _handler(signum, None)


def absorb_until_exit() -> None:
    """The run is over and the bench safe: from now on every termination signal is absorbed (with the 'please
    wait' line), so a late Ctrl-C cannot turn the exit into a traceback. For the CLI, just before it exits."""
    if threading.current_thread() is not threading.main_thread():
        return
    _state.shield += 1
    for signum in CAUGHT:
        if signum == signal.SIGHUP and signal.getsignal(signum) == signal.SIG_IGN:
            continue
        signal.signal(signum, _handler)
    _state.installed += 1  # never restored: the process is exiting


def ignore_during_shutdown() -> None:
    """The very last call before `sys.exit`: the interpreter's shutdown puts the default action back on every
    signal with a Python handler, so a signal landing then would end the process by that signal (exit -2,
    -15) instead of labrig's exit status; an ignored signal is left ignored, so the status stands."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in CAUGHT:
        try:
            signal.signal(signum, signal.SIG_IGN)
        except (OSError, ValueError):
            continue


def absorbed_signals() -> list[str]:
    return [signal.Signals(s).name for s in _state.absorbed]


def reset_absorbed() -> None:
    _state.absorbed.clear()


def describe(exc: BaseException) -> str:
    """How a run was stopped, for the session status: 'Ctrl-C', 'SIGTERM', 'SIGHUP (terminal closed)', …"""
    if isinstance(exc, Terminated):
        return {"SIGHUP": "SIGHUP (terminal closed)"}.get(exc.name, exc.name)
    return "Ctrl-C"
