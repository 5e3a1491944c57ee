"""Shared fixtures: a 33220A emulator on a loopback SCPI socket, and an expected-protocol fake resource.

The suite runs in parallel (README: `pytest -n 2 --dist loadgroup`), so every test must be safe next to any other
test running at the same time in another process. The rules:

- Ports: bind port 0 on 127.0.0.1 and read the port back (`SCPIServer`, LocalCluster and the live server do);
  never a fixed port, except a port a test expects to be refused and never listens on.
- Files: write only under `tmp_path` / `tmp_path_factory` (or a `tempfile` folder the test removes); never the
  working directory, ./sessions, the home folder or the repository. A test that needs a default relative path
  `monkeypatch.chdir(tmp_path)` first.
- Global state: change process state (environment, signal handlers, cwd, module attributes) only through
  `monkeypatch`, so it is undone after the test; a worker runs many tests in one process.
- Waiting: wait on an event, a condition or a poll with a deadline, not a fixed sleep sized for an idle machine;
  the two workers share the cores with each other (and CI with other jobs).
- Shared expensive fixtures (sim sessions, rendered videos) are session-scoped and read-only; a test that must
  change one copies it to its `tmp_path` first. Session scope is per worker: each worker builds its own.
- Tests that must share one process (one server, one browser, order-dependent) carry the same
  `@pytest.mark.xdist_group("name")`; `--dist loadgroup` runs a group on one worker.
- A test that takes more than a few seconds is `@pytest.mark.slow` (the quick command `-m "not slow"` skips it);
  it still runs in the full suite.
- numba's model cache is warmed once per run, before the workers start (`pytest_configure` below).
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from labrig.drivers.agilent33220a import Agilent33220A
from labrig.drivers.scpi import RetryPolicy, SCPIConnection
from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.drivers.sim.scpi_server import SCPIServer

_WARM_MODEL_CACHE = ("import numpy as np; from labrig.analysis.model import Drive, RobotParams, sweep; "
                     "from labrig.analysis.model.sweeps import periods_run; "
                     "p = RobotParams(mass=2.7e-4, leg_length=2.7e-3, theta0=1.0, kappa=25.58, mu_s=0.36, mu_k=0.32); "
                     "sweep(p, [30e3], 1e-8, processes=1); periods_run(p, Drive.from_hz(1e-8, 30e3), 1e-3, 'signed')")


def pytest_configure(config: pytest.Config) -> None:
    """Compile the model's kernels into numba's on-disk cache in a child process before any test runs.

    A kernel numba has just compiled can differ in the last bit from the same kernel loaded from its cache (seen
    here in the fraction of time with N < 0: 2.2e-16 at one of 50 frequencies). Tests compare local runs with runs
    in worker processes, which load the cache, bit for bit; with the cache warm, every process runs the same cached
    code. A no-op when the cache is current.

    Once per run: under pytest-xdist only the controller warms it (its pytest_configure runs before the workers
    start; a worker has `workerinput`), and a file lock makes concurrent runs on one machine take turns instead of
    compiling the same kernels side by side.
    """
    if hasattr(config, "workerinput"):
        return
    lock = Path(tempfile.gettempdir()) / f"labrig-numba-warm-{os.getuid()}.lock"
    with open(lock, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            subprocess.run([sys.executable, "-c", _WARM_MODEL_CACHE], check=False, capture_output=True)
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


# A run started in the background of a non-interactive shell inherits SIGINT ignored, and then neither Ctrl-C
# tests in this process nor `labrig` subprocesses (which inherit the ignore) can be interrupted: give it back.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
# Likewise SIGHUP under nohup: labrig then rightly keeps ignoring it (a closed terminal must not stop a sweep), so
# the signal tests' `labrig` subprocesses need the default disposition back to be tested at all.
if signal.getsignal(signal.SIGHUP) == signal.SIG_IGN:
    signal.signal(signal.SIGHUP, signal.SIG_DFL)

@pytest.fixture(autouse=True, scope="session")
def _private_lock_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Generator locks in a folder of this test process (each xdist worker its own), never the user's.

    The lock is keyed on the unit's identity, and every emulator answers the same serial: two tests running side by
    side in two workers would otherwise see each other's sweep as a second controller of one generator. Subprocesses
    inherit the variable; a test of the lock folder itself sets or removes it with monkeypatch."""
    folder = tmp_path_factory.mktemp("locks")
    previous = os.environ.get("LABRIG_LOCK_DIR")
    os.environ["LABRIG_LOCK_DIR"] = str(folder)
    yield
    if previous is None:
        os.environ.pop("LABRIG_LOCK_DIR", None)
    else:
        os.environ["LABRIG_LOCK_DIR"] = previous


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 240 MiB tmpfs of the test's own, for disk-full cases (skipped where mounting is not allowed)."""
    mount = tmp_path / "small"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=240m", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


#: Client timeout for tests through pyvisa: short so that fault tests stay fast.
TEST_TIMEOUT_S = 0.3
IDN_33220A = "Agilent Technologies,33220A,MY44012345,2.02-2.02-22-2"
NO_ERROR = '+0,"No error"'


@pytest.fixture
def emulator() -> Emulator33220A:
    """A fresh emulator with its default (realistic) timing."""
    return Emulator33220A()


@pytest.fixture
def server(emulator: Emulator33220A) -> Iterator[SCPIServer]:
    """The emulator served on an ephemeral loopback port, stopped after the test."""
    with SCPIServer(emulator) as running:
        yield running


@pytest.fixture
def generator(server: SCPIServer) -> Iterator[Agilent33220A]:
    """A driver connected through real pyvisa + pyvisa-py to the emulator."""
    gen = Agilent33220A.open(server.resource, timeout_s=TEST_TIMEOUT_S,
                             retry=RetryPolicy(reconnects=1, query_retries=1, backoff_s=0.01))
    yield gen
    gen.close()


class OnWrite:
    """A reply slot meaning "the write itself fails with `error`" (e.g. a refused TCP connection)."""

    def __init__(self, error: BaseException) -> None:
        self.error = error


Reply = str | BaseException | OnWrite | None


class ProtocolResource:
    """A fake VISA resource replaying (sent, reply) pairs, PyMeasure-style: each write must match the next
    expected message exactly, in order.  A reply of None means no answer; an exception is raised by the
    read that follows (e.g. a VISA timeout); `OnWrite(exc)` makes the write itself raise."""

    def __init__(self, pairs: list[tuple[str, Reply]]) -> None:
        self.pairs = list(pairs)
        self.cursor = 0
        self.pending: str | None = None
        self.written: list[str] = []
        self.closed = False

    @staticmethod
    def write_fails(error: BaseException) -> OnWrite:
        """Reply slot: the write of this message raises `error`."""
        return OnWrite(error)

    def write(self, message: str) -> int:
        assert self.pending is None, f"wrote {message!r} while the reply {self.pending!r} was still unread"
        assert self.cursor < len(self.pairs), f"unexpected extra message {message!r}"
        expected, reply = self.pairs[self.cursor]
        assert message == expected, f"message {self.cursor}: sent {message!r}, expected {expected!r}"
        self.written.append(message)
        self.cursor += 1
        if isinstance(reply, OnWrite):
            raise reply.error
        self.pending = reply
        return len(message)

    def read(self) -> str:
        assert self.pending is not None, "read() with no reply pending (a query expected none)"
        reply, self.pending = self.pending, None
        if isinstance(reply, BaseException):
            raise reply
        return reply

    def close(self) -> None:
        self.closed = True

    def assert_done(self) -> None:
        assert self.pending is None, f"reply {self.pending!r} was never read"
        remaining = self.pairs[self.cursor:]
        assert not remaining, f"messages never sent: {remaining}"


@pytest.fixture
def fake_resource() -> type[ProtocolResource]:
    """The ProtocolResource class, for tests that build their own SCPIConnection around it."""
    return ProtocolResource


@pytest.fixture
def expected_protocol() -> Callable[..., object]:
    """`with expected_protocol(pairs) as gen:` yields an Agilent33220A on a ProtocolResource whose first pair
    must be the `*IDN?` probe; on exit every pair must have been used and every reply read."""

    @contextmanager
    def make(pairs: list[tuple[str, Reply]], max_vpp: float | None = None) -> Iterator[Agilent33220A]:
        resource = ProtocolResource(pairs)
        connection = SCPIConnection(lambda: resource, "fake", timeout_s=1.0, retry=RetryPolicy(backoff_s=0.0))
        gen = Agilent33220A(connection, max_vpp=max_vpp)
        gen.protocol = resource  # type: ignore[attr-defined]  # for assertions on what was written
        yield gen
        resource.assert_done()

    return make


@pytest.fixture
def labrig(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """`run(argv) -> exit code` through labrig's entry point, with only the track command registered."""
    import typer

    from labrig.cli import main as cli_main
    from labrig.cli import track_cmds

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)

    @app.callback()
    def _root() -> None:
        """labrig (test)."""

    track_cmds.register(app)
    monkeypatch.setattr(cli_main, "app", app)
    monkeypatch.setattr(cli_main, "_register", lambda: None)
    return cli_main.run
